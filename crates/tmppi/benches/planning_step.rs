//! One MPPI planning step, K = 1000, H = 20, on a unicycle among 15 disc obstacles,
//! with 1 and 2 rayon threads.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use common::Unicycle;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use tmppi::{Controller, Cost, Mppi, MppiConfig, Real};

struct Discs(Vec<[Real; 2]>);

impl Cost for Discs {
    fn stage(&self, x: &[Real], u: &[Real], t: usize) -> Real {
        self.stage_with_collision(x, u, t).0
    }
    fn stage_with_collision(&self, x: &[Real], _u: &[Real], _t: usize) -> (Real, bool) {
        let hit = self
            .0
            .iter()
            .any(|o| (x[0] - o[0]).powi(2) + (x[1] - o[1]).powi(2) <= 1.0);
        let goal = ((x[0] - 9.0).powi(2) + (x[1] - 9.0).powi(2)).sqrt();
        (goal + if hit { 1.0e4 } else { 0.0 }, hit)
    }
}

fn planning_step(c: &mut Criterion) {
    let obstacles: Vec<[Real; 2]> = (0..15)
        .map(|i| {
            let a = i as Real * 0.7;
            [6.0 * a.cos(), 6.0 * a.sin()]
        })
        .collect();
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
            Mppi::new(config.clone(), Unicycle, Discs(obstacles.clone())).expect("valid config");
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
