//! The planning step allocates nothing once the controller is built.
//!
//! A counting global allocator is process-wide, so this test has a binary of its own.

mod common;

use common::Unicycle;

use tmppi::{
    Controller, Cost, Dynamics, Mppi, MppiConfig, Num, SmoothingConfig, Stage, WarmStartKind,
};

#[path = "support/counting.rs"]
mod counting;

use counting::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

struct Goal;

impl Cost for Goal {
    fn stage<R: Num>(&self, x: &[R], _: &[R], _: usize) -> Stage<R> {
        Stage::new(((x[0] - 9.0).square() + (x[1] - 9.0).square()).sqrt())
    }
}

/// The test's planner config, on `threads`.
fn config(threads: Option<usize>) -> MppiConfig {
    MppiConfig {
        samples: 1000,
        chunk_size: 32,
        iterations: 2,
        control_cost: true,
        warm_start: WarmStartKind::Shift,
        smoothing: SmoothingConfig {
            enabled: true,
            ..Default::default()
        },
        threads,
        ..Default::default()
    }
}

/// Allocations in 100 closed-loop planning steps of `mppi`, after 20 to warm up (a
/// pool's deques reach their working size).
fn allocations_in_steps(mppi: &mut Mppi<Unicycle, Goal>) -> usize {
    mppi.reset(3);
    let mut x = [-9.0, -9.0, 0.8];
    let mut next = [0.0; 3];
    let mut before = 0;
    for step in 0..120 {
        if step == 20 {
            before = allocations();
        }
        let u = mppi.command(&x).unwrap();
        Unicycle.step(&x, u, 0, &mut next);
        x = next;
    }
    allocations() - before
}

#[test]
fn planning_steps_allocate_nothing() {
    // On the rayon pool it is called on (every thread of the pool counted) ...
    let pool = counting::counted_pool(2);
    let mut mppi = Mppi::new(config(None), Unicycle, Goal).unwrap();
    let allocated = pool.install(|| allocations_in_steps(&mut mppi));
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in 100 planning steps"
    );
    // ... and on its own pool: the calling thread, which joins the sections and works on
    // half of them (the helpers' allocations are not counted).
    counting::count_this_thread();
    let mut mppi = Mppi::new(config(Some(2)), Unicycle, Goal).unwrap();
    let allocated = allocations_in_steps(&mut mppi);
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in 100 steps on the own pool"
    );
}
