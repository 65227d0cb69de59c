//! Where the mean control sequence of a planning step comes from.

use crate::{Real, WarmStartKind};

/// A source of the mean control sequence U (H × m, row-major) for the next planning step.
///
/// The built-in ones ([`Previous`], [`Shift`], [`Zero`]) look only at the last plan; a
/// learned one (the transformer of `tmppi-learn`) keeps its own history.
///
/// A warm start that always starts from a fixed guess, and offers the previous plan as a
/// candidate, so that the planner samples around whichever is cheaper:
///
/// ```
/// use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Real, Stage, WarmStart};
///
/// struct Guess { plan: Vec<Real>, previous: Vec<Real> }
/// impl WarmStart for Guess {
///     fn propose(&mut self, _state: &[Real], previous: &[Real], _m: usize, mean: &mut [Real]) {
///         mean.copy_from_slice(&self.plan);
///         self.previous.copy_from_slice(previous);
///     }
///     fn max_candidates(&self) -> usize { 1 }
///     fn candidates(&self) -> &[Real] { &self.previous }
/// }
///
/// struct Line;
/// impl Dynamics for Line {
///     fn state_dim(&self) -> usize { 1 }
///     fn control_dim(&self) -> usize { 1 }
///     fn control_bounds(&self) -> ControlBounds { ControlBounds::new(&[(-1.0, 1.0)]) }
///     fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) { next[0] = x[0] + u[0] * 0.1; }
/// }
/// struct Target;
/// impl Cost for Target {
///     fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> { Stage::new((x[0] - 1.0).square()) }
/// }
///
/// let config = MppiConfig { samples: 64, horizon: 10, noise_sigma: vec![0.5], ..Default::default() };
/// let guess = Guess { plan: vec![1.0; 10], previous: vec![0.0; 10] };
/// let mut mppi = Mppi::new(config, Line, Target)?.with_warm_start(guess);
/// mppi.reset(1);
/// let u = mppi.command(&[0.0])?[0];
/// assert!(u > 0.0, "heads for x = 1");
/// // The guess (candidate 0, the mean) or the previous plan (candidate 1) was sampled around.
/// assert!(mppi.solution().chosen_candidate <= 1);
/// # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
/// ```
pub trait WarmStart: Send {
    /// Writes the mean for planning from `state` into `mean`, given the `previous` plan
    /// (same shape as `mean`; zeros after a reset). `control_dim` is m.
    fn propose(&mut self, state: &[Real], previous: &[Real], control_dim: usize, mean: &mut [Real]);

    /// Forgets any episode state (called by the controller's `reset`).
    fn reset(&mut self) {}

    /// The most plans [`WarmStart::candidates`] ever offers (at most
    /// [`MAX_CANDIDATES`]); read once, when the planner takes this warm start, to size
    /// its buffers. 0 (the default): the mean is used as proposed.
    fn max_candidates(&self) -> usize {
        0
    }

    /// Further whole plans offered after [`WarmStart::propose`], each H × m, one after
    /// the other, at most [`WarmStart::max_candidates`] of them (empty by default; any
    /// other length panics). The planner rolls the mean and each candidate out without
    /// noise, samples around the cheapest, and keeps all of them among the first
    /// iteration's samples, so that iteration's best sample is never worse than any of
    /// them. A candidate with a non-finite entry is skipped and counted
    /// (`Solution::rejected_candidates`). A step for which none is offered uses the mean
    /// as proposed, as with a warm start that has no candidates (nothing is scored or
    /// pinned).
    fn candidates(&self) -> &[Real] {
        &[]
    }
}

/// The most candidate plans a warm start may offer: the mean and the candidates are
/// scored together in one block of [`crate::LANES`] samples. (7, from when a block was 8
/// samples; the learned warm starts' files and profiles count on it.)
pub const MAX_CANDIDATES: usize = 7;

const _: () = assert!(MAX_CANDIDATES < crate::LANES);

impl<W: WarmStart + ?Sized> WarmStart for Box<W> {
    fn propose(&mut self, state: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        (**self).propose(state, previous, m, mean);
    }
    fn reset(&mut self) {
        (**self).reset();
    }
    fn max_candidates(&self) -> usize {
        (**self).max_candidates()
    }
    fn candidates(&self) -> &[Real] {
        (**self).candidates()
    }
}

/// The last plan as it is (the study's code).
#[derive(Debug, Clone, Copy, Default)]
pub struct Previous;

/// The last plan shifted one step earlier, its last control repeated.
#[derive(Debug, Clone, Copy, Default)]
pub struct Shift;

/// The last plan shifted one step earlier, a fixed control appended (pytorch_mppi's
/// shift with `u_init`).
#[derive(Debug, Clone, Default)]
pub struct ShiftFill {
    /// The control appended (m entries).
    pub fill: Vec<Real>,
}

impl WarmStart for ShiftFill {
    fn propose(&mut self, state: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        Shift.propose(state, previous, m, mean);
        let n = mean.len();
        mean[n - m..].copy_from_slice(&self.fill);
    }
}

/// Zeros.
#[derive(Debug, Clone, Copy, Default)]
pub struct Zero;

/// The last plan as it is, with the last plan shifted ([`Shift`]) offered as a
/// candidate: the planner samples around whichever is cheaper.
#[derive(Debug, Clone, Default)]
pub struct PreviousOrShift {
    shifted: Vec<Real>,
}

impl WarmStart for Previous {
    fn propose(&mut self, _: &[Real], previous: &[Real], _: usize, mean: &mut [Real]) {
        mean.copy_from_slice(previous);
    }
}

impl WarmStart for Shift {
    fn propose(&mut self, _: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        let n = previous.len();
        mean[..n - m].copy_from_slice(&previous[m..]);
        mean[n - m..].copy_from_slice(&previous[n - m..]);
    }
}

impl WarmStart for PreviousOrShift {
    fn propose(&mut self, _: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        mean.copy_from_slice(previous);
        self.shifted.resize(previous.len(), 0.0);
        Shift.propose(&[], previous, m, &mut self.shifted);
    }
    fn max_candidates(&self) -> usize {
        1
    }
    fn candidates(&self) -> &[Real] {
        &self.shifted
    }
}

impl WarmStart for Zero {
    fn propose(&mut self, _: &[Real], _: &[Real], _: usize, mean: &mut [Real]) {
        mean.fill(0.0);
    }
}

impl WarmStartKind {
    /// The built-in warm start of this kind; `shift` appends `u_init` when it is given
    /// ([`ShiftFill`]), else repeats the last control ([`Shift`]).
    pub fn build(self, u_init: &[Real]) -> Box<dyn WarmStart> {
        match self {
            WarmStartKind::Previous => Box::new(Previous),
            WarmStartKind::Shift if u_init.is_empty() => Box::new(Shift),
            WarmStartKind::Shift => Box::new(ShiftFill {
                fill: u_init.to_vec(),
            }),
            WarmStartKind::Zero => Box::new(Zero),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_warm_starts() {
        let prev = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut mean = [0.0; 6];
        Previous.propose(&[], &prev, 2, &mut mean);
        assert_eq!(mean, prev);
        Shift.propose(&[], &prev, 2, &mut mean);
        assert_eq!(mean, [3.0, 4.0, 5.0, 6.0, 5.0, 6.0]);
        Zero.propose(&[], &prev, 2, &mut mean);
        assert_eq!(mean, [0.0; 6]);
        WarmStartKind::Shift
            .build(&[0.5, -0.5])
            .propose(&[], &prev, 2, &mut mean);
        assert_eq!(mean, [3.0, 4.0, 5.0, 6.0, 0.5, -0.5]);
    }
}
