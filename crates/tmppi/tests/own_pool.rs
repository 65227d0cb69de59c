//! The planner's own pool (`threads: Some(t)`) stops its threads when the planner is
//! dropped, so a planner per episode leaks none.
//!
//! It counts the process's threads by name (`/proc/self/task/*/comm`, Linux), so it has
//! a binary of its own: no other test's planners are alive beside it.

#![cfg(target_os = "linux")]

mod common;

use common::Unicycle;
use tmppi::demo::RingDiscs;
use tmppi::{Controller, Mppi, MppiConfig};

/// The threads of this process whose name starts with `tmppi-planner`.
fn planner_threads() -> usize {
    std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .filter_map(|task| std::fs::read_to_string(task.ok()?.path().join("comm")).ok())
        .filter(|name| name.starts_with("tmppi-planner"))
        .count()
}

#[test]
fn dropping_a_planner_stops_its_threads() {
    assert_eq!(planner_threads(), 0);
    for episode in 0..20 {
        let config = MppiConfig {
            samples: 200,
            threads: Some(3),
            ..MppiConfig::default()
        };
        let mut mppi = Mppi::new(config, Unicycle, RingDiscs::default()).unwrap();
        mppi.reset(episode);
        mppi.command(&[-9.0, -9.0, 0.8]).unwrap();
        // A thread takes its name once it runs: wait for both (up to 5 s).
        let started = std::time::Instant::now();
        while planner_threads() < 2 && started.elapsed().as_secs() < 5 {
            std::thread::yield_now();
        }
        assert_eq!(planner_threads(), 2, "episode {episode}: t − 1 helpers");
        // Dropping the planner joins its threads. A joined thread's entry in /proc can
        // outlive the join by a moment (the kernel wakes the joiner before it removes
        // the task), so wait for it up to a second; a leaked thread stays.
        drop(mppi);
        let dropped = std::time::Instant::now();
        while planner_threads() > 0 && dropped.elapsed().as_millis() < 1000 {
            std::thread::yield_now();
        }
        assert_eq!(
            planner_threads(),
            0,
            "episode {episode}: the helpers stopped"
        );
    }
}
