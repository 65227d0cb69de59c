//! The tasks' vectorised planning is deterministic: 1 and 2 threads, any chunk size and
//! every vector unit (AVX-512, AVX2, baseline: those this CPU has) give bit-identical
//! plans, costs and weights.

use tmppi::{Controller, Mppi, MppiConfig, VectorUnit};
use tmppi_envs::episode::{Env, Policy};
use tmppi_envs::nav2d::{NavConfig, NavEnv};
use tmppi_envs::racing::{Circuit, RacingConfig, RacingEnv};

/// The bits of every plan, cost and weight over `steps` closed-loop steps.
fn trace<E>(env: E, samples: usize, chunk_size: usize, threads: usize) -> Vec<u32>
where
    E: Env + Send,
    E::Dynamics: Send,
    E::Cost: Send,
{
    trace_on(env, samples, chunk_size, threads, VectorUnit::default())
}

/// [`trace`] with the rollouts on `vector_unit` (or the widest narrower one the CPU has).
fn trace_on<E>(
    mut env: E,
    samples: usize,
    chunk_size: usize,
    threads: usize,
    vector_unit: VectorUnit,
) -> Vec<u32>
where
    E: Env + Send,
    E::Dynamics: Send,
    E::Cost: Send,
{
    let config = MppiConfig {
        samples,
        chunk_size,
        vector_unit,
        ..env.default_mppi()
    };
    let horizon = config.horizon;
    let mut mppi = Mppi::new(config, env.dynamics(), env.planning_cost(horizon)).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    mppi.reset(7);
    let mut bits = Vec::new();
    pool.install(|| {
        for _ in 0..6 {
            let u = mppi.act(&env).unwrap().to_vec();
            bits.extend(mppi.solution().plan.iter().map(|x| x.to_bits()));
            bits.extend(mppi.costs().iter().map(|x| x.to_bits()));
            bits.extend(mppi.weights().iter().map(|x| x.to_bits()));
            env.step(&u);
        }
    });
    bits
}

#[test]
fn navigation_plans_do_not_depend_on_threads_or_chunks() {
    let env = || {
        let config = NavConfig {
            moving_obstacles: 3,
            predict_motion: true,
        };
        NavEnv::new(config, 5).unwrap()
    };
    // 203 samples: a partial last block of lanes.
    let reference = trace(env(), 203, 64, 1);
    assert_eq!(trace(env(), 203, 64, 2), reference);
    assert_eq!(trace(env(), 203, 13, 2), reference);
    assert_eq!(trace(env(), 203, 1, 2), reference);
}

#[test]
fn racing_plans_do_not_depend_on_threads_or_chunks() {
    let circuit = Circuit::builtin();
    let env = || RacingEnv::new(RacingConfig::default(), circuit.clone(), 2).unwrap();
    let reference = trace(env(), 517, 256, 1);
    assert_eq!(trace(env(), 517, 256, 2), reference);
    assert_eq!(trace(env(), 517, 40, 2), reference);
}

#[test]
fn plans_do_not_depend_on_the_vector_unit() {
    let units = VectorUnit::ALL;
    let used: Vec<_> = units.iter().map(|u| u.available().name()).collect();
    eprintln!("vector units this CPU gives: {used:?}");
    let nav = || {
        let config = NavConfig {
            moving_obstacles: 3,
            predict_motion: true,
        };
        NavEnv::new(config, 5).unwrap()
    };
    let circuit = Circuit::builtin();
    let racing = || RacingEnv::new(RacingConfig::default(), circuit.clone(), 2).unwrap();
    let (nav_reference, racing_reference) = (
        trace_on(nav(), 203, 64, 1, VectorUnit::Baseline),
        trace_on(racing(), 517, 256, 1, VectorUnit::Baseline),
    );
    for unit in units {
        assert_eq!(trace_on(nav(), 203, 64, 1, unit), nav_reference, "{unit:?}");
        assert_eq!(
            trace_on(racing(), 517, 256, 1, unit),
            racing_reference,
            "{unit:?}"
        );
    }
}
