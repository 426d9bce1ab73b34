//! `neonav train` and `neonav eval`: the model on the benchmark, in one process.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::metrics::Summary;
use neonav_env::scene::Scene;
use neonav_model::checkpoint;
use neonav_model::data::RolloutConfig;
use neonav_model::evaluate::{Acting, evaluate_model_parallel, evaluate_random};
use neonav_model::run::{TrainOptions, checkpoints_dir, train};
use neonav_model::train::OptimConfig;
use neonav_model::{Fusion, LatentStd, Variant};
use serde_json::json;

use crate::commands::device::{DeviceKind, device};
use crate::progress;

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset directory (from `neonav scenes generate`).
    #[arg(long)]
    data: PathBuf,
    /// Run directory: checkpoints, metrics.jsonl.
    #[arg(long)]
    out: PathBuf,
    /// `paper`, `small` (CPU in minutes), `pooled` (no CNN: each channel averaged to 8×8,
    /// then two learned layers) or `tiny` (tests, 16×16 images).
    #[arg(long, default_value = "small")]
    preset: String,
    /// ours, no-vg, no-cp, no-tc, neonav, td-a3c-il.
    #[arg(long, default_value = "ours")]
    variant: String,
    #[command(flatten)]
    switches: RecipeSwitches,
    /// Total updates (a resumed run counts its earlier ones).
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    /// Continue from the newest valid checkpoint in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 100)]
    checkpoint_every: u64,
    #[arg(long, default_value_t = 3)]
    keep_checkpoints: usize,
    /// Evaluate on the test split every E updates (0: never).
    #[arg(long, default_value_t = 100)]
    eval_every: u64,
    /// Dataset whose test split those evaluations use (default: --data). Give validation
    /// homes here, so that picking a checkpoint never looks at the test homes.
    #[arg(long)]
    eval_data: Option<PathBuf>,
    #[arg(long, default_value_t = 100)]
    eval_tasks: usize,
    /// Probability of executing the expert's action (0 on-policy, 1 behaviour cloning).
    #[arg(long, default_value_t = 0.0)]
    expert_mix: f64,
    /// Trajectory segments per update and steps per segment (the paper: 6 × 10).
    #[arg(long, default_value_t = 6)]
    segments: usize,
    #[arg(long, default_value_t = 10)]
    segment_len: usize,
    /// Share of training starts near the goal (default: the dataset's, 1/7; with
    /// --expert-states the share of states within 3 actions of the goal, 0.25).
    #[arg(long)]
    near_probability: Option<f64>,
    /// Train on expert-labelled states sampled around the goals (each a new home, goal and
    /// view) instead of rollouts: segments × segment-len states per update.
    #[arg(long)]
    expert_states: bool,
    #[command(flatten)]
    optim: OptimArgs,
    /// Loss weights: `reference` (reconstruction 0.1), `paper` (0.01) or `balanced`
    /// (reference, with the target checker's classes balanced).
    #[arg(long, default_value = "reference")]
    loss: String,
    /// Stop gradients through the reconstruction target φ(x_{t+1}).
    #[arg(long)]
    detach_neo_target: bool,
    /// Weight of steps inside the success region in the target checker's loss (overrides
    /// the one of --loss: 1 for reference and paper, 10 for balanced). Like --loss, it is
    /// the checkpoint's in a resumed run.
    #[arg(long)]
    stop_weight: Option<f64>,
    /// How the posterior and prior sample the latent code: `exp-half` (σ = exp(s/2), the
    /// reference code's) or `softplus` (σ = s, as the KL term reads it). Part of the
    /// network: a resumed run must name the same.
    #[arg(long, value_enum, default_value_t = LatentStdArg::ExpHalf)]
    latent_std: LatentStdArg,
    /// Subtract a per-pixel mean image (of the first batch's training views, kept in the
    /// checkpoint) from every input image. Part of the network: a resumed run must say the
    /// same.
    #[arg(long)]
    center_input: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

/// Settings of the commands that train (train, learner, cluster local) beyond the paper's:
/// the input, the fusion, and a run that starts from another's weights.
#[derive(Args, Clone)]
pub struct RecipeSwitches {
    /// Input images: depth (2 channels), rgb (3) or rgb-d (5), the paper's modality study.
    #[arg(long, value_enum, default_value_t = ModalityArg::Depth)]
    pub modality: ModalityArg,
    /// How each view meets the goal in the fusion: `concat` (the paper's) or `compare`
    /// (with |f(v) − f(g)| and f(v) ⊙ f(g) beside them). Part of the network: a resumed run
    /// must say the same.
    #[arg(long, value_enum, default_value_t = FusionArg::Concat)]
    pub fusion: FusionArg,
    /// Start a new run from this checkpoint's weights (a checkpoint or run directory; an
    /// exported one will do), with fresh optimiser state: fine-tuning. Its network must be
    /// the one the other flags describe. Ignored by a run that already has checkpoints.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
}

impl RecipeSwitches {
    /// The checkpoint `--init-from` names, resolved (a run directory gives its newest).
    pub fn init_checkpoint(&self) -> Result<Option<PathBuf>> {
        self.init_from
            .as_deref()
            .map(resolve_checkpoint)
            .transpose()
    }

    /// The same settings as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = vec![
            "--modality".into(),
            self.modality.name().into(),
            "--fusion".into(),
            self.fusion.name().into(),
        ];
        if let Some(dir) = &self.init_from {
            args.extend(["--init-from".into(), dir.display().to_string()]);
        }
        args
    }
}

/// `--fusion` of the commands that train.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum FusionArg {
    Concat,
    Compare,
}

impl FusionArg {
    pub fn name(self) -> &'static str {
        match self {
            Self::Concat => "concat",
            Self::Compare => "compare",
        }
    }
}

impl From<FusionArg> for Fusion {
    fn from(f: FusionArg) -> Self {
        match f {
            FusionArg::Concat => Fusion::Concat,
            FusionArg::Compare => Fusion::Compare,
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ModalityArg {
    Depth,
    Rgb,
    #[value(name = "rgb-d")]
    RgbD,
}

impl ModalityArg {
    pub fn name(self) -> &'static str {
        match self {
            Self::Depth => "depth",
            Self::Rgb => "rgb",
            Self::RgbD => "rgb-d",
        }
    }
}

/// RMSprop's flags of the commands that train (the paper's settings by default). Like the
/// loss weights, a resumed run keeps its checkpoint's.
#[derive(Args, Clone)]
pub struct OptimArgs {
    /// RMSprop's learning rate.
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Global gradient-norm clip, or `none` to leave gradients unclipped.
    #[arg(long, default_value = "0.5", value_parser = parse_max_grad_norm)]
    max_grad_norm: MaxGradNorm,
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

impl OptimArgs {
    pub fn config(&self) -> OptimConfig {
        OptimConfig {
            learning_rate: self.lr,
            max_grad_norm: self.max_grad_norm.0,
            ..OptimConfig::default()
        }
    }

    /// The same settings as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let clip = self
            .max_grad_norm
            .0
            .map_or_else(|| "none".to_string(), |v| v.to_string());
        vec![
            "--lr".into(),
            self.lr.to_string(),
            "--max-grad-norm".into(),
            clip,
        ]
    }
}

/// `--latent-std` of the commands that train.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum LatentStdArg {
    ExpHalf,
    Softplus,
}

impl LatentStdArg {
    /// The value as written on a command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::ExpHalf => "exp-half",
            Self::Softplus => "softplus",
        }
    }
}

impl From<LatentStdArg> for LatentStd {
    fn from(s: LatentStdArg) -> Self {
        match s {
            LatentStdArg::ExpHalf => LatentStd::ExpHalf,
            LatentStdArg::Softplus => LatentStd::Softplus,
        }
    }
}

impl From<ModalityArg> for neonav_env::Modality {
    fn from(m: ModalityArg) -> Self {
        match m {
            ModalityArg::Depth => neonav_env::Modality::Depth,
            ModalityArg::Rgb => neonav_env::Modality::Rgb,
            ModalityArg::RgbD => neonav_env::Modality::RgbD,
        }
    }
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    let variant = Variant::parse(&args.variant)?;
    let mut opts = TrainOptions::new(args.data.clone(), args.out.clone());
    opts.preset = args.preset.clone();
    opts.variant = variant;
    opts.modality = args.switches.modality.into();
    opts.loss = args.loss.clone();
    opts.detach_neo_target = args.detach_neo_target;
    opts.stop_weight = args.stop_weight;
    opts.latent_std = Some(args.latent_std.into());
    opts.center_input = args.center_input;
    opts.fusion = args.switches.fusion.into();
    opts.eval_data = args.eval_data.clone();
    if args.resume && args.switches.init_from.is_some() {
        bail!("--init-from starts a new run; it cannot be combined with --resume");
    }
    opts.init_from = args.switches.init_checkpoint()?;
    opts.steps = args.steps;
    opts.resume = args.resume;
    opts.checkpoint_every = args.checkpoint_every;
    opts.keep_checkpoints = args.keep_checkpoints;
    opts.eval_every = args.eval_every;
    opts.eval_tasks = args.eval_tasks;
    opts.rollout = RolloutConfig {
        segments: args.segments,
        segment_len: args.segment_len,
        expert_mix: args.expert_mix,
        near_probability: args.near_probability,
        expert_states: args.expert_states,
        ..RolloutConfig::default()
    };
    opts.optim = args.optim.config();
    opts.seed = args.seed;
    let dev = device(args.device)?.autodiff();
    let bar = progress::bar(args.steps, "train");
    let trainer = train(&opts, &dev, |p| {
        bar.set_position(p.step);
        let mut msg = format!(
            "loss {:.3} (ce {:.3} cpm {:.3} tcm {:.3} rec {:.3} kl {:.3}) {:.1} samples/s",
            p.loss.total,
            p.loss.action,
            p.loss.collision,
            p.loss.target_check,
            p.loss.reconstruction,
            p.loss.kl,
            p.samples_per_s
        );
        if let Some(m) = p.eval {
            msg.push_str(&format!(" | test SR {:.3} SPL {:.3}", m.success, m.spl));
            tracing::info!(
                step = p.step,
                success = m.success,
                spl = m.spl,
                collisions = m.collisions,
                "evaluation"
            );
            redraw_curves(&args.out);
        }
        bar.set_message(msg);
    })
    .with_context(|| format!("training into {}", args.out.display()))?;
    bar.finish_and_clear();
    redraw_curves(&args.out);
    println!(
        "trained {} updates; checkpoints in {}, curves in {}",
        trainer.step,
        checkpoints_dir(&args.out).display(),
        args.out.join("curves.png").display()
    );
    Ok(())
}

/// Redraws `RUN/curves.png`; a failure to plot is logged, never fatal to training.
fn redraw_curves(run: &Path) {
    let result = crate::plot::read_metrics(&run.join("metrics.jsonl"))
        .and_then(|m| crate::plot::plot_curves(&m, &run.join("curves.png")));
    if let Err(e) = result {
        tracing::warn!(error = %format!("{e:#}"), "could not draw curves.png");
    }
}

#[derive(Args)]
pub struct EvalArgs {
    /// A checkpoint directory, or a run directory (its newest valid checkpoint).
    #[arg(long, required_unless_present = "variant")]
    checkpoint: Option<PathBuf>,
    /// Evaluate a built-in baseline instead of a checkpoint (only `random`).
    #[arg(long, conflicts_with = "checkpoint")]
    variant: Option<String>,
    /// Dataset directory.
    #[arg(long, required = true)]
    data: Option<PathBuf>,
    #[arg(long, default_value = "test")]
    split: String,
    /// How many of the split's tasks (from the start of its task file).
    #[arg(long, default_value_t = 500)]
    tasks: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most likely action instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Stop when the target checker's probability of the goal being reached exceeds this.
    #[arg(long, default_value_t = neonav_model::policy::DEFAULT_STOP_THRESHOLD)]
    stop_threshold: f32,
    #[arg(long)]
    json: bool,
    /// Write per-episode rows (scene, task, success, spl, …) to this CSV file.
    #[arg(long)]
    csv: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

/// A checkpoint directory itself, or the newest valid one of a run.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join(checkpoint::META).is_file() {
        return Ok(path.to_path_buf());
    }
    for root in [checkpoints_dir(path), path.to_path_buf()] {
        if let Some((dir, _)) = checkpoint::latest_valid(&root)? {
            return Ok(dir);
        }
    }
    bail!(
        "{} is neither a checkpoint nor a run directory with a valid checkpoint",
        path.display()
    )
}

pub fn run_eval(args: EvalArgs) -> Result<()> {
    let data = args.data.clone().context("--data is required")?;
    let dataset = Dataset::open(&data)?;
    let scenes = dataset.load_split(&args.split)?;
    let file = dataset.load_tasks(&args.split, &scenes)?;
    let tasks = &file.tasks[..args.tasks.min(file.tasks.len())];
    let experts: Vec<SceneExperts> = dataset.experts(&scenes);
    let pairs: Vec<(&Scene, &SceneExperts)> = scenes.iter().zip(&experts).collect();
    let span = tracing::info_span!("job", split = %args.split, tasks = tasks.len());
    let _guard = span.enter();
    let blank: Vec<&str> = scenes
        .iter()
        .filter(|s| s.meta.placeholder_images)
        .map(|s| s.name())
        .collect();
    if args.checkpoint.is_some() && !blank.is_empty() {
        tracing::warn!(
            scenes = ?blank,
            "these scenes have blank stand-in images (imported from AVD's metadata alone): \
             a learned policy sees nothing there"
        );
    }
    let (label, results) = match (&args.checkpoint, &args.variant) {
        (Some(path), _) => {
            let dir = resolve_checkpoint(path)?;
            let dev = device(args.device)?;
            let (model, meta) = checkpoint::load_model(&dir, &dev)
                .with_context(|| format!("loading {}", dir.display()))?;
            let res = scenes
                .first()
                .map(|s| s.observations.resolution.width as usize);
            if res != Some(meta.network.image_size) {
                bail!(
                    "the checkpoint expects {}×{} images but split {} has {:?}",
                    meta.network.image_size,
                    meta.network.image_size,
                    args.split,
                    res
                );
            }
            let bar = progress::bar(tasks.len() as u64, "episodes");
            let results = evaluate_model_parallel(
                &model,
                &dev,
                meta.network.modality,
                &pairs,
                tasks,
                Acting::new(args.seed, args.greedy).with_stop_threshold(args.stop_threshold),
                |chunk| {
                    bar.inc(chunk.len() as u64);
                    Ok(())
                },
            )?;
            bar.finish_and_clear();
            (
                format!("{} ({}, step {})", dir.display(), meta.variant, meta.step),
                results,
            )
        }
        (None, Some(v)) if v == "random" => (
            "random".to_string(),
            evaluate_random(&pairs, tasks, args.seed)?,
        ),
        (None, Some(v)) => bail!("--variant {v:?}: only `random` runs without a checkpoint"),
        (None, None) => bail!("pass --checkpoint PATH or --variant random"),
    };
    let summary = Summary::of(&results);
    if let Some(csv) = &args.csv {
        let mut text = String::from("scene,task,success,spl,collisions,actions,shortest_actions\n");
        for r in &results {
            text.push_str(&format!(
                "{},{},{},{:.6},{},{},{}\n",
                r.scene,
                r.task,
                r.success as u8,
                r.spl,
                r.collisions,
                r.actions,
                r.shortest_actions
            ));
        }
        std::fs::write(csv, text).with_context(|| format!("writing {}", csv.display()))?;
    }
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["policy"] = json!(label);
        v["split"] = json!(args.split);
        v["stop_threshold"] = json!(args.stop_threshold);
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "{label} on {}: {} episodes",
            args.split, summary.overall.episodes
        );
        println!(
            "{:<14} {:>8} {:>8} {:>8} {:>10}",
            "scene", "episodes", "success", "spl", "collisions"
        );
        for (scene, m) in summary.per_scene.iter() {
            println!(
                "{:<14} {:>8} {:>8.3} {:>8.3} {:>10.2}",
                scene, m.episodes, m.success, m.spl, m.collisions
            );
        }
        let m = summary.overall;
        println!(
            "{:<14} {:>8} {:>8.3} {:>8.3} {:>10.2}",
            "overall", m.episodes, m.success, m.spl, m.collisions
        );
    }
    Ok(())
}

#[derive(Args)]
pub struct DiagnoseArgs {
    /// A checkpoint directory, or a run directory (its newest valid checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Probe every N-th view of each scene.
    #[arg(long, default_value_t = 37)]
    stride: usize,
    /// Tasks of the split for the rollout probe: walks that never stop, compared with a
    /// random walk (0: skip it).
    #[arg(long, default_value_t = 200)]
    tasks: usize,
    /// Seed of the rollout probe's action sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    json: bool,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

pub fn run_diagnose(args: DiagnoseArgs) -> Result<()> {
    let dataset = Dataset::open(&args.data)?;
    let scenes = dataset.load_split(&args.split)?;
    let experts: Vec<SceneExperts> = dataset.experts(&scenes);
    let pairs: Vec<(&Scene, &SceneExperts)> = scenes.iter().zip(&experts).collect();
    let dir = resolve_checkpoint(&args.checkpoint)?;
    let dev = device(args.device)?;
    let (model, meta) =
        checkpoint::load_model(&dir, &dev).with_context(|| format!("loading {}", dir.display()))?;
    let mut agent = neonav_model::policy::Agent::new(&model, &dev, meta.network.modality, 0, true)?;
    let d = neonav_model::diagnose::diagnose(&mut agent, &pairs, args.stride)?;
    let rollouts = if args.tasks > 0 {
        let file = dataset.load_tasks(&args.split, &scenes)?;
        let tasks = &file.tasks[..args.tasks.min(file.tasks.len())];
        // The walks act as evaluation does: sampling from the controller's softmax.
        agent.greedy = false;
        Some(neonav_model::diagnose::probe_rollouts(
            &mut agent, &pairs, tasks, args.seed,
        )?)
    } else {
        None
    };
    if args.json {
        let mut value = serde_json::to_value(d)?;
        value["rollouts"] = serde_json::to_value(rollouts)?;
        println!("{value}");
    } else {
        println!(
            "{} (step {}), {} views of split {}",
            dir.display(),
            meta.step,
            d.views,
            args.split
        );
        println!(
            "features: mean |phi| {:.4}, std across views {:.4}, active {:.3}",
            d.feature_mean_abs, d.feature_std_across_views, d.feature_active_share
        );
        println!(
            "target checker p(stop): {:.4} inside the success region ({} pairs), {:.4} outside ({})",
            d.stop_probability_inside, d.pairs_inside, d.stop_probability_outside, d.pairs_outside
        );
        println!(
            "controller's most likely move is optimal for {:.3} of the pairs outside; \
             averaged over the scene's targets (goal-blind) {:.3}; goal sensitivity {:.3} \
             (mean total variation from the goal-blind distribution; 0: the goal is ignored)",
            d.controller_optimal_share, d.goal_blind_optimal_share, d.goal_sensitivity
        );
        if let Some(r) = rollouts {
            println!(
                "walks without stopping ({} tasks, {} moves): the controller enters the success \
                 region in {:.3} of them (after {:.1} moves on average), a random walk in {:.3}",
                r.episodes,
                neonav_env::episode::MAX_ACTIONS,
                r.reach_rate,
                r.mean_moves_to_reach,
                r.random_walk_reach_rate
            );
            if let Some(auc) = r.stop_auc {
                println!(
                    "target checker on those walks: AUC {auc:.3} ({} steps inside, {} outside; 0.5 is chance)",
                    r.steps_inside, r.steps_outside
                );
            }
        }
    }
    Ok(())
}
