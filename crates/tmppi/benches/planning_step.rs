//! One MPPI planning step, K = 1000, H = 20, on a unicycle among 15 disc obstacles,
//! with 1 and 2 rayon threads.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use tmppi::demo::{RingDiscs, Unicycle};
use tmppi::{Controller, Mppi, MppiConfig};

fn planning_step(c: &mut Criterion) {
    let config = MppiConfig {
        samples: 1000,
        horizon: 20,
        ..Default::default()
    };
    let mut group = c.benchmark_group("planning_step_k1000_h20");
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        let mut mppi =
            Mppi::new(config.clone(), Unicycle, RingDiscs::default()).expect("valid config");
        mppi.reset(0);
        let state = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
        group.bench_function(BenchmarkId::new("threads", threads), |b| {
            pool.install(|| b.iter(|| mppi.command(&state).expect("finite state")[0]))
        });
    }
    group.finish();
}

criterion_group!(benches, planning_step);
criterion_main!(benches);
