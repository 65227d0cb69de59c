//! Integration tests of the MPPI controller: invariants (proptest), determinism across
//! thread counts, statuses on bad input, and a closed loop against the LQR optimum.

mod common;

use common::Unicycle;
use std::sync::atomic::{AtomicBool, Ordering};

use proptest::prelude::*;
use tmppi::weights::softmax_weights;
use tmppi::{
    ControlBounds, Controller, Cost, Dynamics, Flags, Mppi, MppiConfig, Num, PreviousOrShift, Real,
    SmoothingConfig, Stage, StateError, Status, VectorUnit, WarmStart, WarmStartKind,
};

const DT: Real = 0.1;

/// p' = p + v dt, v' = v + a dt.
struct DoubleIntegrator {
    bound: Real,
}

impl Dynamics for DoubleIntegrator {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-self.bound, self.bound)])
    }
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        next[0] = x[0] + x[1] * DT;
        next[1] = x[1] + u[0] * DT;
    }
}

/// c = xᵀQx + uᵀRu on the reached state, and terminal xᵀPx.
struct Quadratic {
    q: [Real; 2],
    r: Real,
    terminal: [[Real; 2]; 2],
}

impl Cost for Quadratic {
    fn stage<R: Num>(&self, x: &[R], u: &[R], _t: usize) -> Stage<R> {
        Stage::new(x[0] * self.q[0] * x[0] + x[1] * self.q[1] * x[1] + u[0] * self.r * u[0])
    }
    fn terminal<R: Num>(&self, x: &[R]) -> R {
        let p = &self.terminal;
        x[0] * p[0][0] * x[0] + x[0] * (2.0 * p[0][1]) * x[1] + x[1] * p[1][1] * x[1]
    }
}

struct Discs {
    centres: Vec<[Real; 2]>,
    poisoned: bool,
}

impl Discs {
    fn new() -> Self {
        let centres = (0..15)
            .map(|i| {
                let a = i as Real * 0.9;
                [5.0 * a.cos(), 5.0 * a.sin()]
            })
            .collect();
        Self {
            centres,
            poisoned: false,
        }
    }
}

impl Cost for Discs {
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        if self.poisoned {
            return Stage::new(R::splat(Real::NAN));
        }
        let mut hit = R::Mask::splat(false);
        for o in &self.centres {
            hit |= ((x[0] - o[0]).square() + (x[1] - o[1]).square()).le(1.0);
        }
        let goal = ((x[0] - 9.0).square() + (x[1] - 9.0).square()).sqrt();
        Stage::with_collision(goal + R::select(hit, 1.0e4, 0.0), hit)
    }
}

fn unicycle_step(x: &mut [Real; 3], u: &[Real]) {
    let mut next = [0.0; 3];
    Unicycle.step(x, u, 0, &mut next);
    *x = next;
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// Runs 25 closed-loop steps and returns every plan, cost and weight as bits (with the
/// shifted plan as a candidate when `candidates`).
fn closed_loop_bits(config: &MppiConfig, threads: usize, candidates: bool) -> Vec<u32> {
    pool(threads).install(|| {
        let mut mppi = Mppi::new(config.clone(), Unicycle, Discs::new()).unwrap();
        if candidates {
            mppi = mppi.with_warm_start(Box::new(PreviousOrShift::default()));
        }
        mppi.reset(1234);
        let mut x = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
        let mut bits = Vec::new();
        for _ in 0..25 {
            let u = mppi.command(&x).unwrap().to_vec();
            unicycle_step(&mut x, &u);
            let s = mppi.solution();
            bits.extend(s.plan.iter().map(|v| v.to_bits()));
            bits.extend(mppi.costs().iter().map(|v| v.to_bits()));
            bits.extend(mppi.weights().iter().map(|v| v.to_bits()));
            bits.push(s.effective_sample_size.to_bits());
            bits.push(s.chosen_candidate as u32);
        }
        bits
    })
}

#[test]
fn one_and_two_threads_give_bit_identical_plans() {
    let base = MppiConfig {
        samples: 300,
        chunk_size: 16,
        ..Default::default()
    };
    let variants = [
        base.clone(),
        MppiConfig {
            iterations: 3,
            control_cost: true,
            warm_start: WarmStartKind::Shift,
            smoothing: SmoothingConfig {
                enabled: true,
                ..Default::default()
            },
            ..base.clone()
        },
    ];
    for (config, candidates) in variants.iter().flat_map(|c| [(c, false), (c, true)]) {
        let one = closed_loop_bits(config, 1, candidates);
        let two = closed_loop_bits(config, 2, candidates);
        assert_eq!(one.len(), two.len());
        assert!(one == two, "plans differ between 1 and 2 threads");
        // The chunking does not change the result either.
        let rechunked = MppiConfig {
            chunk_size: 7,
            ..config.clone()
        };
        assert!(closed_loop_bits(&rechunked, 2, candidates) == one);
        // Nor does the planner's own pool: one thread (no pool), two or three.
        for threads in [1, 2, 3] {
            let own = MppiConfig {
                threads: Some(threads),
                ..config.clone()
            };
            assert!(
                closed_loop_bits(&own, 2, candidates) == one,
                "threads: Some({threads})"
            );
        }
        // Nor the vector unit the rollouts run on.
        for unit in [VectorUnit::Avx2, VectorUnit::Baseline] {
            let narrower = MppiConfig {
                vector_unit: unit,
                ..config.clone()
            };
            assert!(
                closed_loop_bits(&narrower, 1, candidates) == one,
                "{unit:?}"
            );
        }
    }
}

/// The unicycle's goal cost, and +∞ past x = −8.95 (so that whole blocks of samples
/// can have no finite cost).
struct Cliff;

impl Cost for Cliff {
    fn stage<R: Num>(&self, x: &[R], _: &[R], _: usize) -> Stage<R> {
        let wall = R::select(x[0].gt(-8.95), Real::INFINITY, 0.0);
        Stage::new((x[0] - 9.0).square() + (x[1] - 9.0).square() + wall)
    }
}

#[test]
fn the_planners_weights_are_softmax_weights_of_its_costs_bit_for_bit() {
    // Weighed block by block inside the rollouts' section, on any threads and chunking,
    // the planner's weights and statistics are `softmax_weights` of its costs.
    for samples in [1, 16, 17, 300] {
        for temperature in [1.0, 1.0e-40] {
            for threads in [Some(1), Some(3), None] {
                let config = MppiConfig {
                    samples,
                    temperature,
                    threads,
                    chunk_size: 16,
                    ..Default::default()
                };
                let mut mppi = Mppi::new(config, Unicycle, Cliff).unwrap();
                mppi.reset(9);
                pool(2)
                    .install(|| mppi.command(&[-9.0, -9.0, 0.3]))
                    .unwrap();
                let mut w = vec![0.0; samples];
                let stats = softmax_weights(mppi.costs(), temperature, &mut w);
                let case = format!("K = {samples}, λ = {temperature}, threads {threads:?}");
                let bits = |x: &[Real]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(mppi.weights()), bits(&w), "{case}");
                let s = mppi.solution();
                assert_eq!(s.finite_samples, stats.finite, "{case}");
                assert_eq!(s.min_cost.to_bits(), stats.min_cost.to_bits(), "{case}");
                assert_eq!(s.mean_cost.to_bits(), stats.mean_cost.to_bits(), "{case}");
                assert_eq!(
                    s.effective_sample_size.to_bits(),
                    stats.effective_sample_size.to_bits(),
                    "{case}"
                );
                if samples == 300 {
                    let infinite = mppi.costs().iter().filter(|c| c.is_infinite()).count();
                    assert!(
                        infinite >= 16,
                        "{case}: only {infinite} samples hit the wall"
                    );
                }
            }
        }
    }
}

#[test]
fn the_plan_is_the_weighted_mean_of_the_samples() {
    // The blocks' weighted sums combined (PlanSum) against Σ_k w_k V_k in f64 from the
    // planner's own weights and samples, at a K that ends in a partial block, with the
    // smoothing off (the plan is then that mean, clamped).
    for (samples, temperature) in [(300, 1.0), (300, 50.0), (17, 0.05)] {
        let config = MppiConfig {
            samples,
            temperature,
            smoothing: SmoothingConfig {
                enabled: false,
                ..Default::default()
            },
            ..Default::default()
        };
        let hm = config.horizon * 2;
        let mut mppi = Mppi::new(config, Unicycle, Discs::new()).unwrap();
        mppi.reset(5);
        mppi.command(&[-9.0, -9.0, 0.8]).unwrap();
        let mut mean = vec![0.0f64; hm];
        let mut v = vec![0.0; hm];
        for (k, &w) in mppi.weights().iter().enumerate() {
            mppi.sample(k, &mut v);
            for (m, &x) in mean.iter_mut().zip(&v) {
                *m += f64::from(w) * f64::from(x);
            }
        }
        let total: f64 = mppi.weights().iter().map(|&w| f64::from(w)).sum();
        assert!((total - 1.0).abs() < 1e-5, "weights sum to {total}");
        for (j, (&got, &want)) in mppi.solution().plan.iter().zip(&mean).enumerate() {
            assert!(
                (f64::from(got) - want).abs() < 1e-5,
                "K = {samples}, λ = {temperature}, entry {j}: {got} against {want}"
            );
        }
    }
}

#[test]
fn another_seed_gives_another_plan() {
    let config = MppiConfig {
        samples: 100,
        ..Default::default()
    };
    let mut a = Mppi::new(config.clone(), Unicycle, Discs::new()).unwrap();
    let mut b = Mppi::new(config, Unicycle, Discs::new()).unwrap();
    a.reset(1);
    b.reset(2);
    let x = [-9.0, -9.0, 0.8];
    a.command(&x).unwrap();
    b.command(&x).unwrap();
    assert_ne!(a.solution().plan, b.solution().plan);
}

#[test]
fn bad_states_are_errors_not_panics() {
    let mut mppi = Mppi::new(MppiConfig::default(), Unicycle, Discs::new()).unwrap();
    let err = mppi.command(&[0.0, Real::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(err, StateError::NonFinite { index: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("state[1]"));
    let err = mppi.command(&[0.0, 0.0]).unwrap_err();
    assert_eq!(
        err,
        StateError::Dimension {
            expected: 3,
            found: 2
        }
    );
    assert_eq!(mppi.solution().status, Status::NotPlanned);
}

#[test]
fn no_finite_cost_keeps_the_previous_plan() {
    let mut mppi = Mppi::new(MppiConfig::default(), Unicycle, Discs::new()).unwrap();
    mppi.reset(0);
    let x = [-9.0, -9.0, 0.8];
    mppi.command(&x).unwrap();
    assert_eq!(mppi.solution().status, Status::Planned);
    let before = mppi.solution().plan.clone();
    mppi.cost_mut().poisoned = true;
    let u = mppi.command(&x).unwrap().to_vec();
    let s = mppi.solution();
    assert_eq!(s.status, Status::NoFiniteCost);
    assert_eq!(s.finite_samples, 0);
    assert_eq!(s.plan, before);
    assert_eq!(u, before[..2]);
}

struct Constant(Vec<Real>);

impl WarmStart for Constant {
    fn propose(&mut self, _: &[Real], _: &[Real], _: usize, mean: &mut [Real]) {
        for (i, m) in mean.iter_mut().enumerate() {
            *m = self.0[i % self.0.len()];
        }
    }
}

#[test]
fn a_non_finite_warm_start_is_rejected() {
    let mut mppi = Mppi::new(MppiConfig::default(), Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(Box::new(Constant(vec![Real::NAN, 0.0])));
    mppi.reset(0);
    mppi.command(&[-9.0, -9.0, 0.8]).unwrap();
    let s = mppi.solution();
    assert_eq!(s.status, Status::WarmStartRejected);
    assert!(s.plan.iter().all(|v| v.is_finite()));
}

/// Proposes `mean` and offers `candidate` besides it.
struct WithCandidate {
    mean: Vec<Real>,
    candidate: Vec<Real>,
}

impl WarmStart for WithCandidate {
    fn propose(&mut self, _: &[Real], _: &[Real], _: usize, mean: &mut [Real]) {
        mean.copy_from_slice(&self.mean);
    }
    fn max_candidates(&self) -> usize {
        1
    }
    fn candidates(&self) -> &[Real] {
        &self.candidate
    }
}

/// A K = 50 planner whose warm start proposes `mean` and offers `candidate`, reset to
/// seed 3.
fn with_candidate(mean: Vec<Real>, candidate: Vec<Real>) -> Mppi<Unicycle, Discs, WithCandidate> {
    let config = MppiConfig {
        samples: 50,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config, Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(WithCandidate { mean, candidate });
    mppi.reset(3);
    mppi
}

/// The noise-free cost of `plan` from `x`, computed with the scalar trait methods.
fn plan_cost(x: [Real; 3], plan: &[Real]) -> Real {
    let (mut x, cost) = (x, Discs::new());
    let mut total = 0.0;
    for (t, u) in plan.chunks_exact(2).enumerate() {
        unicycle_step(&mut x, u);
        total += cost.stage(&x, u, t).cost;
    }
    total
}

#[test]
fn the_cheaper_of_mean_and_candidate_is_sampled_around_and_both_are_samples() {
    let x = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
    // Towards the goal at full speed, against standing still turned away.
    let good: Vec<Real> = [2.0, 0.0].repeat(20);
    let bad: Vec<Real> = [0.0, 1.0].repeat(20);
    let (good_cost, bad_cost) = (plan_cost(x, &good), plan_cost(x, &bad));
    assert!(good_cost < bad_cost);
    let hm = 40;
    for (mean, candidate, chosen) in [(&bad, &good, 1), (&good, &bad, 0)] {
        let mut mppi = with_candidate(mean.clone(), candidate.clone());
        mppi.command(&x).unwrap();
        let s = mppi.solution();
        assert_eq!(s.chosen_candidate, chosen);
        assert_eq!(mppi.mean(), &good[..], "sampled around the cheaper plan");
        // Samples 0 and 1 are the mean and the candidate, without noise, scored as the
        // scalar path scores them.
        let mut v = vec![0.0; hm];
        for (k, plan) in [(0, mean), (1, candidate)] {
            mppi.sample(k, &mut v);
            assert_eq!(&v, plan);
            let expected = plan_cost(x, plan);
            assert!((mppi.costs()[k] - expected).abs() <= 1e-3 * expected.abs());
        }
        assert!(s.min_cost <= good_cost * (1.0 + 1e-6));
    }
}

#[test]
fn pure_noise_share_is_centred_on_zero() {
    let config = MppiConfig {
        samples: 50,
        exploration: 0.2,
        noise_sigma: vec![1e-3, 1e-3],
        ..Default::default()
    };
    let mut mppi = Mppi::new(config, Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(Box::new(Constant(vec![1.5, 0.5])));
    mppi.reset(0);
    mppi.command(&[-9.0, -9.0, 0.8]).unwrap();
    let hm = 20 * 2;
    let mut v = vec![0.0; hm];
    for k in 0..mppi.sample_count() {
        mppi.sample(k, &mut v);
        let centre = if k < 40 { [1.5, 0.5] } else { [0.0, 0.0] };
        for u in v.chunks_exact(2) {
            assert!((u[0] - centre[0]).abs() < 0.01 && (u[1] - centre[1]).abs() < 0.01);
        }
    }
}

#[test]
fn collisions_are_reported() {
    let mut mppi = Mppi::new(MppiConfig::default(), Unicycle, Discs::new()).unwrap();
    mppi.reset(0);
    // Start 0.8 m from a disc, heading at it: the faster samples reach it.
    let c = Discs::new().centres[0];
    mppi.command(&[c[0] - 1.8, c[1], 0.0]).unwrap();
    let s = mppi.solution();
    assert!(
        s.collision_share > 0.05 && s.collision_share < 1.0,
        "{}",
        s.collision_share
    );
    // Each sample's flag against its own rollout, re-simulated from its controls and
    // tested against the discs independently of the planner.
    let start = [c[0] - 1.8, c[1], 0.0];
    let discs = Discs::new();
    let (h, m) = (20, 2);
    let mut controls = vec![0.0; h * m];
    let mut states = vec![0.0; h * 3];
    let mut hits = 0;
    for k in 0..mppi.sample_count() {
        mppi.sample(k, &mut controls);
        mppi.rollout_states(&start, &controls, &mut states);
        let hit = states.chunks_exact(3).any(|x| {
            discs
                .centres
                .iter()
                .any(|o| (x[0] - o[0]).powi(2) + (x[1] - o[1]).powi(2) <= 1.0)
        });
        assert_eq!(mppi.collided()[k], hit, "sample {k}");
        hits += usize::from(hit);
    }
    assert_eq!(
        s.collision_share,
        hits as Real / mppi.sample_count() as Real
    );
}

#[test]
fn invalid_bounds_are_named() {
    struct Inverted;
    impl Dynamics for Inverted {
        fn state_dim(&self) -> usize {
            1
        }
        fn control_dim(&self) -> usize {
            1
        }
        fn control_bounds(&self) -> ControlBounds {
            ControlBounds::new(&[(1.0, -1.0)])
        }
        fn step<R: Num>(&self, x: &[R], _: &[R], _t: usize, next: &mut [R]) {
            next[0] = x[0];
        }
    }
    let config = MppiConfig {
        noise_sigma: vec![1.0],
        ..Default::default()
    };
    let err = Mppi::new(config, Inverted, position_cost()).err().unwrap();
    assert!(err.to_string().contains("control_bounds[0]"), "{err}");
    let err = Mppi::new(
        MppiConfig::default(),
        DoubleIntegrator { bound: 1.0 },
        Discs::new(),
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("noise_sigma"), "{err}");
}

/// c = x₀²: the first state entry's square, nothing else.
fn position_cost() -> Quadratic {
    Quadratic {
        q: [1.0, 0.0],
        r: 0.0,
        terminal: [[0.0; 2]; 2],
    }
}

/// Dynamics of `state_dim` states and one control that return NaN from `nan_from`
/// on (x' = NaN once x ≥ nan_from), else x' = x + u dt.
struct Breaking {
    state_dim: usize,
    nan_from: Real,
}

impl Dynamics for Breaking {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-1.0, 1.0)])
    }
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        for (n, &x) in next.iter_mut().zip(x) {
            *n = R::select(x.ge(self.nan_from), Real::NAN, x + u[0] * DT);
        }
    }
}

#[test]
fn zero_dimensions_and_oversized_buffers_are_refused() {
    let config = MppiConfig {
        noise_sigma: vec![1.0],
        ..Default::default()
    };
    let none = Breaking {
        state_dim: 0,
        nan_from: 1.0,
    };
    let err = Mppi::new(config.clone(), none, position_cost())
        .err()
        .unwrap();
    assert!(err.to_string().contains("`state_dim`"), "{err}");
    // 10⁷ samples × 10⁵ steps: terabytes of buffers, refused before allocating.
    let huge = MppiConfig {
        samples: 10_000_000,
        horizon: 100_000,
        ..config
    };
    let err = Mppi::new(huge, DoubleIntegrator { bound: 1.0 }, position_cost())
        .err()
        .unwrap();
    let text = err.to_string();
    assert!(text.contains("`samples`") && text.contains("GiB"), "{text}");
}

#[test]
fn dynamics_that_return_nan_leave_a_finite_plan_and_say_so() {
    let config = MppiConfig {
        noise_sigma: vec![0.5],
        samples: 64,
        horizon: 10,
        ..Default::default()
    };
    let cost = position_cost();
    // Every rollout from x = 0 stays below 0.5, so all is well at first …
    let dynamics = Breaking {
        state_dim: 2,
        nan_from: 0.5,
    };
    let mut mppi = Mppi::new(config, dynamics, cost).unwrap();
    mppi.reset(1);
    mppi.command(&[0.0, 0.0]).unwrap();
    assert_eq!(mppi.solution().status, Status::Planned);
    let before = mppi.solution().plan.clone();
    // … and from x = 0.6 every rollout turns NaN at its first step.
    let u = mppi.command(&[0.6, 0.6]).unwrap().to_vec();
    let s = mppi.solution();
    assert_eq!(s.status, Status::NoFiniteCost);
    assert_eq!(s.finite_samples, 0);
    assert!(s.plan.iter().all(|v| v.is_finite()));
    assert_eq!(s.plan, before);
    assert!(u.iter().all(|v| v.is_finite()));
}

/// Dynamics that record whether they were ever handed a control outside the bounds.
struct BoundsWatch {
    bounds: ControlBounds,
    violated: AtomicBool,
}

impl Dynamics for BoundsWatch {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        2
    }
    fn control_bounds(&self) -> ControlBounds {
        self.bounds.clone()
    }
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        if (0..R::WIDTH).any(|l| !self.bounds.contains(&[u[0].lane(l), u[1].lane(l)])) {
            self.violated.store(true, Ordering::Relaxed);
        }
        next[0] = x[0] + u[0];
        next[1] = x[1] + u[1];
    }
}

struct Origin;

impl Cost for Origin {
    fn stage<R: Num>(&self, x: &[R], _: &[R], _: usize) -> Stage<R> {
        Stage::new(x[0] * x[0] + x[1] * x[1])
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn weights_are_a_distribution(
        costs in prop::collection::vec(-1.0e5f32..1.0e5, 1..200),
        temperature in 1.0e-3f32..1.0e3,
    ) {
        let mut w = vec![0.0; costs.len()];
        let stats = softmax_weights(&costs, temperature, &mut w);
        prop_assert!(w.iter().all(|&x| x >= 0.0 && x.is_finite()));
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        prop_assert!((sum - 1.0).abs() < 1e-5, "sum {}", sum);
        prop_assert!(stats.effective_sample_size >= 1.0 - 1e-4);
        prop_assert!(stats.effective_sample_size <= costs.len() as f32 * (1.0 + 1e-4));
    }

    #[test]
    fn weights_match_the_direct_formula(
        costs in prop::collection::vec(
            prop_oneof![
                8 => 0.0f32..1.0e3,
                2 => -1.0e3f32..0.0,
                2 => 1.0e4f32..1.0e5,
                1 => Just(1.0e30),
                1 => Just(Real::INFINITY),
                1 => Just(Real::NEG_INFINITY),
                1 => Just(Real::NAN),
            ],
            1..300,
        ),
        temperature in 1.0e-3f32..1.0e3,
    ) {
        // Block by block against each block's own minimum, then combined: the weights,
        // the mean cost and the effective sample size of exp(−(S − min S)/λ) / Z in f64.
        let mut w = vec![0.0; costs.len()];
        let stats = softmax_weights(&costs, temperature, &mut w);
        let finite: Vec<f64> = costs.iter().filter(|c| c.is_finite()).map(|&c| f64::from(c)).collect();
        prop_assert_eq!(stats.finite, finite.len());
        if finite.is_empty() {
            prop_assert!(w.iter().all(|&x| x == 0.0));
            return Ok(());
        }
        let min = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let e: Vec<f64> = costs
            .iter()
            .map(|&c| if c.is_finite() { (-(f64::from(c) - min) / f64::from(temperature)).exp() } else { 0.0 })
            .collect();
        let z: f64 = e.iter().sum();
        for (k, (&got, &e)) in w.iter().zip(&e).enumerate() {
            let want = e / z;
            prop_assert!(
                (f64::from(got) - want).abs() <= 1e-7 + 2e-6 * want,
                "sample {}: {} against {}", k, got, want
            );
        }
        let mean = finite.iter().sum::<f64>() / finite.len() as f64;
        prop_assert!((f64::from(stats.mean_cost) - mean).abs() <= 1e-5 * mean.abs().max(1.0));
        let ess = z * z / e.iter().map(|e| e * e).sum::<f64>();
        prop_assert!((f64::from(stats.effective_sample_size) - ess).abs() <= 1e-4 * ess);
    }

    #[test]
    fn weights_ignore_a_constant_shift(
        costs in prop::collection::vec(0u32..100_000, 1..200),
        shift in -1_000_000i32..1_000_000,
        temperature in 1.0e-2f32..1.0e3,
    ) {
        // Integer costs below 2²⁴ are exact in f32, so the shift must not change a bit.
        let base: Vec<Real> = costs.iter().map(|&c| c as Real).collect();
        let shifted: Vec<Real> = costs.iter().map(|&c| (c as i64 + shift as i64) as Real).collect();
        let (mut a, mut b) = (vec![0.0; base.len()], vec![0.0; base.len()]);
        softmax_weights(&base, temperature, &mut a);
        softmax_weights(&shifted, temperature, &mut b);
        prop_assert_eq!(a, b);
    }

    #[test]
    fn weights_concentrate_on_the_best_as_temperature_vanishes(
        others in prop::collection::vec(0.0f32..1000.0, 1..100),
        gap in 0.1f32..10.0,
        best in 0usize..100,
    ) {
        let mut costs = others.clone();
        let best = best % (costs.len() + 1);
        let min_other = others.iter().cloned().fold(Real::INFINITY, Real::min);
        costs.insert(best, min_other - gap);
        let mut w = vec![0.0; costs.len()];
        let mut last = 0.0;
        for temperature in [10.0 * gap, gap, gap / 10.0, gap / 100.0] {
            softmax_weights(&costs, temperature, &mut w);
            prop_assert!(w[best] >= last - 1e-6, "the best weight fell as λ fell");
            last = w[best];
        }
        prop_assert!(last > 1.0 - 1e-6, "best weight {}", last);
    }

    #[test]
    fn every_rolled_out_control_respects_the_bounds(
        lo in prop::array::uniform2(-3.0f32..0.0),
        width in prop::array::uniform2(0.0f32..3.0),
        sigma in prop::array::uniform2(0.01f32..5.0),
        proposal in prop::array::uniform2(-10.0f32..10.0),
        exploration in 0.0f32..=1.0,
        seed in any::<u64>(),
    ) {
        let bounds = ControlBounds::new(&[(lo[0], lo[0] + width[0]), (lo[1], lo[1] + width[1])]);
        let dynamics = BoundsWatch { bounds: bounds.clone(), violated: AtomicBool::new(false) };
        let config = MppiConfig {
            samples: 64,
            horizon: 8,
            noise_sigma: sigma.to_vec(),
            exploration,
            chunk_size: 16,
            ..Default::default()
        };
        let mut mppi = Mppi::new(config, dynamics, Origin)
            .unwrap()
            .with_warm_start(Box::new(Constant(proposal.to_vec())));
        mppi.reset(seed);
        for _ in 0..3 {
            mppi.command(&[1.0, -1.0]).unwrap();
            let mut v = vec![0.0; 8 * 2];
            for k in 0..mppi.sample_count() {
                mppi.sample(k, &mut v);
                prop_assert!(bounds.contains(&v));
            }
            prop_assert!(bounds.contains(&mppi.solution().plan));
        }
        prop_assert!(!mppi.dynamics().violated.load(Ordering::Relaxed));
    }
}

/// The infinite-horizon discrete LQR value matrix P for A, B, Q, R (Riccati iteration).
fn lqr_value(q: [f64; 2], r: f64) -> [[f64; 2]; 2] {
    let dt = DT as f64;
    let a = [[1.0, dt], [0.0, 1.0]];
    let b = [0.0, dt];
    let mut p = [[q[0], 0.0], [0.0, q[1]]];
    for _ in 0..100_000 {
        // AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q
        let pb = [
            p[0][0] * b[0] + p[0][1] * b[1],
            p[1][0] * b[0] + p[1][1] * b[1],
        ];
        let bpb = b[0] * pb[0] + b[1] * pb[1];
        let atpb = [
            a[0][0] * pb[0] + a[1][0] * pb[1],
            a[0][1] * pb[0] + a[1][1] * pb[1],
        ];
        let mut next = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                let mut apa = 0.0;
                for k in 0..2 {
                    for l in 0..2 {
                        apa += a[k][i] * p[k][l] * a[l][j];
                    }
                }
                next[i][j] = apa - atpb[i] * atpb[j] / (r + bpb) + if i == j { q[i] } else { 0.0 };
            }
        }
        p = next;
    }
    p
}

#[test]
fn closed_loop_double_integrator_is_near_the_lqr_optimum() {
    // Cost Σ_{t≥0} x_{t+1}ᵀQx_{t+1} + u_tᵀRu_t = Σ_{t≥0} (x_tᵀQx_t + u_tᵀRu_t) − x₀ᵀQx₀,
    // so the optimum from x₀ is x₀ᵀ(P − Q)x₀ with P the LQR value matrix. With the
    // terminal cost xᵀPx the finite-horizon problem MPPI solves has the same optimum, so
    // the only gap left is MPPI's sampling error.
    let (q, r) = ([1.0, 0.1], 0.1);
    let p = lqr_value(q, r);
    let x0 = [2.0f64, 0.0];
    let optimum = p[0][0] * x0[0] * x0[0] + 2.0 * p[0][1] * x0[0] * x0[1] + p[1][1] * x0[1] * x0[1]
        - q[0] * x0[0] * x0[0]
        - q[1] * x0[1] * x0[1];

    let cost = Quadratic {
        q: [q[0] as Real, q[1] as Real],
        r: r as Real,
        terminal: [
            [p[0][0] as Real, p[0][1] as Real],
            [p[1][0] as Real, p[1][1] as Real],
        ],
    };
    let config = MppiConfig {
        samples: 1000,
        horizon: 20,
        temperature: 0.5,
        noise_sigma: vec![1.0],
        exploration: 0.0,
        warm_start: WarmStartKind::Shift,
        iterations: 3,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config, DoubleIntegrator { bound: 100.0 }, cost).unwrap();
    mppi.reset(7);
    let mut x = [x0[0] as Real, x0[1] as Real];
    let mut total = 0.0f64;
    for _ in 0..150 {
        let u = mppi.command(&x).unwrap().to_vec();
        let mut next = [0.0; 2];
        DoubleIntegrator { bound: 100.0 }.step(&x, &u, 0, &mut next);
        x = next;
        total += mppi.cost().stage(&x, &u, 0).cost as f64;
    }
    // The closed loop can never beat the optimum (up to f32 rounding). With K = 1000,
    // λ = 0.5 and three iterations per step the gap is MPPI's sampling error: measured
    // 0.8–3.1% over seeds 0..6 (1.6% for this seed). 5% leaves room for that spread and
    // still fails on any real error (a wrong weight, a lost sample, a biased update:
    // λ = 0.05 or σ = 2 already give 18% and 110%).
    let gap = total / optimum - 1.0;
    assert!(
        gap > -1e-3,
        "closed loop {total} beat the optimum {optimum}"
    );
    assert!(
        gap < 0.05,
        "closed loop {total} vs LQR optimum {optimum}: gap {gap:.4}"
    );
    assert!(
        x[0].abs() < 0.05 && x[1].abs() < 0.05,
        "did not reach the origin: {x:?}"
    );
}

#[test]
fn a_non_finite_candidate_is_never_sampled_nor_chosen_and_is_counted() {
    let x = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
    let mut poisoned: Vec<Real> = [0.0, 0.0].repeat(20);
    poisoned[7] = Real::NAN;
    let mut mppi = with_candidate([1.0, 0.0].repeat(20), poisoned);
    mppi.command(&x).unwrap();
    let s = mppi.solution();
    assert_eq!((s.chosen_candidate, s.rejected_candidates), (0, 1));
    assert!(s.plan.iter().all(|v| v.is_finite()));
    let mut v = vec![0.0; 40];
    mppi.sample(1, &mut v);
    assert!(v.iter().all(|u| u.is_finite()), "{v:?}");
}

#[test]
#[should_panic(expected = "whole plans")]
fn candidates_that_are_not_whole_plans_are_refused_loudly() {
    let mut mppi = with_candidate([1.0, 0.0].repeat(20), vec![0.0; 39]);
    let _ = mppi.command(&[-9.0, -9.0, 0.8]);
}

#[test]
fn the_planners_own_pool_gives_the_same_plans() {
    let base = MppiConfig {
        samples: 300,
        chunk_size: 16,
        ..Default::default()
    };
    let reference = closed_loop_bits(&base, 1, false);
    for threads in [1, 2, 3] {
        let own = MppiConfig {
            threads: Some(threads),
            ..base.clone()
        };
        assert!(
            closed_loop_bits(&own, 1, false) == reference,
            "{threads} threads"
        );
    }
    let none = MppiConfig {
        threads: Some(0),
        ..base
    };
    let err = Mppi::new(none, Unicycle, Discs::new())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("threads"), "{err}");
}

#[test]
fn the_own_pools_sections_are_counted() {
    // H = 20, m = 2. K = 300: five chunks of rollouts, one section per iteration (each
    // block is weighed and summed in it; what is left after it is serial). K = 64: one
    // chunk, nothing to share out.
    let count = |samples: usize, threads: Option<usize>, iterations: usize| {
        let config = MppiConfig {
            samples,
            iterations,
            threads,
            ..Default::default()
        };
        let mut mppi = Mppi::new(config, Unicycle, Discs::new()).unwrap();
        mppi.reset(3);
        let _ = mppi.command(&[-9.0, -9.0, 0.8]).unwrap();
        let s = mppi.solution();
        assert!(s.helped_sections <= s.pool_sections);
        s.pool_sections
    };
    assert_eq!(count(300, Some(2), 1), 1);
    assert_eq!(count(300, Some(3), 2), 2);
    assert_eq!(count(64, Some(2), 2), 0);
    assert_eq!(count(300, Some(1), 2), 0);
    assert_eq!(pool(2).install(|| count(300, None, 1)), 0);
}

/// A cost that panics at one horizon step of every rollout.
struct Panics;

impl Cost for Panics {
    fn stage<R: Num>(&self, x: &[R], _: &[R], t: usize) -> Stage<R> {
        assert!(t != 5, "the cost panicked");
        Stage::new(x[0] * 0.0)
    }
}

#[test]
fn a_panic_in_a_parallel_rollout_reaches_the_caller() {
    // The own pool would abort the process if a panic reached its threads; the planner
    // catches it and hands it on, as rayon does.
    for threads in [None, Some(1), Some(2), Some(3)] {
        let config = MppiConfig {
            samples: 300,
            chunk_size: 16,
            threads,
            ..Default::default()
        };
        let mut mppi = Mppi::new(config, Unicycle, Panics).unwrap();
        mppi.reset(1);
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            mppi.command(&[0.0, 0.0, 0.0]).map(<[Real]>::to_vec)
        }));
        let payload = caught.expect_err("the panic reached the caller");
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied());
        assert_eq!(message, Some("the cost panicked"), "threads: {threads:?}");
    }
}

#[test]
fn recorded_rollouts_are_the_states_each_sample_reached() {
    let x = [-9.0, -9.0, 0.8];
    let config = MppiConfig {
        samples: 37,
        record_rollouts: true,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config.clone(), Unicycle, Discs::new()).unwrap();
    mppi.reset(5);
    mppi.command(&x).unwrap();
    let (hm, hn) = (20 * 2, 20 * 3);
    let (mut v, mut recorded, mut simulated) = (vec![0.0; hm], vec![0.0; hn], vec![0.0; hn]);
    for k in [0, 1, 8, 36] {
        mppi.sample(k, &mut v);
        assert!(mppi.sampled_states(k, &mut recorded));
        mppi.rollout_states(&x, &v, &mut simulated);
        for (a, b) in recorded.iter().zip(&simulated) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "sample {k}: {a} vs {b}"
            );
        }
    }
    // Off by default, and the plans do not depend on it.
    let plain = MppiConfig {
        record_rollouts: false,
        ..config.clone()
    };
    let mut other = Mppi::new(plain.clone(), Unicycle, Discs::new()).unwrap();
    other.reset(5);
    other.command(&x).unwrap();
    assert!(!other.sampled_states(0, &mut recorded));
    assert_eq!(other.solution().plan, mppi.solution().plan);
    // The memory check counts the record: 37 samples padded to whole lane blocks × H 20
    // × n 3 reals more.
    let (with, without) = (
        tmppi::planning_memory(&config, 2, 3).unwrap(),
        tmppi::planning_memory(&plain, 2, 3).unwrap(),
    );
    let padded = 37usize.div_ceil(tmppi::LANES) * tmppi::LANES;
    assert_eq!(with - without, (padded * 20 * 3 * 4) as u64);
}

/// A hand-written lane path with a slip (lane 5's stage cost off by 10⁻³) beside a
/// correct scalar path: `check_lanes` names the quantity and the case.
#[test]
fn check_lanes_finds_a_slip_in_hand_written_lanes() {
    struct Slipped;
    impl Cost for Slipped {
        fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
            Stage::new(x[0].square())
        }
        fn stage_lanes(
            &self,
            x: &[tmppi::Lanes],
            u: &[tmppi::Lanes],
            t: usize,
        ) -> Stage<tmppi::Lanes> {
            let mut stage = self.stage(x, u, t);
            stage.cost[5] += 1e-3;
            stage
        }
    }
    let states: Vec<Real> = (0..40).map(|i| i as Real * 0.1).collect();
    let controls = vec![0.5; 20];
    let d = DoubleIntegrator { bound: 1.0 };
    let err = tmppi::check_lanes(&d, &Slipped, &states, &controls, 0).unwrap_err();
    assert_eq!((err.what.as_str(), err.case), ("stage cost", 5));
    assert!(err.to_string().contains("stage cost of case 5"), "{err}");
    // The correct model passes, every case on every vector unit.
    tmppi::check_lanes(&d, &position_cost(), &states, &controls, 0).unwrap();
}

/// x' = x + u dt in m dimensions, control i bounded to [−0.3 − 0.1 i, 0.2 + 0.1 i].
struct Integrator {
    m: usize,
}

impl Dynamics for Integrator {
    fn state_dim(&self) -> usize {
        self.m
    }
    fn control_dim(&self) -> usize {
        self.m
    }
    fn control_bounds(&self) -> ControlBounds {
        let bounds: Vec<_> = (0..self.m)
            .map(|i| (-0.3 - 0.1 * i as Real, 0.2 + 0.1 * i as Real))
            .collect();
        ControlBounds::new(&bounds)
    }
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        for ((n, &x), &u) in next.iter_mut().zip(x).zip(u) {
            *n = x + u * DT;
        }
    }
}

/// Σ x².
struct SquaredNorm;

impl Cost for SquaredNorm {
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        Stage::new(x.iter().fold(R::splat(0.0), |s, &x| s + x * x))
    }
}

#[test]
fn every_sample_is_the_clamped_noise_around_its_centre_for_any_control_count() {
    // Control counts 1–4 take the planner's paths compiled per count, 5 and 6 the general one; 37
    // samples end in a partial lane block.
    for m in 1..=6 {
        let sigma: Vec<Real> = (0..m).map(|i| 0.5 + 0.25 * i as Real).collect();
        let config = MppiConfig {
            samples: 37,
            horizon: 5,
            exploration: 0.3,
            noise_sigma: sigma.clone(),
            ..Default::default()
        };
        let mean_samples = config.mean_samples();
        let ControlBounds { lower, upper } = Integrator { m }.control_bounds();
        let control: Vec<Real> = (0..m).map(|i| 0.05 * (i + 1) as Real).collect();
        let mut mppi = Mppi::new(config, Integrator { m }, SquaredNorm)
            .unwrap()
            .with_warm_start(Box::new(Constant(control.clone())));
        mppi.reset(11);
        mppi.command(&vec![0.1; m]).unwrap();
        let (mut sample, mut normals) = (vec![0.0; 5 * m], vec![0.0; 5 * m]);
        for k in 0..37 {
            mppi.sample(k, &mut sample);
            tmppi::noise::NormalStream::new(tmppi::noise::stream_key(11, 0, 0, k as u64))
                .fill(&mut normals);
            for (j, (&v, &e)) in sample.iter().zip(&normals).enumerate() {
                let i = j % m;
                let centre = if k < mean_samples { control[i] } else { 0.0 };
                // centre + σε with one rounding (a fused multiply-add).
                let expected = sigma[i].mul_add(e, centre).clamp(lower[i], upper[i]);
                assert_eq!(
                    v.to_bits(),
                    expected.to_bits(),
                    "m {m}, sample {k}, entry {j}: {v} against {expected}"
                );
            }
        }
    }
}

/// A cost of zero everywhere: a sample's cost is its control-cost term alone.
struct Free;

impl Cost for Free {
    fn stage<R: Num>(&self, x: &[R], _: &[R], _: usize) -> Stage<R> {
        Stage::new(x[0] * 0.0)
    }
}

#[test]
fn noise_abs_cost_puts_the_noises_magnitude_in_the_control_cost() {
    // With nothing else to pay, S_k = λ Σ_t U_tᵀ Σ⁻¹ ε_t (signed), or with |ε_t|, ε the
    // post-clamp noise V − U: checked in f64 from the planner's own samples.
    let (mean, sigma, lambda): ([Real; 2], [Real; 2], Real) = ([1.5, -0.5], [0.5, 0.25], 2.0);
    for abs in [false, true] {
        let config = MppiConfig {
            samples: 40,
            horizon: 6,
            temperature: lambda,
            noise_sigma: sigma.to_vec(),
            exploration: 0.0,
            control_cost: true,
            noise_abs_cost: abs,
            ..Default::default()
        };
        let mut mppi = Mppi::new(config, Unicycle, Free)
            .unwrap()
            .with_warm_start(Box::new(Constant(mean.to_vec())));
        mppi.reset(4);
        mppi.command(&[0.0, 0.0, 0.0]).unwrap();
        let mut v = vec![0.0; 12];
        let mut signs = [0, 0];
        for k in 0..40 {
            mppi.sample(k, &mut v);
            let mut want = 0.0f64;
            for u in v.chunks_exact(2) {
                for i in 0..2 {
                    let noise = f64::from(u[i]) - f64::from(mean[i]);
                    signs[usize::from(noise > 0.0)] += 1;
                    let noise = if abs { noise.abs() } else { noise };
                    want += f64::from(mean[i] / (sigma[i] * sigma[i])) * noise;
                }
            }
            want *= f64::from(lambda);
            let got = f64::from(mppi.costs()[k]);
            assert!(
                (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "abs {abs}, sample {k}: {got} against {want}"
            );
        }
        assert!(
            signs[0] > 0 && signs[1] > 0,
            "noise of both signs: {signs:?}"
        );
    }
    let refused = MppiConfig {
        noise_abs_cost: true,
        control_cost: false,
        noise_sigma: vec![1.0, 1.0],
        ..Default::default()
    };
    let err = Mppi::new(refused, Unicycle, Free)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("noise_abs_cost"), "{err}");
}

#[test]
fn sample_null_action_makes_a_sample_the_zero_plan_in_every_iteration() {
    let x = [-9.0, -9.0, std::f32::consts::FRAC_PI_4];
    let config = MppiConfig {
        samples: 50,
        iterations: 3,
        sample_null_action: true,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config.clone(), Unicycle, Discs::new()).unwrap();
    mppi.reset(3);
    mppi.command(&x).unwrap();
    let (hm, null) = (40, vec![0.0; 40]);
    let mut v = vec![0.0; hm];
    // The last iteration's sample 0 is the zero plan, its cost the plan's.
    mppi.sample(0, &mut v);
    assert_eq!(v, null);
    let expected = plan_cost(x, &null);
    assert!((mppi.costs()[0] - expected).abs() <= 1e-3 * expected.abs());
    mppi.sample(1, &mut v);
    assert_ne!(v, null);
    // Without it, the same seed draws sample 0 around the mean.
    let mut plain = Mppi::new(
        MppiConfig {
            sample_null_action: false,
            ..config
        },
        Unicycle,
        Discs::new(),
    )
    .unwrap();
    plain.reset(3);
    plain.command(&x).unwrap();
    plain.sample(0, &mut v);
    assert_ne!(v, null);
    // With candidates it comes after the mean and the candidates.
    let good: Vec<Real> = [2.0, 0.0].repeat(20);
    let bad: Vec<Real> = [0.0, 1.0].repeat(20);
    let config = MppiConfig {
        samples: 50,
        sample_null_action: true,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config, Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(WithCandidate {
            mean: bad.clone(),
            candidate: good.clone(),
        });
    mppi.reset(3);
    mppi.command(&x).unwrap();
    assert_eq!(mppi.solution().chosen_candidate, 1);
    for (k, plan) in [(0, &bad), (1, &good), (2, &null)] {
        mppi.sample(k, &mut v);
        assert_eq!(&v, plan, "sample {k}");
    }
}

/// Proposes zeros and offers `plan` as a candidate on the steps it is given.
struct Sometimes {
    plan: Vec<Real>,
    offer: bool,
}

impl WarmStart for Sometimes {
    fn propose(&mut self, _: &[Real], _: &[Real], _: usize, mean: &mut [Real]) {
        mean.fill(0.0);
    }
    fn max_candidates(&self) -> usize {
        1
    }
    fn candidates(&self) -> &[Real] {
        if self.offer { &self.plan } else { &[] }
    }
}

#[test]
fn a_step_without_candidates_plans_as_a_warm_start_without_them() {
    let x = [-9.0, -9.0, 0.8];
    let config = MppiConfig {
        samples: 50,
        ..Default::default()
    };
    let mut zero = Mppi::new(config.clone(), Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(Box::new(Constant(vec![0.0])));
    let mut sometimes = Mppi::new(config, Unicycle, Discs::new())
        .unwrap()
        .with_warm_start(Sometimes {
            plan: [2.0, 0.0].repeat(20),
            offer: false,
        });
    zero.reset(6);
    sometimes.reset(6);
    for step in 0..4 {
        sometimes.warm_start_mut().offer = step == 2;
        let u = zero.command(&x).unwrap().to_vec();
        let v = sometimes.command(&x).unwrap().to_vec();
        if step == 2 {
            assert_eq!(sometimes.solution().chosen_candidate, 1);
            continue;
        }
        assert_eq!(u, v, "step {step}");
        assert_eq!(zero.costs(), sometimes.costs(), "step {step}");
        assert_eq!(sometimes.solution().chosen_candidate, 0);
    }
}
