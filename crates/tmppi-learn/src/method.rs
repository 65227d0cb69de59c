//! The methods an evaluation compares, and the one edge where a method becomes a
//! policy: [`Method::policy`] builds any method's policy for an env as a
//! [`BoxedPolicy`], so the CLI, the evaluation and the Python module drive every method
//! through one object-safe trait, [`MethodPolicy`].
//!
//! The dispatch is dynamic at this edge only, once per control step; below it the
//! planner's kernels stay monomorphised over the task's dynamics and cost.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use tmppi::{
    ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, PreviousOrShift, Real, Solution,
    StateError, WarmStart,
};
use tmppi_envs::episode::{Env, Policy};

use crate::LearnError;
use crate::train::{Labels, TrainedModel};
use crate::warm_start::{LearnedMppi, Proposal};

/// The methods compared. The learned ones use the study's model (trained on the
/// collecting MPPI's plans) or the teacher's model (trained on a strong offline
/// teacher's plans, [`crate::collect::TeacherSettings`]), and use its plan as the mean
/// ([`Proposal::Replace`]) or as a candidate ([`Proposal::Candidate`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(into = "&'static str", try_from = "String")]
pub enum Method {
    /// MPPI warm-started from its previous plan (the study's baseline).
    Mppi,
    /// The study's TransformerMPPI: the study's model proposes the mean, one MPPI
    /// iteration refines it.
    TransformerMppi,
    /// MPPI with its previous plan shifted as a candidate (no model): what the candidate
    /// mechanism buys on its own.
    MppiShift,
    /// The study's model, its plan a candidate.
    TransformerCandidate,
    /// The teacher's model, its plan the mean.
    Teacher,
    /// The teacher's model, its plan a candidate.
    TeacherCandidate,
    /// MPPI with as many samples as fit in the best learned variant's time per step.
    MppiMatched,
    /// MPPI+shift with as many samples as fit in the best learned variant's time per
    /// step: the compute-matched baseline is the better of the two.
    MppiShiftMatched,
}

/// One row of the method table: everything the front ends say about a method.
struct Row {
    method: Method,
    /// The name in tables, files and figures.
    name: &'static str,
    /// The model it uses and how, if any.
    learned: Option<(Labels, Proposal)>,
    /// Its colour in every figure (RGB).
    colour: [u8; 3],
}

/// The methods, in table order: the one place their names, models and colours are
/// written.
const METHODS: [Row; 8] = [
    Row {
        method: Method::Mppi,
        name: "MPPI",
        learned: None,
        colour: [40, 90, 200],
    },
    Row {
        method: Method::TransformerMppi,
        name: "TransformerMPPI",
        learned: Some((Labels::Collector, Proposal::Replace)),
        colour: [230, 120, 20],
    },
    Row {
        method: Method::MppiShift,
        name: "MPPI+shift",
        learned: None,
        colour: [40, 160, 70],
    },
    Row {
        method: Method::TransformerCandidate,
        name: "TransformerMPPI+candidate",
        learned: Some((Labels::Collector, Proposal::Candidate)),
        colour: [200, 30, 30],
    },
    Row {
        method: Method::Teacher,
        name: "Teacher-TMPPI",
        learned: Some((Labels::Teacher, Proposal::Replace)),
        colour: [150, 80, 190],
    },
    Row {
        method: Method::TeacherCandidate,
        name: "Teacher-TMPPI+candidate",
        learned: Some((Labels::Teacher, Proposal::Candidate)),
        colour: [20, 170, 190],
    },
    Row {
        method: Method::MppiMatched,
        name: "MPPI-compute-matched",
        learned: None,
        colour: [110, 110, 110],
    },
    Row {
        method: Method::MppiShiftMatched,
        name: "MPPI+shift-compute-matched",
        learned: None,
        colour: [160, 130, 40],
    },
];

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 8] = {
        let mut all = [Method::Mppi; 8];
        let mut i = 0;
        while i < METHODS.len() {
            all[i] = METHODS[i].method;
            i += 1;
        }
        all
    };

    fn row(self) -> &'static Row {
        // The table lists the variants in declaration order (a test checks it).
        &METHODS[self as usize]
    }

    /// The method of a name in tables and files (`MPPI`, `Teacher-TMPPI+candidate`, …).
    pub fn from_name(name: &str) -> Result<Self, LearnError> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| LearnError::InvalidConfig {
                field: "method".into(),
                reason: format!(
                    "`{name}` is not a method; the methods are {}",
                    Self::ALL.map(Method::name).join(", ")
                ),
            })
    }

    /// The name in tables and files.
    pub fn name(self) -> &'static str {
        self.row().name
    }

    /// The model it uses and how, if any.
    pub fn learned(self) -> Option<(Labels, Proposal)> {
        self.row().learned
    }

    /// Its colour in every figure (RGB), distinct for every method.
    pub fn colour(self) -> [u8; 3] {
        self.row().colour
    }

    /// Whether it is one of the two compute-matched baselines.
    pub fn is_matched(self) -> bool {
        matches!(self, Method::MppiMatched | Method::MppiShiftMatched)
    }

    /// Whether it plans with the shifted previous plan as a candidate.
    fn shifts(self) -> bool {
        matches!(self, Method::MppiShift | Method::MppiShiftMatched)
    }

    /// The policy of this method for `env`: MPPI at `config`, or a learned method with
    /// `model`, which must have been trained on the labels the method asks for. The one
    /// place a method becomes a policy.
    pub fn policy<E: Env>(
        self,
        env: &E,
        config: MppiConfig,
        model: Option<&TrainedModel>,
    ) -> Result<BoxedPolicy<E>, LearnError> {
        let Some((labels, proposal)) = self.learned() else {
            let mppi = env.planner(config)?;
            return Ok(match self.shifts() {
                true => {
                    Box::new(
                        mppi.with_warm_start(
                            Box::new(PreviousOrShift::default()) as Box<dyn WarmStart>
                        ),
                    )
                }
                false => Box::new(mppi),
            });
        };
        let model = model.ok_or_else(|| LearnError::InvalidConfig {
            field: labels.model_argument().into(),
            reason: format!("{} needs {}", self.name(), labels.model_role()),
        })?;
        if model.card.labels != labels {
            return Err(LearnError::InvalidConfig {
                field: "model".into(),
                reason: format!(
                    "{} needs a model trained on {}, but {} was trained on {}",
                    self.name(),
                    labels.describe(),
                    model.dir.display(),
                    model.card.labels.describe()
                ),
            });
        }
        Ok(Box::new(LearnedMppi::new(env, config, model, proposal)?))
    }
}

impl From<Method> for &'static str {
    fn from(method: Method) -> Self {
        method.name()
    }
}

impl TryFrom<String> for Method {
    type Error = LearnError;
    fn try_from(name: String) -> Result<Self, LearnError> {
        Method::from_name(&name)
    }
}

/// What a picture or a diagnostic reads of a policy's MPPI solver, whatever its warm
/// start: the last iteration's samples, their costs and weights, and rollouts.
pub trait Sampler {
    /// The solver's validated settings.
    fn config(&self) -> &MppiConfig;
    /// n: entries of a state.
    fn state_dim(&self) -> usize;
    /// The control bounds every sample is clamped to.
    fn bounds(&self) -> &ControlBounds;
    /// K: samples per iteration.
    fn sample_count(&self) -> usize;
    /// Copies sample `k` (H × m) of the last iteration into `out`.
    fn sample(&self, k: usize, out: &mut [Real]);
    /// The last iteration's sample costs (K).
    fn costs(&self) -> &[Real];
    /// The last iteration's sample weights (K).
    fn weights(&self) -> &[Real];
    /// Copies the states sample `k` reached (H × n) into `out`; false unless the
    /// rollouts are recorded.
    fn sampled_states(&self, k: usize, out: &mut [Real]) -> bool;
    /// Rolls `controls` (H × m) out from `state` into `states` (H × n).
    fn rollout_states(&self, state: &[Real], controls: &[Real], states: &mut [Real]);
}

impl<D: Dynamics, C: Cost, W: WarmStart> Sampler for Mppi<D, C, W> {
    fn config(&self) -> &MppiConfig {
        Mppi::config(self)
    }
    fn state_dim(&self) -> usize {
        self.dynamics().state_dim()
    }
    fn bounds(&self) -> &ControlBounds {
        Mppi::bounds(self)
    }
    fn sample_count(&self) -> usize {
        Mppi::sample_count(self)
    }
    fn sample(&self, k: usize, out: &mut [Real]) {
        Mppi::sample(self, k, out)
    }
    fn costs(&self) -> &[Real] {
        Mppi::costs(self)
    }
    fn weights(&self) -> &[Real] {
        Mppi::weights(self)
    }
    fn sampled_states(&self, k: usize, out: &mut [Real]) -> bool {
        Mppi::sampled_states(self, k, out)
    }
    fn rollout_states(&self, state: &[Real], controls: &[Real], states: &mut [Real]) {
        Mppi::rollout_states(self, state, controls, states)
    }
}

/// A method's policy on the episodes of `E`, whatever its type: MPPI with its warm
/// start, or a learned method ([`LearnedMppi`]). Object-safe, so that every method is
/// one type, [`BoxedPolicy`].
pub trait MethodPolicy<E: Env>: Policy<E> + Send {
    /// Its MPPI solver.
    fn sampler(&self) -> &dyn Sampler;
    /// The last step's model inference time (zero without a model).
    fn inference_time(&self) -> Duration {
        Duration::ZERO
    }
}

/// Any method's policy for envs of type `E` ([`Method::policy`]).
pub type BoxedPolicy<E> = Box<dyn MethodPolicy<E>>;

impl<E: Env, W: WarmStart> MethodPolicy<E> for Mppi<E::Dynamics, E::Cost, W> {
    fn sampler(&self) -> &dyn Sampler {
        self
    }
}

impl<E: Env> MethodPolicy<E> for LearnedMppi<E> {
    fn sampler(&self) -> &dyn Sampler {
        self.mppi()
    }
    fn inference_time(&self) -> Duration {
        self.mppi().warm_start().last_inference()
    }
}

impl<E: Env> Controller for BoxedPolicy<E> {
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed);
    }
    fn command(&mut self, state: &[Real]) -> Result<&[Real], StateError> {
        (**self).command(state)
    }
    fn solution(&self) -> &Solution {
        (**self).solution()
    }
}

impl<E: Env> Policy<E> for BoxedPolicy<E> {
    fn act(&mut self, env: &E) -> Result<&[Real], StateError> {
        (**self).act(env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_lists_every_method_once_in_declaration_order() {
        for (i, row) in METHODS.iter().enumerate() {
            assert_eq!(row.method as usize, i, "{}", row.name);
            assert_eq!(Method::from_name(row.name).unwrap(), row.method);
        }
        let mut colours: Vec<_> = METHODS.iter().map(|r| r.colour).collect();
        colours.sort();
        colours.dedup();
        assert_eq!(
            colours.len(),
            METHODS.len(),
            "every method has a colour of its own"
        );
    }

    #[test]
    fn a_method_is_written_and_read_by_its_name() {
        for method in Method::ALL {
            let json = serde_json::to_string(&method).unwrap();
            assert_eq!(json, format!("\"{}\"", method.name()));
            assert_eq!(serde_json::from_str::<Method>(&json).unwrap(), method);
        }
        let wrong = serde_json::from_str::<Method>("\"MPPJ\"")
            .unwrap_err()
            .to_string();
        assert!(wrong.contains("`MPPJ` is not a method"), "{wrong}");
    }
}
