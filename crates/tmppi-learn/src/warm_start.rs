//! The learned warm start and TransformerMPPI.
//!
//! At each control step: append the task's feature vector to the history, normalise
//! it, predict the H × m plan autoregressively, map it back with the inverse quantile
//! transform and clamp it to the control bounds. Then, as [`Proposal`] says, either the
//! plan is the mean one MPPI iteration refines (the study's TransformerMPPI), or it is a
//! candidate beside MPPI's own warm start: MPPI's previous plan, that plan shifted, and
//! the learned plan are rolled out without noise, MPPI samples around the cheapest, and
//! all three stay among the samples, so the iteration's best sample is never worse than
//! MPPI's own seed.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tmppi::{
    ControlBounds, Controller, Dynamics, Mppi, MppiConfig, Real, Shift, Solution, StateError,
    WarmStart,
};
use tmppi_envs::episode::{Env, Policy};

use crate::features::FeatureLayout;

use crate::LearnError;
use crate::dataset::Normalisers;
use crate::history::FeatureHistory;
use crate::infer::Predictor;
use crate::train::TrainedModel;

/// How the learned plan enters MPPI.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Proposal {
    /// The learned plan replaces MPPI's warm start as the mean (the study's).
    Replace,
    /// The learned plan is a candidate beside MPPI's previous plan and that plan
    /// shifted; MPPI samples around the cheapest of the three.
    Candidate,
}

/// The transformer as a [`WarmStart`]: features → normalise → predict →
/// inverse-normalise → clamp to the bounds.
pub struct LearnedWarmStart {
    proposal: Proposal,
    /// With [`Proposal::Candidate`]: the previous plan shifted, then the learned plan.
    candidates: Vec<Real>,
    predictor: Predictor,
    normalisers: Normalisers,
    /// The last k feature vectors, each normalised once, when it arrives.
    history: FeatureHistory,
    /// The time spent in [`Self::observe`] since the last proposal (it counts as the
    /// proposal's).
    observing: Duration,
    bounds: ControlBounds,
    source: Vec<Real>,
    prediction: Vec<Real>,
    last_inference: Duration,
}

impl LearnedWarmStart {
    /// The warm start of a trained model for controls within `bounds`, its plan used as
    /// `proposal` says.
    pub fn new(
        model: &TrainedModel,
        bounds: ControlBounds,
        proposal: Proposal,
    ) -> Result<Self, LearnError> {
        let c = &model.card.model;
        if bounds.dim() != c.control_dim {
            return Err(LearnError::Unfit {
                path: model.dir.clone(),
                reason: format!(
                    "the model plans {} controls, but the controls' bounds here have {}: \
                     give a model trained on this task",
                    c.control_dim,
                    bounds.dim()
                ),
            });
        }
        let hm = c.horizon * c.control_dim;
        Ok(Self {
            proposal,
            candidates: match proposal {
                Proposal::Replace => Vec::new(),
                Proposal::Candidate => vec![0.0; 2 * hm],
            },
            predictor: Predictor::new(&model.network)?,
            normalisers: model.normalisers.clone(),
            history: FeatureHistory::new(c.history, c.feature_dim),
            observing: Duration::ZERO,
            bounds,
            source: vec![0.0; c.history * c.feature_dim],
            prediction: vec![0.0; c.horizon * c.control_dim],
            last_inference: Duration::ZERO,
        })
    }

    /// Appends the feature vector of the current instant to the history, normalised
    /// (the older ones were normalised when they arrived).
    pub fn observe(&mut self, features: &[Real]) {
        let started = Instant::now();
        let newest = &mut self.source[..features.len()];
        newest.copy_from_slice(features);
        self.normalisers.features.transform(newest);
        self.history.push(newest);
        self.observing += started.elapsed();
    }

    /// Time the last proposal took (normalising, predicting, mapping back).
    pub fn last_inference(&self) -> Duration {
        self.last_inference
    }

    /// The last proposal (H × m, in control units).
    pub fn last_proposal(&self) -> &[Real] {
        &self.prediction
    }

    /// The pipeline, the one place it is written: a window of k feature vectors
    /// (oldest first, k × F) → normalise → predict (autoregressively for the
    /// transformer, in one pass for the MLP) → inverse-normalise → clamp to the bounds;
    /// returns the H × m plan. The controller runs it on its history (normalised as it
    /// arrives), the evaluation on a recorded example.
    pub fn plan_for(&mut self, window: &[Real]) -> &[Real] {
        self.source.copy_from_slice(window);
        for row in self.source.chunks_exact_mut(self.history.dim()) {
            self.normalisers.features.transform(row);
        }
        self.predict_source()
    }

    /// The plan for the normalised window in `source`.
    fn predict_source(&mut self) -> &[Real] {
        self.predictor.predict(&self.source, &mut self.prediction);
        for step in self.prediction.chunks_exact_mut(self.bounds.dim()) {
            self.normalisers.controls.inverse(step);
        }
        // A non-finite prediction stays so (clamping would turn a NaN into a bound), for
        // the planner to reject and count.
        if self.prediction.iter().all(|x| x.is_finite()) {
            self.bounds.clamp(&mut self.prediction);
        }
        &self.prediction
    }
}

impl WarmStart for LearnedWarmStart {
    fn propose(&mut self, _state: &[Real], previous: &[Real], m: usize, mean: &mut [Real]) {
        let started = Instant::now();
        self.source.copy_from_slice(self.history.window());
        self.predict_source();
        match self.proposal {
            Proposal::Replace => mean.copy_from_slice(&self.prediction),
            Proposal::Candidate => {
                mean.copy_from_slice(previous);
                let (shifted, learned) = self.candidates.split_at_mut(previous.len());
                Shift.propose(&[], previous, m, shifted);
                learned.copy_from_slice(&self.prediction);
            }
        }
        self.last_inference = std::mem::take(&mut self.observing) + started.elapsed();
    }

    fn reset(&mut self) {
        self.history.reset();
    }

    fn max_candidates(&self) -> usize {
        self.candidates.len() / self.prediction.len()
    }

    fn candidates(&self) -> &[Real] {
        &self.candidates
    }
}

/// TransformerMPPI: the transformer proposes the mean, one MPPI iteration refines it.
///
/// A model folder of `tmppi train` (or of [`train`](crate::train::train), as here on a
/// two-map dataset) loads with its checksums checked, and drives an episode:
///
/// ```
/// use tmppi::{Controller, MppiConfig};
/// use tmppi_envs::episode::{Env, run_episode};
/// use tmppi_envs::nav2d::{NavConfig, NavEnv};
/// use tmppi_learn::collect::{CollectRequest, collect};
/// use tmppi_learn::dataset::Dataset;
/// use tmppi_learn::profile::CollectSettings;
/// use tmppi_learn::train::{TrainSettings, TrainedModel, train};
/// use tmppi_learn::warm_start::{Proposal, LearnedMppi};
///
/// let dir = std::env::temp_dir().join(format!("tmppi-doc-transformer-mppi-{}", std::process::id()));
/// # let _ = std::fs::remove_dir_all(&dir);
/// let nav = |seed| NavEnv::new(NavConfig::default(), seed);
/// # let settings = CollectSettings { maps: 2, samples: 16, maps_per_shard: 2, teacher: None, features: Default::default() };
/// # let request = CollectRequest {
/// #     task: "nav2d".into(), profile: "doc".into(), settings, first_map: 0,
/// #     mppi: MppiConfig { samples: 16, ..nav(0)?.default_mppi() },
/// #     task_config: serde_json::to_value(NavConfig::default())?, stop_after_shards: None, driver: None,
/// # };
/// # collect(&request, &dir.join("data"), nav, &|_| {})?;
/// # let tiny = TrainSettings { d_model: 16, heads: 2, encoder_layers: 1, decoder_layers: 1, feed_forward: 32, epochs: 1, ..TrainSettings::default() };
/// # train(&Dataset::open(&dir.join("data"))?, &tiny, &dir.join("model"), &mut |_| {})?;
/// // The model folder of `tmppi train --out DIR/model` (made above, hidden).
/// let model = TrainedModel::load(&dir.join("model"))?;
/// let mut env = nav(1_000_000)?;
/// let config = MppiConfig { samples: 50, ..env.default_mppi() };
/// // Its plan a candidate beside MPPI's own (`Proposal::Replace` is the study's).
/// let mut planner = LearnedMppi::new(&env, config, &model, Proposal::Candidate)?;
/// planner.reset(1_000_000);
/// let outcome = run_episode(&mut env, &mut planner, &mut [])?;
/// assert!(outcome.steps > 0);
/// # std::fs::remove_dir_all(&dir)?;
/// # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
/// ```
pub struct LearnedMppi<E: Env> {
    mppi: Mppi<E::Dynamics, E::Cost, LearnedWarmStart>,
    layout: FeatureLayout,
    features: Vec<Real>,
}

impl<E: Env> LearnedMppi<E> {
    /// TransformerMPPI for `env` with MPPI settings `config` (one iteration, as in the
    /// study) and a trained model that must fit the task, its plan used as `proposal`
    /// says.
    pub fn new(
        env: &E,
        config: MppiConfig,
        model: &TrainedModel,
        proposal: Proposal,
    ) -> Result<Self, LearnError> {
        let dynamics = env.dynamics();
        let dim = model.card.features.dim(env)?;
        model.check_fits(env.name(), dim, dynamics.control_dim(), config.horizon)?;
        let warm_start = LearnedWarmStart::new(model, dynamics.control_bounds(), proposal)?;
        let mppi = Mppi::new(
            config,
            dynamics,
            env.planning_cost(model.card.model.horizon),
        )?
        .with_warm_start(warm_start);
        Ok(Self {
            mppi,
            layout: model.card.features,
            features: vec![0.0; dim],
        })
    }

    /// The MPPI solver inside.
    pub fn mppi(&self) -> &Mppi<E::Dynamics, E::Cost, LearnedWarmStart> {
        &self.mppi
    }
}

impl<E: Env> Controller for LearnedMppi<E> {
    fn reset(&mut self, seed: u64) {
        self.mppi.reset(seed);
    }

    /// Plans from `state` with the history and planning cost as they stand (see
    /// [`Policy::act`], which first records the env's features and updates the cost).
    fn command(&mut self, state: &[Real]) -> Result<&[Real], StateError> {
        self.mppi.command(state)
    }

    fn solution(&self) -> &Solution {
        self.mppi.solution()
    }
}

impl<E: Env> Policy<E> for LearnedMppi<E> {
    fn act(&mut self, env: &E) -> Result<&[Real], StateError> {
        self.layout.write(env, &mut self.features);
        self.mppi.warm_start_mut().observe(&self.features);
        env.update_planning_cost(self.mppi.cost_mut());
        self.mppi.command(env.state())
    }
}
