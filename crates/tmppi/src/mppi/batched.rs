//! MPPI over a problem evaluated for every sample at once, one horizon step at a time:
//! what a model written in another language offers (the Python bindings' numpy
//! callbacks), where a call per sample would cost more than the arithmetic.
//!
//! [`BatchMppi`] is [`crate::Mppi`] with the rollout done by a [`BatchProblem`]: the
//! same noise streams, clamping, warm start, weights, weighted mean and smoothing, so a
//! seed gives the same samples as the native planner, and a problem that computes what
//! a native one computes (in the same float32 operations) gives the same plan. The
//! problem runs on the calling thread. A warm start with candidates
//! ([`BatchMppi::with_warm_start`]) has them scored through the problem too, in calls
//! of as many rows as there are plans to score.
//!
//! ```
//! use tmppi::{BatchMppi, BatchProblem, ControlBounds, MppiConfig, Real};
//!
//! /// x' = x + 0.1·u for every sample; cost (x − 1)².
//! struct Line;
//! impl BatchProblem for Line {
//!     type Error = std::convert::Infallible;
//!     fn step(&mut self, _t: usize, x: &[Real], u: &[Real], next: &mut [Real]) -> Result<(), Self::Error> {
//!         for ((n, x), u) in next.iter_mut().zip(x).zip(u) { *n = x + u * 0.1; }
//!         Ok(())
//!     }
//!     fn stage_costs(&mut self, _t: usize, x: &[Real], _u: &[Real], cost: &mut [Real]) -> Result<(), Self::Error> {
//!         for (c, x) in cost.iter_mut().zip(x) { *c = (x - 1.0) * (x - 1.0); }
//!         Ok(())
//!     }
//! }
//!
//! let config = MppiConfig { samples: 200, horizon: 10, noise_sigma: vec![0.5], ..Default::default() };
//! let mut mppi = BatchMppi::new(config, 1, ControlBounds::new(&[(-1.0, 1.0)]))?;
//! mppi.reset(42);
//! let mut x = 0.0;
//! for _ in 0..30 {
//!     x += mppi.command(&[x], &mut Line)?[0] * 0.1;
//! }
//! assert!((x - 1.0).abs() < 0.1, "x = {x}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use super::reduce::{Shares, Weigh};
use super::rollout::{ControlCosts, Draws};
use super::{Pass, PlanError};
use crate::{
    ConfigError, ControlBounds, Controller, Cost, Dynamics, LANES, Lanes, Mppi, MppiConfig, Num,
    Real, Solution, Stage, WarmStart,
};

/// Dynamics and a cost evaluated for all K samples at once, one step of the horizon at a
/// time. Arrays are row-major: states K × n, controls K × m, costs K; when a warm start's
/// candidates are scored (without noise, before the samples), the rows are those plans
/// instead, at most [`crate::MAX_CANDIDATES`] + 1 (the mean and each candidate), so the
/// row count is the arrays' length over n, m or 1.
pub trait BatchProblem {
    /// What a failed evaluation returns (it ends the planning step, which keeps the
    /// plan and the step counter as they were).
    type Error;
    /// Writes every sample's next state from its state and control at horizon step `t`.
    fn step(
        &mut self,
        t: usize,
        states: &[Real],
        controls: &[Real],
        next: &mut [Real],
    ) -> Result<(), Self::Error>;
    /// Writes every sample's stage cost of the state it reached at step `t` (and the
    /// control that took it there). A non-finite cost leaves the sample out.
    fn stage_costs(
        &mut self,
        t: usize,
        states: &[Real],
        controls: &[Real],
        costs: &mut [Real],
    ) -> Result<(), Self::Error>;
    /// Writes every sample's terminal cost of its last state and returns true, or returns
    /// false (the default) when there is none.
    fn terminal_costs(&mut self, states: &[Real], costs: &mut [Real]) -> Result<bool, Self::Error> {
        let _ = (states, costs);
        Ok(false)
    }
}

/// The arrays of a batched planning step, allocated once.
struct Buffers {
    states: Vec<Real>,
    next: Vec<Real>,
    controls: Vec<Real>,
    stage: Vec<Real>,
    /// Per block of samples, which lanes are sampled around the mean.
    around_mean: Vec<Lanes>,
}

/// The dimensions and bounds of a batched problem, as the planner's own dynamics. Its
/// rollouts never run: [`BatchMppi`] rolls out, and scores its warm start's candidates,
/// through the [`BatchProblem`].
struct Shape {
    state_dim: usize,
    bounds: ControlBounds,
}

impl Dynamics for Shape {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn control_dim(&self) -> usize {
        self.bounds.dim()
    }
    fn control_bounds(&self) -> ControlBounds {
        self.bounds.clone()
    }
    fn step<R: Num>(&self, x: &[R], _u: &[R], _t: usize, next: &mut [R]) {
        next.copy_from_slice(x);
    }
}

impl Cost for Shape {
    fn stage<R: Num>(&self, _x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        Stage::new(R::splat(0.0))
    }
}

/// MPPI whose rollouts a [`BatchProblem`] evaluates (see the module).
pub struct BatchMppi {
    mppi: Mppi<Shape, Shape>,
    buffers: Buffers,
}

impl BatchMppi {
    /// The planner for states of `state_dim` entries and controls within `bounds` (one
    /// pair per control), with `config` (its warm start one of the built-in kinds).
    /// `record_rollouts` is refused: the states are the problem's.
    pub fn new(
        config: MppiConfig,
        state_dim: usize,
        bounds: ControlBounds,
    ) -> Result<Self, ConfigError> {
        if config.record_rollouts {
            return Err(ConfigError::Invalid {
                field: "record_rollouts".into(),
                reason: "a batched problem's states are its own: they are not recorded".into(),
            });
        }
        let (k, m) = (config.samples, bounds.dim());
        let shape = || Shape {
            state_dim,
            bounds: bounds.clone(),
        };
        let mppi = Mppi::new(config, shape(), shape())?;
        // Rows for the K samples, or for the mean and the candidates if more.
        let rows = k.max(crate::MAX_CANDIDATES + 1);
        let buffers = Buffers {
            states: vec![0.0; rows * state_dim],
            next: vec![0.0; rows * state_dim],
            controls: vec![0.0; rows * m],
            stage: vec![0.0; rows],
            around_mean: vec![Lanes::ZERO; k.div_ceil(LANES)],
        };
        Ok(Self { mppi, buffers })
    }

    /// Replaces the warm start ([`Mppi::with_warm_start`]); its candidates are scored
    /// through the problem, in calls of one row per plan scored.
    pub fn with_warm_start(self, warm_start: impl WarmStart + 'static) -> Self {
        let warm_start: Box<dyn WarmStart> = Box::new(warm_start);
        Self {
            mppi: self.mppi.with_warm_start(warm_start),
            buffers: self.buffers,
        }
    }

    /// Starts a new episode: forgets the plan and reseeds the sampling.
    pub fn reset(&mut self, seed: u64) {
        self.mppi.reset(seed);
    }

    /// The mean U of the last iteration (H × m; [`Mppi::mean`]).
    pub fn mean(&self) -> &[Real] {
        self.mppi.mean()
    }

    /// Plans from `state` with `problem` and returns the control to apply now. An error
    /// of the problem (or a bad state) keeps the plan and the step counter as they were.
    pub fn command<P: BatchProblem>(
        &mut self,
        state: &[Real],
        problem: &mut P,
    ) -> Result<&[Real], PlanError<P::Error>> {
        self.mppi.plan_batched(state, problem, &mut self.buffers)
    }

    /// The last planning step's plan and diagnostics.
    pub fn solution(&self) -> &Solution {
        self.mppi.solution()
    }

    /// The settings.
    pub fn config(&self) -> &MppiConfig {
        self.mppi.config()
    }

    /// The last iteration's sample costs (K).
    pub fn costs(&self) -> &[Real] {
        self.mppi.costs()
    }

    /// The last iteration's sample weights (K).
    pub fn weights(&self) -> &[Real] {
        self.mppi.weights()
    }

    /// Writes sample `k`'s controls (H × m, clamped) of the last iteration into `out`.
    pub fn sample(&self, k: usize, out: &mut [Real]) {
        self.mppi.sample(k, out);
    }

    /// The control bounds.
    pub fn bounds(&self) -> &ControlBounds {
        self.mppi.bounds()
    }

    /// Replaces the plan ([`Mppi::set_plan`]).
    pub fn set_plan(&mut self, plan: &[Real]) -> Result<(), ConfigError> {
        self.mppi.set_plan(plan)
    }
}

impl<D: Dynamics, C: Cost, W: WarmStart> Mppi<D, C, W> {
    /// One planning step from `state` with `problem` evaluating the rollouts, time-major,
    /// on the calling thread, in place of the planner's own dynamics and cost (which
    /// only give the dimensions and bounds); `buffers` are the step's K × n and K × m
    /// arrays. The samples are drawn exactly as [`Controller::command`] draws them.
    fn plan_batched<P: BatchProblem>(
        &mut self,
        state: &[Real],
        problem: &mut P,
        buffers: &mut Buffers,
    ) -> Result<&[Real], PlanError<P::Error>> {
        self.plan(state, |mppi, pass| match pass {
            Pass::Candidates(rows) => mppi.score_candidates_batched(rows, problem, buffers),
            Pass::Samples(iteration) => mppi.roll_out_batched(iteration, problem, buffers),
        })
    }

    /// [`Self::score_candidates`] through a [`BatchProblem`]: the first `rows` pinned
    /// plans rolled out without noise, one call per horizon step for all of them, their
    /// costs (without the control-cost term) into `costs[..rows]`, summed in the order
    /// the native kernel sums them.
    fn score_candidates_batched<P: BatchProblem>(
        &mut self,
        rows: usize,
        problem: &mut P,
        buffers: &mut Buffers,
    ) -> Result<(), P::Error> {
        let (hm, m, n) = (self.mean.len(), self.control_dim, self.state_dim);
        let rows_of = (
            &mut buffers.states[..rows * n],
            &mut buffers.next[..rows * n],
            &mut buffers.controls[..rows * m],
            &mut buffers.stage[..rows],
        );
        let pinned = &self.pinned;
        roll_rows(
            problem,
            &self.state,
            hm / m,
            rows_of,
            &mut self.costs[..rows],
            |t, controls| {
                for (u, plan) in controls.chunks_exact_mut(m).zip(pinned.chunks_exact(hm)) {
                    u.copy_from_slice(&plan[t * m..(t + 1) * m]);
                }
            },
        )
    }

    /// [`Self::roll_out`] through a [`BatchProblem`]: every block of samples drawn,
    /// then per horizon step one call for every sample's next state and one for their
    /// stage costs. No sample collides.
    fn roll_out_batched<P: BatchProblem>(
        &mut self,
        iteration: u64,
        problem: &mut P,
        buffers: &mut Buffers,
    ) -> Result<(), P::Error> {
        let (hm, m, n) = (self.mean.len(), self.control_dim, self.state_dim);
        let k = self.config.samples;
        let mut samples = std::mem::take(&mut self.samples);
        let mut costs = std::mem::take(&mut self.costs);
        let rollout = self.rollout(iteration);
        let Buffers {
            states,
            next,
            controls,
            stage,
            around_mean,
        } = buffers;
        let rows = (
            &mut states[..k * n],
            &mut next[..k * n],
            &mut controls[..k * m],
            &mut stage[..k],
        );
        // Drawn, and their control costs added below, in code for the vector unit.
        self.simd.run(Draws {
            rollout: &rollout,
            samples: &mut samples,
            around_mean,
        });
        // The padding past K stays at 0, as the native kernel leaves it.
        costs[k..].fill(0.0);
        let result = roll_rows(
            problem,
            rollout.state,
            hm / m,
            rows,
            &mut costs[..k],
            |t, controls| {
                for (j, u) in controls.chunks_exact_mut(m).enumerate() {
                    let block = &samples[(j / LANES) * hm..];
                    for (i, u_i) in u.iter_mut().enumerate() {
                        *u_i = block[t * m + i][j % LANES];
                    }
                }
            },
        );
        if result.is_ok() && rollout.control_cost.is_some() {
            self.simd.run(ControlCosts {
                rollout: &rollout,
                samples: &samples,
                around_mean,
                costs: &mut costs,
            });
        }
        if result.is_ok() {
            self.simd.run(Weigh {
                first: 0,
                samples: &samples,
                costs: &costs,
                shares: Shares::new(
                    &self.config,
                    hm,
                    &mut self.weights,
                    &mut self.shares,
                    &mut self.block_sums,
                ),
            });
        }
        (self.samples, self.costs) = (samples, costs);
        self.collided.fill(false);
        result
    }
}

/// Rolls rows of states, each from `start`, out through `problem` over `horizon` steps,
/// `controls_at(t, controls)` writing the rows' controls of step t, and writes each
/// row's summed stage and terminal costs into `costs`, in the order the native kernel
/// sums them. `(states, next, controls, stage)` are the rows' buffers.
fn roll_rows<P: BatchProblem>(
    problem: &mut P,
    start: &[Real],
    horizon: usize,
    (mut states, mut next, controls, stage): (&mut [Real], &mut [Real], &mut [Real], &mut [Real]),
    costs: &mut [Real],
    mut controls_at: impl FnMut(usize, &mut [Real]),
) -> Result<(), P::Error> {
    for x in states.chunks_exact_mut(start.len()) {
        x.copy_from_slice(start);
    }
    costs.fill(0.0);
    for t in 0..horizon {
        controls_at(t, controls);
        problem.step(t, states, controls, next)?;
        problem.stage_costs(t, next, controls, stage)?;
        for (total, &c) in costs.iter_mut().zip(stage.iter()) {
            *total += c;
        }
        std::mem::swap(&mut states, &mut next);
    }
    if problem.terminal_costs(states, stage)? {
        for (total, &c) in costs.iter_mut().zip(stage.iter()) {
            *total += c;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::WarmStartKind;
    use crate::demo::{RingDiscs, START, Unicycle};

    /// A native problem evaluated one sample at a time on `Real` (its `Num` code for one
    /// lane), as a batched problem: what a port of the model to another language does.
    /// It fails at its `fail_at`-th call, if given.
    struct Scalar {
        calls: usize,
        fail_at: Option<usize>,
    }

    impl Scalar {
        fn tick(&mut self) -> Result<(), String> {
            self.calls += 1;
            match self.fail_at {
                Some(n) if self.calls == n => Err(format!("call {n} fails")),
                _ => Ok(()),
            }
        }
    }

    impl BatchProblem for Scalar {
        type Error = String;
        fn step(
            &mut self,
            t: usize,
            x: &[Real],
            u: &[Real],
            next: &mut [Real],
        ) -> Result<(), String> {
            self.tick()?;
            for ((x, u), next) in x
                .chunks_exact(3)
                .zip(u.chunks_exact(2))
                .zip(next.chunks_exact_mut(3))
            {
                Unicycle.step(x, u, t, next);
            }
            Ok(())
        }
        fn stage_costs(
            &mut self,
            t: usize,
            x: &[Real],
            u: &[Real],
            costs: &mut [Real],
        ) -> Result<(), String> {
            self.tick()?;
            let discs = RingDiscs::default();
            for ((x, u), c) in x.chunks_exact(3).zip(u.chunks_exact(2)).zip(costs) {
                *c = discs.stage(x, u, t).cost;
            }
            Ok(())
        }
    }

    fn config(threads: usize, control_cost: bool) -> MppiConfig {
        MppiConfig {
            samples: 300,
            horizon: 12,
            noise_sigma: vec![0.5, 0.4],
            warm_start: WarmStartKind::Shift,
            control_cost,
            threads: Some(threads),
            ..MppiConfig::default()
        }
    }

    #[test]
    fn a_batched_port_of_a_native_problem_plans_its_plans_bit_for_bit() {
        for (threads, control_cost) in [(1, false), (2, true)] {
            let mut native = Mppi::new(
                config(threads, control_cost),
                Unicycle,
                RingDiscs::default(),
            )
            .unwrap();
            let mut batched =
                BatchMppi::new(config(1, control_cost), 3, Unicycle.control_bounds()).unwrap();
            native.reset(9);
            batched.reset(9);
            let mut problem = Scalar {
                calls: 0,
                fail_at: None,
            };
            let mut x = START.to_vec();
            for _ in 0..6 {
                let u = native.command(&x).unwrap().to_vec();
                assert_eq!(batched.command(&x, &mut problem).unwrap(), &u[..]);
                assert_eq!(batched.solution().plan, native.solution().plan);
                assert_eq!(batched.costs(), native.costs());
                assert_eq!(batched.weights(), native.weights());
                let mut next = vec![0.0; 3];
                Unicycle.step(&x, &u, 0, &mut next);
                x = next;
            }
        }
    }

    #[test]
    fn a_failing_problem_leaves_the_planner_as_it_was() {
        let mut a = BatchMppi::new(config(1, false), 3, Unicycle.control_bounds()).unwrap();
        let mut b = BatchMppi::new(config(1, false), 3, Unicycle.control_bounds()).unwrap();
        a.reset(1);
        b.reset(1);
        let mut good = Scalar {
            calls: 0,
            fail_at: None,
        };
        // The second step fails half-way through its horizon (2 calls a step, H = 12).
        let mut flaky = Scalar {
            calls: 0,
            fail_at: Some(24 + 7),
        };
        let x = START.to_vec();
        a.command(&x, &mut flaky).unwrap();
        b.command(&x, &mut good).unwrap();
        let plan = a.solution().plan.clone();
        assert_eq!(
            a.command(&x, &mut flaky),
            Err(PlanError::Problem("call 31 fails".into()))
        );
        assert_eq!(a.solution().plan, plan);
        // The failed step did not count: the next one draws what b's second step draws.
        assert_eq!(
            a.command(&x, &mut flaky).unwrap(),
            b.command(&x, &mut good).unwrap()
        );
        assert!(matches!(
            a.command(&[Real::NAN, 0.0, 0.0], &mut good),
            Err(PlanError::State(_))
        ));
        let recorded = MppiConfig {
            record_rollouts: true,
            ..config(1, false)
        };
        assert!(BatchMppi::new(recorded, 3, Unicycle.control_bounds()).is_err());
    }
    /// Zeros, with the previous plan offered as a candidate.
    #[derive(Default)]
    struct ZeroOrPrevious {
        previous: Vec<Real>,
    }

    impl WarmStart for ZeroOrPrevious {
        fn propose(&mut self, _: &[Real], previous: &[Real], _: usize, mean: &mut [Real]) {
            mean.fill(0.0);
            self.previous = previous.to_vec();
        }
        fn max_candidates(&self) -> usize {
            1
        }
        fn candidates(&self) -> &[Real] {
            &self.previous
        }
    }

    #[test]
    fn candidates_null_samples_and_the_abs_noise_cost_plan_the_native_plans_bit_for_bit() {
        // The candidates scored through the problem (calls of two rows), the null plan
        // pinned and |ε| in the control cost, against the native planner.
        let config = MppiConfig {
            sample_null_action: true,
            noise_abs_cost: true,
            ..config(1, true)
        };
        let mut native = Mppi::new(config.clone(), Unicycle, RingDiscs::default())
            .unwrap()
            .with_warm_start(ZeroOrPrevious::default());
        let mut batched = BatchMppi::new(config, 3, Unicycle.control_bounds())
            .unwrap()
            .with_warm_start(ZeroOrPrevious::default());
        native.reset(9);
        batched.reset(9);
        let mut problem = Scalar {
            calls: 0,
            fail_at: None,
        };
        let mut x = START.to_vec();
        let mut chosen = [0; 2];
        for _ in 0..8 {
            let u = native.command(&x).unwrap().to_vec();
            assert_eq!(batched.command(&x, &mut problem).unwrap(), &u[..]);
            assert_eq!(batched.solution().plan, native.solution().plan);
            assert_eq!(batched.costs(), native.costs());
            assert_eq!(batched.weights(), native.weights());
            let c = native.solution().chosen_candidate;
            assert_eq!(batched.solution().chosen_candidate, c);
            chosen[c] += 1;
            let mut next = vec![0.0; 3];
            Unicycle.step(&x, &u, 0, &mut next);
            x = next;
        }
        let mut null = vec![0.0; 24];
        batched.sample(2, &mut null);
        assert!(null.iter().all(|&u| u == 0.0), "sample 2 is the null plan");
        assert!(
            chosen[0] > 0 && chosen[1] > 0,
            "each plan chosen: {chosen:?}"
        );
    }
}
