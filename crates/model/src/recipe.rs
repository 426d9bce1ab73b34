//! The training recipe: every setting that decides what a run learns, declared once.
//!
//! `neonav train`, `neonav learner`, `neonav worker` and `neonav cluster local` all take a
//! [`Recipe`], from a JSON file (`--recipe FILE`) with flags on top. A cluster hands its
//! processes one file, never a re-spelt list of flags, and every checkpoint keeps the recipe
//! it was trained with (`extra.recipe` in its `meta.json`). Names are parsed here, at the
//! edge: a misspelt preset fails before any data is read.

use std::path::Path;
use std::str::FromStr;

use neonav_env::Modality;
use serde::{Deserialize, Serialize};

use crate::config::{
    ActorCriticConfig, BackboneConfig, Fusion, LatentStd, LossConfig, Memory, NetworkConfig,
    POOLED_GRID, Variant,
};
use crate::error::{ModelError, Result};
use crate::training::rollouts::RolloutConfig;
use crate::training::trainer::OptimConfig;

/// `recipes/transfer.json`, the recipe of the shipped model.
const TRANSFER_RECIPE: &str = include_str!("../../../recipes/transfer.json");
/// `recipes/main-job.json`, what `cluster local` trains unless told otherwise.
const MAIN_JOB_RECIPE: &str = include_str!("../../../recipes/main-job.json");

/// The network's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The paper's shapes.
    Paper,
    /// CPU training in minutes (CNN width 16, F = 128).
    #[default]
    Small,
    /// No CNN: every channel averaged to 8×8, then two learned layers.
    Pooled,
    /// Tests: 16×16 images.
    Tiny,
    /// Tests: 16×16 images pooled to 4×4.
    TinyPooled,
}

/// The named loss weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LossWeights {
    /// The reference code's (reconstruction 0.1).
    #[default]
    Reference,
    /// The paper's stated reconstruction weight, 0.01.
    Paper,
    /// The reference's, with the target checker's classes balanced.
    Balanced,
}

/// Names of a closed set of values, for parsing and for messages.
trait Named: Sized + Copy + 'static {
    const ALL: &'static [Self];
    const WHAT: &'static str;
    fn name(self) -> &'static str;

    fn parse_name(text: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .iter()
            .copied()
            .find(|v| v.name() == text)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|v| v.name()).collect();
                format!(
                    "unknown {} {text:?} (expected one of {})",
                    Self::WHAT,
                    names.join(", ")
                )
            })
    }
}

impl Named for Preset {
    const ALL: &'static [Self] = &[
        Self::Paper,
        Self::Small,
        Self::Pooled,
        Self::Tiny,
        Self::TinyPooled,
    ];
    const WHAT: &'static str = "preset";
    fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Small => "small",
            Self::Pooled => "pooled",
            Self::Tiny => "tiny",
            Self::TinyPooled => "tiny-pooled",
        }
    }
}

impl Named for LossWeights {
    const ALL: &'static [Self] = &[Self::Reference, Self::Paper, Self::Balanced];
    const WHAT: &'static str = "loss weights";
    fn name(self) -> &'static str {
        match self {
            Self::Reference => "reference",
            Self::Paper => "paper",
            Self::Balanced => "balanced",
        }
    }
}

impl Named for Fusion {
    const ALL: &'static [Self] = &[Self::Concat, Self::Compare];
    const WHAT: &'static str = "fusion";
    fn name(self) -> &'static str {
        match self {
            Self::Concat => "concat",
            Self::Compare => "compare",
        }
    }
}

impl Named for LatentStd {
    const ALL: &'static [Self] = &[Self::ExpHalf, Self::Softplus];
    const WHAT: &'static str = "latent std";
    fn name(self) -> &'static str {
        match self {
            Self::ExpHalf => "exp-half",
            Self::Softplus => "softplus",
        }
    }
}

impl Named for Memory {
    const ALL: &'static [Self] = &[Self::None, Self::Gru];
    const WHAT: &'static str = "memory";
    fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Gru => "gru",
        }
    }
}

/// `FromStr` (what clap parses with) and `name` for each closed set.
macro_rules! named_from_str {
    ($($t:ty),*) => {$(
        impl FromStr for $t {
            type Err = String;
            fn from_str(text: &str) -> std::result::Result<Self, String> {
                <$t as Named>::parse_name(text)
            }
        }
        impl $t {
            /// The value as a file or command line spells it.
            pub fn as_str(self) -> &'static str {
                <$t as Named>::name(self)
            }
        }
    )*};
}
named_from_str!(Preset, LossWeights, Fusion, LatentStd, Memory);

impl Preset {
    /// The network sizes of this preset.
    pub fn network(self) -> NetworkConfig {
        match self {
            Self::Paper => NetworkConfig::new(),
            Self::Small => NetworkConfig::new().with_cnn_width(16).with_feature(128),
            Self::Pooled => NetworkConfig::new()
                .with_feature(256)
                .with_pooled_grid(Some(POOLED_GRID)),
            Self::Tiny => NetworkConfig::new()
                .with_image_size(16)
                .with_cnn_width(4)
                .with_feature(16),
            Self::TinyPooled => Self::Tiny.network().with_pooled_grid(Some(4)),
        }
    }
}

impl LossWeights {
    pub fn config(self) -> LossConfig {
        match self {
            Self::Reference => LossConfig::reference(),
            Self::Paper => LossConfig::paper(),
            Self::Balanced => LossConfig::balanced(),
        }
    }
}

/// Parses a variant name (`ours`, `no-vg`, …) for a command line.
pub fn parse_variant(text: &str) -> std::result::Result<Variant, String> {
    Variant::parse(text).map_err(|e| e.to_string())
}

/// Parses a modality name (`depth`, `rgb`, `rgb-d`) for a command line.
pub fn parse_modality(text: &str) -> std::result::Result<Modality, String> {
    serde_json::from_value(serde_json::Value::String(text.into()))
        .map_err(|_| format!("unknown modality {text:?} (expected one of depth, rgb, rgb-d)"))
}

/// Everything that decides what a run learns. Every field has the paper-faithful default,
/// so a recipe file names only what it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Recipe {
    pub preset: Preset,
    pub variant: Variant,
    /// The input images (RGB and RGB-D need a dataset with RGB images).
    pub modality: Modality,
    /// How each view meets the goal in the fusion.
    pub fusion: Fusion,
    /// A recurrent state carried through each episode (`gru`), or none.
    pub memory: Memory,
    pub loss: LossWeights,
    /// Overrides the loss weights' stop-class weight in the target checker's BCE.
    pub stop_weight: Option<f64>,
    /// Stop gradients through the reconstruction target φ(x_{t+1}).
    pub detach_neo_target: bool,
    /// How the Gaussian heads sample the latent code.
    pub latent_std: LatentStd,
    /// Centre the input by a mean image of training views (see `Encoder::input_mean`).
    pub center_input: bool,
    pub optim: OptimConfig,
    /// What each update is made of: rollout segments or sampled expert states.
    pub rollout: RolloutConfig,
    /// An actor-critic term beside imitation (IMPALA's V-trace), with its reward; the
    /// network then has a value head.
    pub actor_critic: Option<ActorCriticConfig>,
    /// How many steps a learner trains per step its workers send (absent: workers send as
    /// fast as acks come back). `neonav train` makes exactly what it trains and ignores it.
    pub rate_limit: Option<RateLimit>,
    /// A learned encoder's frozen CNN (`neonav encoder train`), whose features join the
    /// pooled grid: a pooled preset only.
    pub backbone: Option<BackboneRecipe>,
    /// The target checker's probability above which the trained agent stops (absent: 0.5),
    /// chosen on validation homes for the recipe. Every checkpoint records it, and `eval`,
    /// `navigate` and `cluster local`'s evaluations act with it unless told otherwise: a
    /// checker that says "reached" too readily ends episodes short of the goal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_threshold: Option<f32>,
    /// The logit a move loses per earlier time the agent took it from the same panorama
    /// (`Agent`'s revisit penalty; absent: none), chosen on validation homes like the
    /// threshold and recorded in every checkpoint the same way.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub revisit_penalty: Option<f32>,
    /// Whether the trained agent takes the most likely move instead of sampling (absent:
    /// it samples), recorded in every checkpoint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub greedy: Option<bool>,
}

/// Where a recipe's frozen backbone comes from and its shape (checked against the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneRecipe {
    /// The directory `neonav encoder train --out` wrote; read when a fresh network is
    /// made (resumed runs and fine-tuning take the weights from their checkpoint).
    pub weights: String,
    #[serde(default = "default_backbone_width")]
    pub cnn_width: usize,
    #[serde(default = "default_backbone_feature")]
    pub feature: usize,
}

fn default_backbone_width() -> usize {
    BackboneConfig::new().cnn_width
}

fn default_backbone_feature() -> usize {
    BackboneConfig::new().feature
}

impl BackboneRecipe {
    pub fn config(&self) -> BackboneConfig {
        BackboneConfig::new()
            .with_cnn_width(self.cnn_width)
            .with_feature(self.feature)
    }
}

/// A learner's rate limiter, in the spirit of Reverb's `SampleToInsertRatio`: the steps
/// drawn for training per step received are held near `samples_per_insert`. When intake
/// runs more than `tolerance_steps` ahead of that, the learner holds its acks, so that
/// workers wait (and leave the cores to the trainer) instead of making steps nobody trains
/// on; when training runs ahead, the trainer waits for fresh steps. A trainer that stops
/// releases the workers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimit {
    pub samples_per_insert: f64,
    /// The band around the target, in steps, either way.
    pub tolerance_steps: f64,
    /// Draw the oldest shards not drawn yet, each once, and let them go (a queue, as an
    /// on-policy learner reads what its workers send), instead of uniformly from the
    /// replay: with `samples_per_insert` 1 every step trains once, as in `neonav train`,
    /// and what trains is what the workers sent last, so the policy lag stays small.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub queue: bool,
}

impl Default for RateLimit {
    fn default() -> Self {
        Self {
            samples_per_insert: 1.0,
            tolerance_steps: 1024.0,
            queue: false,
        }
    }
}

impl RateLimit {
    /// Refuses a ratio or band no learner can hold, naming the field.
    pub fn check(&self) -> Result<()> {
        if !(self.samples_per_insert.is_finite() && self.samples_per_insert > 0.0) {
            return Err(ModelError::Config(format!(
                "rate_limit.samples_per_insert must be a positive number, got {}",
                self.samples_per_insert
            )));
        }
        if !(self.tolerance_steps.is_finite() && self.tolerance_steps >= 0.0) {
            return Err(ModelError::Config(format!(
                "rate_limit.tolerance_steps must be a number of at least 0, got {}",
                self.tolerance_steps
            )));
        }
        Ok(())
    }
}

impl Default for Recipe {
    fn default() -> Self {
        Self {
            preset: Preset::Small,
            variant: Variant::Ours,
            modality: Modality::Depth,
            fusion: Fusion::Concat,
            memory: Memory::None,
            loss: LossWeights::Reference,
            stop_weight: None,
            detach_neo_target: false,
            latent_std: LatentStd::ExpHalf,
            center_input: false,
            optim: OptimConfig::default(),
            rollout: RolloutConfig::default(),
            actor_critic: None,
            rate_limit: None,
            backbone: None,
            stop_threshold: None,
            revisit_penalty: None,
            greedy: None,
        }
    }
}

impl Recipe {
    /// Reads a recipe file (JSON); fields it leaves out keep their defaults, fields it
    /// does not know are refused by name.
    pub fn load(path: &Path) -> Result<Recipe> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// A recipe from its JSON text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Recipe> {
        let recipe: Recipe = serde_json::from_str(text)
            .map_err(|e| ModelError::Config(format!("{origin}: not a recipe: {e}")))?;
        recipe.check().map_err(|e| match e {
            ModelError::Config(reason) => ModelError::Config(format!("{origin}: {reason}")),
            other => other,
        })?;
        Ok(recipe)
    }

    /// The shipped model's recipe (`recipes/transfer.json`), built into the binary.
    pub fn transfer() -> Result<Recipe> {
        Self::parse(TRANSFER_RECIPE, "recipes/transfer.json")
    }

    /// The main job's recipe (`recipes/main-job.json`), built into the binary: what
    /// `cluster local` trains unless told otherwise. The transfer recipe with the shipped
    /// learned encoder (`models/encoder`, frozen, its features cached per view) and a rate
    /// that falls to nothing over the main job's 2,500 updates, so that a run of a few
    /// minutes ends on settled weights rather than wherever a constant rate left them.
    pub fn main_job() -> Result<Recipe> {
        Self::parse(MAIN_JOB_RECIPE, "recipes/main-job.json")
    }

    /// Writes the recipe as JSON (what `load` reads).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| ModelError::Config(format!("cannot write a recipe: {e}")))?;
        std::fs::write(path, text + "\n").map_err(|e| ModelError::io(path, e))
    }

    /// How this recipe's trained agent acts, as its checkpoints record it.
    pub fn acting(&self) -> crate::checkpoint::ActingRecord {
        crate::checkpoint::ActingRecord {
            stop_threshold: self.stop_threshold,
            revisit_penalty: self.revisit_penalty,
            greedy: self.greedy,
        }
    }

    /// Refuses settings no run can train with, naming the field.
    pub fn check(&self) -> Result<()> {
        self.optim.check()?;
        self.loss_config()?;
        let r = &self.rollout;
        r.check()?;
        if self.memory.is_recurrent() && r.expert_states {
            return Err(ModelError::Config(format!(
                "memory {} needs trajectories, but rollout.expert_states trains on independent states; set rollout.expert_states to false",
                self.memory.as_str()
            )));
        }
        if r.burn_in > 0 {
            if !self.memory.is_recurrent() {
                return Err(ModelError::Config(
                    "rollout.burn_in refreshes a recurrent state, but memory is none; set memory or drop rollout.burn_in".into(),
                ));
            }
            if self.actor_critic.is_some() || self.variant.generative() {
                return Err(ModelError::Config(format!(
                    "rollout.burn_in leaves out its steps from the action, collision and target-check terms only; it cannot be combined with actor_critic or variant {}'s generative terms",
                    self.variant
                )));
            }
        }
        if let Some(limit) = &self.rate_limit {
            limit.check()?;
        }
        self.acting().check()?;
        if self.stop_threshold.is_some() && !self.variant.target_checker() {
            return Err(ModelError::Config(format!(
                "stop_threshold is the target checker's, which variant {} has not",
                self.variant
            )));
        }
        if self.backbone.is_some() && self.preset.network().pooled().is_none() {
            return Err(ModelError::Config(format!(
                "backbone features join a pooled encoder's grid, but preset {} has a CNN of its own; use preset pooled",
                self.preset.as_str()
            )));
        }
        if let Some(b) = &self.backbone
            && (b.weights.is_empty() || b.cnn_width == 0 || b.feature == 0)
        {
            return Err(ModelError::Config(
                "backbone needs weights (a directory) and a positive cnn_width and feature".into(),
            ));
        }
        if let Some(ac) = &self.actor_critic {
            ac.check()?;
            if !self.variant.target_checker() {
                return Err(ModelError::Config(format!(
                    "actor_critic trains the moves and leaves stopping to the target checker, which variant {} has not",
                    self.variant
                )));
            }
            if r.expert_states || r.segment_len < 2 {
                return Err(ModelError::Config(
                    "actor_critic needs trajectories of at least 2 steps: set rollout.expert_states to false and rollout.segment_len to 2 or more".into(),
                ));
            }
        }
        Ok(())
    }

    /// The network this recipe trains.
    pub fn network(&self) -> NetworkConfig {
        self.preset
            .network()
            .with_variant(self.variant)
            .with_modality(self.modality)
            .with_latent_std(LatentStd::recorded(Some(self.latent_std)))
            .with_center_input(NetworkConfig::recorded_centering(self.center_input))
            .with_fusion(Fusion::recorded(self.fusion))
            .with_memory(Memory::recorded(self.memory))
            .with_value_head(self.actor_critic.is_some().then_some(true))
            .with_backbone(self.backbone.as_ref().map(BackboneRecipe::config))
    }

    /// A fresh trainer for this recipe's `network` (seeded weights), with the recipe's
    /// backbone loaded into it.
    pub fn fresh_trainer(
        &self,
        network: &NetworkConfig,
        device: &burn::tensor::Device,
        seed: u64,
    ) -> Result<crate::training::trainer::Trainer> {
        let mut trainer = crate::training::trainer::Trainer::seeded(
            network.clone(),
            self.loss_config()?,
            self.optim,
            device,
            seed,
        )?;
        if let Some(b) = &self.backbone {
            crate::backbone::install(&mut trainer.model, network, Path::new(&b.weights), device)?;
        }
        Ok(trainer)
    }

    /// The named loss weights with the recipe's overrides.
    pub fn loss_config(&self) -> Result<LossConfig> {
        let mut weights = self
            .loss
            .config()
            .with_detach_neo_target(self.detach_neo_target)
            .with_actor_critic(self.actor_critic);
        if let Some(w) = self.stop_weight {
            if !(w.is_finite() && w > 0.0) {
                return Err(ModelError::Config(format!(
                    "stop_weight must be a positive number, got {w}"
                )));
            }
            weights.stop_weight = w;
        }
        Ok(weights)
    }
}
