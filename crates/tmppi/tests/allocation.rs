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

#[test]
fn planning_steps_allocate_nothing() {
    let config = MppiConfig {
        samples: 1000,
        chunk_size: 32,
        iterations: 2,
        control_cost: true,
        warm_start: WarmStartKind::Shift,
        smoothing: SmoothingConfig {
            enabled: true,
            ..Default::default()
        },
        ..Default::default()
    };
    let pool = counting::counted_pool(2);
    let mut mppi = Mppi::new(config, Unicycle, Goal).unwrap();
    mppi.reset(3);
    let allocated = pool.install(|| {
        let mut x = [-9.0, -9.0, 0.8];
        let mut next = [0.0; 3];
        // Warm up: the pool's deques reach their working size.
        for _ in 0..20 {
            let u = mppi.command(&x).unwrap();
            Unicycle.step(&x, u, 0, &mut next);
            x = next;
        }
        let before = allocations();
        for _ in 0..100 {
            let u = mppi.command(&x).unwrap();
            Unicycle.step(&x, u, 0, &mut next);
            x = next;
        }
        allocations() - before
    });
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in 100 planning steps"
    );
}
