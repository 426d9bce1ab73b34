//! What a model is: its size preset, variant (the paper's ablations and baselines), input
//! modality and loss weights. Serialised into every checkpoint.

use burn::config::Config;
use neonav_env::Modality;
use neonav_env::reward::RewardConfig;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// The paper's ablations and baselines, one switch each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The full model: generative NEO module, collision head, target checker.
    Ours,
    /// No generative module: the controller sees the fused feature.
    NoVg,
    /// No collision head.
    NoCp,
    /// No target checker: stop is a seventh policy action.
    NoTc,
    /// The prior work: generative module, no collision head, no target checker.
    Neonav,
    /// Target-driven siamese policy trained by imitation, with collision head and checker.
    TdA3cIl,
    /// Uniformly random actions (nothing to train).
    Random,
}

impl Variant {
    pub const ALL: [Variant; 7] = [
        Variant::Ours,
        Variant::NoVg,
        Variant::NoCp,
        Variant::NoTc,
        Variant::Neonav,
        Variant::TdA3cIl,
        Variant::Random,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Ours => "ours",
            Variant::NoVg => "no-vg",
            Variant::NoCp => "no-cp",
            Variant::NoTc => "no-tc",
            Variant::Neonav => "neonav",
            Variant::TdA3cIl => "td-a3c-il",
            Variant::Random => "random",
        }
    }

    pub fn parse(name: &str) -> Result<Variant> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == name)
            .ok_or_else(|| {
                ModelError::Config(format!(
                    "unknown variant {name:?} (expected one of {})",
                    Self::ALL.map(|v| v.name()).join(", ")
                ))
            })
    }

    /// Has the conditional VAE (posterior, prior, decoder) that imagines the next view.
    pub fn generative(self) -> bool {
        matches!(
            self,
            Variant::Ours | Variant::NoCp | Variant::NoTc | Variant::Neonav
        )
    }

    pub fn collision_head(self) -> bool {
        matches!(
            self,
            Variant::Ours | Variant::NoVg | Variant::NoTc | Variant::TdA3cIl
        )
    }

    pub fn target_checker(self) -> bool {
        matches!(
            self,
            Variant::Ours | Variant::NoVg | Variant::NoCp | Variant::TdA3cIl
        )
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Weights of the loss terms (the reference code's values by default).
#[derive(Config, Debug, PartialEq)]
pub struct LossConfig {
    #[config(default = 1.0)]
    pub action: f64,
    #[config(default = 0.4)]
    pub collision: f64,
    #[config(default = 0.4)]
    pub target_check: f64,
    /// Weight of each feature-space reconstruction MSE (the paper states 0.01).
    #[config(default = 0.1)]
    pub reconstruction: f64,
    #[config(default = 1e-4)]
    pub kl: f64,
    /// Stop gradients through the reconstruction target φ(x_{t+1}). The reference code
    /// lets them flow (the default); detaching keeps the reconstruction term from pulling
    /// the CNN's features towards what the decoder finds easy to predict.
    #[config(default = false)]
    pub detach_neo_target: bool,
    /// Weight of a step inside the success region in the target checker's BCE (1 in the
    /// reference). Such steps are a few per cent of on-policy data; weighing them up
    /// balances the two classes.
    #[config(default = 1.0)]
    pub stop_weight: f64,
    /// An actor-critic term beside imitation (absent: imitation alone). See
    /// `ActorCriticConfig`.
    pub actor_critic: Option<ActorCriticConfig>,
}

/// The weights of an actor-critic term (IMPALA's: a V-trace-corrected policy gradient, a
/// value regression and an entropy bonus) and the reward it maximises.
///
/// Imitation teaches the expert's action in the states the data holds; what it cannot
/// teach is what to do where the expert's choice is not what helps a policy that cannot
/// see the goal (where to look next). The reward pays for getting there, in whatever way
/// the policy finds. The policy gradient acts on the six moves; stopping stays the target
/// checker's, trained on the expert's exact labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorCriticConfig {
    /// Weight of the policy-gradient term.
    pub policy: f64,
    /// Weight of the value regression (½ squared error to the V-trace target).
    pub value: f64,
    /// Weight of the entropy bonus over the moves.
    pub entropy: f64,
    /// γ per step.
    pub discount: f32,
    /// V-trace's truncation of the importance weights, ρ̄ and c̄.
    pub rho_bar: f32,
    pub c_bar: f32,
    pub reward: RewardConfig,
    /// Weight of the imitation term on the moves (the controller's cross-entropy to the
    /// expert's action) beside this one: 1 keeps imitation as it is, 0 trains the moves
    /// by the reward alone, reinforcement learning from scratch as the paper's TD-A3C
    /// baseline is (the collision head and the target checker keep their labels, which the
    /// environment gives, not the expert).
    pub imitation: f64,
}

impl Default for ActorCriticConfig {
    fn default() -> Self {
        Self {
            policy: 1.0,
            value: 0.5,
            entropy: 0.01,
            discount: 0.99,
            rho_bar: 1.0,
            c_bar: 1.0,
            reward: RewardConfig::default(),
            imitation: 1.0,
        }
    }
}

impl ActorCriticConfig {
    /// Refuses weights no run can train with, naming the field.
    pub fn check(&self) -> Result<()> {
        for (name, value) in [
            ("policy", self.policy),
            ("value", self.value),
            ("entropy", self.entropy),
            ("imitation", self.imitation),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ModelError::Config(format!(
                    "actor_critic.{name} must be a number of at least 0, got {value}"
                )));
            }
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return Err(ModelError::Config(format!(
                "actor_critic.discount {} is outside [0, 1]",
                self.discount
            )));
        }
        for (name, value) in [("rho_bar", self.rho_bar), ("c_bar", self.c_bar)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError::Config(format!(
                    "actor_critic.{name} must be a positive number, got {value}"
                )));
            }
        }
        self.reward.check().map_err(|e| match e {
            neonav_env::EnvError::Config { what, reason } => {
                ModelError::Config(format!("actor_critic.{what} {reason}"))
            }
            other => ModelError::Config(format!("actor_critic.reward: {other}")),
        })
    }
}

/// The grid side of the `pooled` preset.
pub const POOLED_GRID: usize = 8;

/// The stop-class weight of `balanced` (`--stop-weight` in training overrides it).
pub const BALANCED_STOP_WEIGHT: f64 = 10.0;

impl LossConfig {
    /// The reference code's weights.
    pub fn reference() -> Self {
        Self::new()
    }
    /// The paper's stated α = 0.01 for reconstruction.
    pub fn paper() -> Self {
        Self::new().with_reconstruction(0.01)
    }
    /// The reference weights with the target checker's classes balanced.
    pub fn balanced() -> Self {
        Self::new().with_stop_weight(BALANCED_STOP_WEIGHT)
    }
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "reference" => Ok(Self::reference()),
            "paper" => Ok(Self::paper()),
            "balanced" => Ok(Self::balanced()),
            other => Err(ModelError::Config(format!(
                "unknown loss weights {other:?} (expected reference, paper or balanced)"
            ))),
        }
    }
}

/// The network's sizes.
#[derive(Config, Debug, PartialEq)]
pub struct NetworkConfig {
    /// Side of the square input images.
    #[config(default = 64)]
    pub image_size: usize,
    /// Channels of the first convolution; each stride-2 convolution doubles them.
    #[config(default = 64)]
    pub cnn_width: usize,
    /// Feature size F: the CNN output, fused features, latent code. Hidden layers are 2F.
    #[config(default = 512)]
    pub feature: usize,
    #[config(default = "Modality::Depth")]
    pub modality: Modality,
    #[config(default = "Variant::Ours")]
    pub variant: Variant,
    /// How the Gaussian heads sample the latent code (absent: the reference code's way).
    pub latent_std: Option<LatentStd>,
    /// Subtract a per-pixel mean image of the training views from every input image
    /// (absent or false: the reference code's raw input). See `Encoder::input_mean`.
    pub center_input: Option<bool>,
    /// Replace the CNN by a fixed average pooling of every channel to a grid of this side,
    /// followed by two learned layers (absent: the paper's CNN). See `Encoder`.
    pub pooled_grid: Option<usize>,
    /// Give the fusion comparison features beside the concatenation (absent: the paper's
    /// concatenation). See `Fusion`.
    pub fusion: Option<Fusion>,
    /// A recurrent state carried through each episode (absent: none, the paper's reactive
    /// policy). See `Memory`.
    pub memory: Option<Memory>,
    /// A value head V(x) beside the controller, reading what the controller reads (absent:
    /// none), for an actor-critic term.
    pub value_head: Option<bool>,
    /// A pretrained, frozen CNN whose features join a pooled encoder's grid before its
    /// learned layers (absent: none). See `Encoder::backbone`.
    pub backbone: Option<BackboneConfig>,
}

/// The shape of a learned encoder's frozen CNN: `cnn_width` channels in its first
/// convolution (doubling at each of the stride-2 convolutions down to 4×4), `feature`
/// outputs. Its weights come from `neonav encoder train` (`crate::backbone`).
#[derive(Config, Debug, PartialEq, Eq, Copy)]
pub struct BackboneConfig {
    #[config(default = 16)]
    pub cnn_width: usize,
    #[config(default = 128)]
    pub feature: usize,
}

/// A recurrent state that an agent carries from step to step of an episode.
///
/// The paper's policy is reactive: it sees the current panorama, the goal and the previous
/// action, and nothing of where it has been, so once the goal is out of sight it paces the
/// rooms it has already seen. With `Gru`, a GRU cell of width F reads the fused feature xx
/// and the previous action at every step, and the controller sees its state beside its
/// other inputs. The state is zero at an episode's first step; training unrolls it over
/// segments of consecutive steps and back-propagates through them (truncated at each
/// segment's start, from the state the acting policy had there).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Memory {
    /// Reactive: no state (the paper's).
    #[default]
    None,
    /// A GRU cell over [xx, one-hot previous action], state of width F.
    Gru,
}

impl Memory {
    /// What a `NetworkConfig` records: no memory as absent, as checkpoints from before the
    /// switch have it.
    pub fn recorded(chosen: Self) -> Option<Self> {
        (chosen != Self::None).then_some(chosen)
    }

    pub fn is_recurrent(self) -> bool {
        self != Self::None
    }
}

/// How each view's feature meets the goal's in the fusion's first layer.
///
/// The paper concatenates [f(v), f(g)], so whether a view matches the goal has to be
/// learnt as a function of two vectors; trained on a few homes, that function fits those
/// homes. Giving the layer |f(v) − f(g)| and f(v) ⊙ f(g) as well makes "how alike" a
/// direct input, one that holds in a home never seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Fusion {
    /// [f(v), f(g)]: the paper's.
    #[default]
    Concat,
    /// [f(v), f(g), |f(v) − f(g)|, f(v) ⊙ f(g)].
    Compare,
}

impl Fusion {
    /// What a `NetworkConfig` records: the paper's concatenation as absent, as checkpoints
    /// from before the switch have it.
    pub fn recorded(chosen: Self) -> Option<Self> {
        (chosen != Self::Concat).then_some(chosen)
    }

    /// Inputs of the fusion's first layer per view, in feature widths.
    pub fn width(self) -> usize {
        match self {
            Self::Concat => 2,
            Self::Compare => 4,
        }
    }
}

/// How a Gaussian head's s = softplus(·) becomes the standard deviation it samples with.
///
/// The reference code samples z = μ + exp(s/2)·ε, reading s as a log-variance, while its
/// KL term reads s as a standard deviation. With s ≥ 0 the first can never sample with a
/// standard deviation under 1, which in trained models is larger than the part of μ that
/// varies with the input; the second lets the noise shrink where the loss wants it to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LatentStd {
    /// σ = exp(s/2): the reference code's sampling.
    #[default]
    ExpHalf,
    /// σ = s, the standard deviation the KL term assumes.
    Softplus,
}

impl LatentStd {
    /// What a `NetworkConfig` records for `chosen`: the reference sampling as absent, as
    /// checkpoints from before the switch have it, so that either resumes the other.
    pub fn recorded(chosen: Option<Self>) -> Option<Self> {
        chosen.filter(|s| *s != Self::ExpHalf)
    }

    /// The standard deviation for a head's s.
    pub fn std(self, s: f32) -> f32 {
        match self {
            Self::ExpHalf => (s / 2.0).exp(),
            Self::Softplus => s,
        }
    }
}

impl NetworkConfig {
    /// Sizes by preset: `paper` (docs/design.md's shapes), `small` (CPU training in minutes),
    /// `pooled` (no CNN: every channel averaged to 8×8, then two learned layers; updates
    /// are MLP work), `tiny` (tests, 16×16 images) and `tiny-pooled` (tests, pooled to 4×4).
    pub fn preset(name: &str) -> Result<Self> {
        name.parse::<crate::recipe::Preset>()
            .map(crate::recipe::Preset::network)
            .map_err(ModelError::Config)
    }

    /// Whether the CNN subtracts a mean image from its input.
    pub fn centers_input(&self) -> bool {
        self.center_input.unwrap_or(false)
    }

    /// What a `NetworkConfig` records for `chosen`: no centring as absent, as checkpoints
    /// from before the switch have it, so that either resumes the other.
    pub fn recorded_centering(chosen: bool) -> Option<bool> {
        chosen.then_some(true)
    }

    pub fn fusion(&self) -> Fusion {
        self.fusion.unwrap_or_default()
    }

    pub fn memory(&self) -> Memory {
        self.memory.unwrap_or_default()
    }

    /// The width of the recurrent state (F), or `None` for a network without memory.
    pub fn memory_width(&self) -> Option<usize> {
        self.memory().is_recurrent().then_some(self.feature)
    }

    pub fn has_value_head(&self) -> bool {
        self.value_head.unwrap_or(false)
    }

    /// The side of the grid a pooled encoder averages to, or `None` for the CNN.
    pub fn pooled(&self) -> Option<usize> {
        self.pooled_grid
    }

    /// The learned encoder's frozen CNN, if the network has one.
    pub fn backbone(&self) -> Option<BackboneConfig> {
        self.backbone
    }

    pub fn in_channels(&self) -> usize {
        self.modality.channels()
    }

    /// Stride-2 convolutions that bring the image down to 4×4.
    pub fn downsamplings(&self) -> Result<usize> {
        let s = self.image_size;
        if s < 8 || !s.is_power_of_two() {
            return Err(ModelError::Config(format!(
                "image_size {s} must be a power of two of at least 8"
            )));
        }
        Ok(s.trailing_zeros() as usize - 2)
    }

    pub fn validate(&self) -> Result<()> {
        self.downsamplings()?;
        if let Some(grid) = self.pooled_grid {
            if grid == 0 || grid > self.image_size || !self.image_size.is_multiple_of(grid) {
                return Err(ModelError::Config(format!(
                    "pooled_grid {grid} must divide image_size {}",
                    self.image_size
                )));
            }
            if self.centers_input() {
                return Err(ModelError::Config(
                    "center_input applies to the CNN's full-size images; a pooled encoder takes none".into(),
                ));
            }
        }
        if let Some(backbone) = self.backbone {
            if self.pooled_grid.is_none() {
                return Err(ModelError::Config(
                    "backbone features join a pooled encoder's grid; set pooled_grid (preset pooled)".into(),
                ));
            }
            if backbone.cnn_width == 0 || backbone.feature == 0 {
                return Err(ModelError::Config(
                    "backbone.cnn_width and backbone.feature must be positive".into(),
                ));
            }
        }
        if self.cnn_width == 0 || self.feature < 2 {
            return Err(ModelError::Config(
                "cnn_width must be positive and feature at least 2".into(),
            ));
        }
        Ok(())
    }
}
