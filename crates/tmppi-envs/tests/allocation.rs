//! The tasks' planning steps (updating the planning cost, then planning with the
//! vectorised kernels) allocate nothing once the controller is built.
//!
//! A counting global allocator is process-wide, so this test has a binary of its own.

use tmppi::{Controller, Mppi, MppiConfig};
use tmppi_envs::episode::{Env, Policy, Termination};
use tmppi_envs::nav2d::{NavConfig, NavEnv};
use tmppi_envs::racing::{Circuit, RacingConfig, RacingEnv};

#[path = "../../tmppi/tests/support/counting.rs"]
mod counting;

use counting::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations counted inside `Policy::act` over 40 closed-loop steps, after 10 to warm
/// up (the episode restarts on the same map if it ends).
fn allocations_while_planning<E>(make: impl Fn() -> E + Sync, samples: usize) -> usize
where
    E: Env + Send,
    E::Dynamics: Send,
    E::Cost: Send,
{
    let mut env = make();
    let config = MppiConfig {
        samples,
        chunk_size: 24,
        ..env.default_mppi()
    };
    let horizon = config.horizon;
    let mut mppi = Mppi::new(config, env.dynamics(), env.planning_cost(horizon)).unwrap();
    mppi.reset(1);
    let pool = counting::counted_pool(2);
    pool.install(|| {
        let mut counted = 0;
        let mut u = Vec::with_capacity(2);
        for step in 0..50 {
            let before = allocations();
            let command = mppi.act(&env).unwrap();
            let after = allocations();
            if step >= 10 {
                counted += after - before;
            }
            u.clear();
            u.extend_from_slice(command);
            if env.step(&u).termination != Termination::Running {
                env = make();
            }
        }
        counted
    })
}

// One test: the allocator counts every thread of the process, so a second test running
// beside it would count its allocations here.
#[test]
fn planning_allocates_nothing() {
    let nav = || {
        let config = NavConfig {
            moving_obstacles: 4,
            predict_motion: true,
        };
        NavEnv::new(config, 3).unwrap()
    };
    assert_eq!(allocations_while_planning(nav, 300), 0, "navigation");
    let circuit = Circuit::builtin();
    let racing = || {
        let config = RacingConfig {
            moving_obstacles: 5,
            ..Default::default()
        };
        RacingEnv::new(config, circuit.clone(), 4).unwrap()
    };
    assert_eq!(allocations_while_planning(racing, 1000), 0, "racing");
}
