//! The recipe flags that `train`, `learner`, `worker` and `cluster local` share: a recipe
//! file (`--recipe FILE`) with one flag per setting on top. Every flag is optional, so a
//! flag given overrides the file and a flag left out keeps the file's value (or the
//! default); the commands then pass the resolved [`Recipe`] on, never its flags.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use neonav_env::Modality;
use neonav_model::config::{ActorCriticConfig, Fusion, LatentStd, Memory, Variant};
use neonav_model::recipe::{
    BackboneRecipe, LossWeights, Preset, Recipe, parse_modality, parse_variant,
};

/// The part of a recipe that shapes collection: what workers need.
#[derive(Args, Clone, Debug, Default)]
pub struct RolloutArgs {
    /// Probability of executing the expert's action (0 on-policy, the default; 1
    /// behaviour cloning).
    #[arg(long)]
    expert_mix: Option<f64>,
    /// Where the expert's share ends: it falls linearly from --expert-mix to this over
    /// --expert-mix-updates updates (DAgger's decaying β; default: it stays).
    #[arg(long)]
    expert_mix_final: Option<f64>,
    /// Updates over which the expert's share falls to --expert-mix-final.
    #[arg(long)]
    expert_mix_updates: Option<u64>,
    /// Trajectory segments per update and steps per segment (the paper's 6 × 10).
    #[arg(long)]
    segments: Option<usize>,
    #[arg(long)]
    segment_len: Option<usize>,
    /// Share of training starts near the goal (default: the dataset's, 1/7; with
    /// --expert-states the share of states within 3 actions of the goal, 0.25).
    #[arg(long)]
    near_probability: Option<f64>,
    /// Train on expert-labelled states sampled around the goals (each a new home, goal and
    /// view) instead of rollouts: segments × segment-len states per update.
    #[arg(long)]
    expert_states: bool,
    /// Go on with each rollout stream's episode from one update to the next instead of
    /// starting a fresh task for every segment (what a recurrent policy trains on).
    #[arg(long)]
    continue_episodes: bool,
    /// Beside the rollout segments, this many expert-labelled states sampled around the
    /// goals per update (each a segment of one step; default 0).
    #[arg(long)]
    sampled_states: Option<usize>,
}

impl RolloutArgs {
    fn apply(&self, recipe: &mut Recipe) {
        let r = &mut recipe.rollout;
        if let Some(v) = self.expert_mix {
            r.expert_mix = v;
        }
        if let Some(v) = self.expert_mix_final {
            r.expert_mix_final = Some(v);
        }
        if let Some(v) = self.expert_mix_updates {
            r.expert_mix_updates = v;
        }
        if let Some(v) = self.segments {
            r.segments = v;
        }
        if let Some(v) = self.segment_len {
            r.segment_len = v;
        }
        if let Some(v) = self.near_probability {
            r.near_probability = Some(v);
        }
        r.expert_states |= self.expert_states;
        r.continue_episodes |= self.continue_episodes;
        if let Some(v) = self.sampled_states {
            r.sampled_states = v;
        }
    }
}

/// `--max-grad-norm`: a positive number, or `none`.
#[derive(Clone, Copy, Debug)]
pub struct MaxGradNorm(Option<f64>);

fn parse_max_grad_norm(text: &str) -> std::result::Result<MaxGradNorm, String> {
    if text == "none" {
        return Ok(MaxGradNorm(None));
    }
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(MaxGradNorm(Some(v))),
        _ => Err(format!(
            "expected a positive number or `none`, got `{text}`"
        )),
    }
}

/// `--backbone`: a learned encoder's directory, or `none` for no backbone at all.
#[derive(Clone, Debug)]
pub enum BackboneArg {
    None,
    Dir(PathBuf),
}

fn parse_backbone(text: &str) -> std::result::Result<BackboneArg, String> {
    match text {
        "" => Err("expected a directory or `none`".into()),
        "none" => Ok(BackboneArg::None),
        dir => Ok(BackboneArg::Dir(PathBuf::from(dir))),
    }
}

/// Every setting of what a run learns.
#[derive(Args, Clone, Debug, Default)]
pub struct RecipeArgs {
    /// A recipe file (JSON, such as recipes/transfer.json). Fields it leaves out keep their
    /// defaults; the flags below override it. Each checkpoint keeps the recipe it was
    /// trained with.
    #[arg(long)]
    recipe: Option<PathBuf>,
    /// `paper`, `small` (the default; CPU in minutes), `pooled` (no CNN: each channel
    /// averaged to 8×8, then two learned layers), `tiny` or `tiny-pooled` (tests, 16×16
    /// images).
    #[arg(long)]
    preset: Option<Preset>,
    /// ours (the default), no-vg, no-cp, no-tc, neonav or td-a3c-il.
    #[arg(long, value_parser = parse_variant)]
    variant: Option<Variant>,
    /// Input images: depth (the default, 2 channels), rgb (3) or rgb-d (5), the paper's
    /// modality study.
    #[arg(long, value_parser = parse_modality)]
    modality: Option<Modality>,
    /// How each view meets the goal in the fusion: `concat` (the paper's, the default) or
    /// `compare` (with |f(v) − f(g)| and f(v) ⊙ f(g) beside them). Part of the network: a
    /// resumed run must say the same.
    #[arg(long)]
    fusion: Option<Fusion>,
    /// A recurrent state carried through each episode: `none` (the paper's reactive
    /// policy, the default) or `gru` (a GRU cell over the fused feature and the previous
    /// action, read by the controller). Needs rollouts, not --expert-states. Part of the
    /// network: a resumed run must say the same.
    #[arg(long)]
    memory: Option<Memory>,
    /// Loss weights: `reference` (reconstruction 0.1, the default), `paper` (0.01) or
    /// `balanced` (reference, with the target checker's classes balanced). A resumed run
    /// keeps its checkpoint's.
    #[arg(long)]
    loss: Option<LossWeights>,
    /// Weight of steps inside the success region in the target checker's loss (overrides
    /// the one of --loss: 1 for reference and paper, 10 for balanced).
    #[arg(long)]
    stop_weight: Option<f64>,
    /// Stop gradients through the reconstruction target φ(x_{t+1}).
    #[arg(long)]
    detach_neo_target: bool,
    /// How the posterior and prior sample the latent code: `exp-half` (σ = exp(s/2), the
    /// reference code's and the default) or `softplus` (σ = s, as the KL term reads it).
    /// Part of the network: a resumed run must name the same.
    #[arg(long)]
    latent_std: Option<LatentStd>,
    /// Subtract a per-pixel mean image (of the first batch's training views, kept in the
    /// checkpoint) from every input image. Part of the network.
    #[arg(long)]
    center_input: bool,
    /// RMSprop's learning rate (the default 1e-4). A resumed run keeps its checkpoint's.
    #[arg(long)]
    lr: Option<f64>,
    /// Let the learning rate fall linearly to nothing over this many updates (absent: a
    /// constant rate). A resumed run keeps its checkpoint's.
    #[arg(long, value_name = "UPDATES")]
    lr_decay_steps: Option<u64>,
    /// Global gradient-norm clip (the default 0.5), or `none` to leave gradients unclipped.
    #[arg(long, value_parser = parse_max_grad_norm)]
    max_grad_norm: Option<MaxGradNorm>,
    /// Add an actor-critic term (IMPALA's V-trace policy gradient, value regression and
    /// entropy bonus, over habitat's image-goal reward) with its default weights, unless
    /// the recipe file sets `actor_critic`. Needs rollouts of at least 2 steps and a
    /// variant with a target checker; the network gains a value head.
    #[arg(long)]
    actor_critic: bool,
    /// A learned encoder's frozen CNN, as `neonav encoder train --out DIR` wrote it: its
    /// features join the pooled grid (preset pooled). Fresh networks load it; checkpoints
    /// carry it from then on. `none` drops the recipe file's (the pooled grid alone). Part
    /// of the network.
    #[arg(long, value_name = "DIR", value_parser = parse_backbone)]
    backbone: Option<BackboneArg>,
    #[command(flatten)]
    rollout: RolloutArgs,
}

impl RecipeArgs {
    /// The recipe: the file's (or the paper-faithful defaults), then every flag given.
    pub fn resolve(&self) -> Result<Recipe> {
        self.resolve_over(Recipe::default())
    }

    /// As `resolve`, with `default` where no file is given.
    pub fn resolve_over(&self, default: Recipe) -> Result<Recipe> {
        let mut recipe = match &self.recipe {
            Some(path) => load(path)?,
            None => default,
        };
        if let Some(v) = self.preset {
            recipe.preset = v;
        }
        if let Some(v) = self.variant {
            recipe.variant = v;
        }
        if let Some(v) = self.modality {
            recipe.modality = v;
        }
        if let Some(v) = self.fusion {
            recipe.fusion = v;
        }
        if let Some(v) = self.memory {
            recipe.memory = v;
        }
        if let Some(v) = self.loss {
            recipe.loss = v;
        }
        if let Some(v) = self.stop_weight {
            recipe.stop_weight = Some(v);
        }
        recipe.detach_neo_target |= self.detach_neo_target;
        if let Some(v) = self.latent_std {
            recipe.latent_std = v;
        }
        recipe.center_input |= self.center_input;
        if let Some(v) = self.lr {
            recipe.optim.learning_rate = v;
        }
        if let Some(v) = self.lr_decay_steps {
            recipe.optim.decay_steps = Some(v);
        }
        if let Some(MaxGradNorm(v)) = self.max_grad_norm {
            recipe.optim.max_grad_norm = v;
        }
        match &self.backbone {
            None => {}
            Some(BackboneArg::None) => recipe.backbone = None,
            Some(BackboneArg::Dir(dir)) => {
                let meta = neonav_model::backbone::read_meta(dir)
                    .with_context(|| format!("--backbone {}", dir.display()))?;
                recipe.backbone = Some(BackboneRecipe {
                    weights: dir.display().to_string(),
                    cnn_width: meta.backbone.cnn_width,
                    feature: meta.backbone.feature,
                });
            }
        }
        if self.actor_critic && recipe.actor_critic.is_none() {
            recipe.actor_critic = Some(ActorCriticConfig::default());
        }
        self.rollout.apply(&mut recipe);
        recipe.check().context("the recipe")?;
        Ok(recipe)
    }
}

/// A worker's recipe: the file and the collection flags.
#[derive(Args, Clone, Debug, Default)]
pub struct WorkerRecipeArgs {
    /// A recipe file (JSON); a worker reads its `rollout` part. The flags below override
    /// it.
    #[arg(long)]
    recipe: Option<PathBuf>,
    #[command(flatten)]
    rollout: RolloutArgs,
}

impl WorkerRecipeArgs {
    pub fn resolve(&self) -> Result<Recipe> {
        let mut recipe = match &self.recipe {
            Some(path) => load(path)?,
            None => Recipe::default(),
        };
        self.rollout.apply(&mut recipe);
        recipe.check().context("the recipe")?;
        Ok(recipe)
    }
}

fn load(path: &Path) -> Result<Recipe> {
    Recipe::load(path).with_context(|| format!("reading {}", path.display()))
}

/// `neonav recipe`: the resolved recipe as JSON.
pub fn print(args: &RecipeArgs) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(&args.resolve()?)?);
    Ok(())
}
