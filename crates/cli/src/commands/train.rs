//! `neonav train` and `neonav eval`: the model on the benchmark, in one process.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use neonav_env::dataset::Dataset;
use neonav_env::episode::EpisodeResult;
use neonav_env::expert::SceneExperts;
use neonav_env::metrics::Summary;
use neonav_env::scene::Scene;
use neonav_env::tasks::Task;
use neonav_model::acting::evaluate::{Acting, evaluate_model_parallel, evaluate_random};
use neonav_model::checkpoint;
use neonav_model::training::run::{TrainOptions, checkpoints_dir, train};
use serde_json::json;

use crate::commands::acting::{ActingArgs, describe};
use crate::commands::device::{DeviceKind, device};
use crate::commands::recipe::RecipeArgs;
use crate::progress;
use crate::results::{EpisodeRow, metrics_table, path_table, write_episodes_csv};

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset directory (from `neonav scenes generate`).
    #[arg(long)]
    data: PathBuf,
    /// Run directory: checkpoints, metrics.jsonl.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Start a new run from this checkpoint's weights (a checkpoint or run directory; an
    /// exported one will do), with fresh optimiser state: fine-tuning. Its network must be
    /// the one the recipe describes. Ignored by a run that already has checkpoints.
    #[arg(long)]
    init_from: Option<PathBuf>,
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
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Roll out with the weights of N updates ago, as the service's workers act with a
    /// snapshot some versions behind the learner: to measure what that policy lag costs.
    #[arg(long, default_value_t = 0)]
    acting_lag: u64,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

/// The checkpoint `--init-from` names, resolved (a run directory gives its newest).
pub fn init_checkpoint(init_from: Option<&Path>) -> Result<Option<PathBuf>> {
    init_from.map(resolve_checkpoint).transpose()
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    let mut opts = TrainOptions::new(args.data.clone(), args.out.clone());
    opts.recipe = args.recipe.resolve()?;
    opts.eval_data = args.eval_data.clone();
    if args.resume && args.init_from.is_some() {
        bail!("--init-from starts a new run; it cannot be combined with --resume");
    }
    opts.init_from = init_checkpoint(args.init_from.as_deref())?;
    opts.steps = args.steps;
    opts.resume = args.resume;
    opts.checkpoint_every = args.checkpoint_every;
    opts.keep_checkpoints = args.keep_checkpoints;
    opts.eval_every = args.eval_every;
    opts.eval_tasks = args.eval_tasks;
    opts.seed = args.seed;
    opts.acting_lag = args.acting_lag;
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
    #[command(flatten)]
    acting: ActingArgs,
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
    let (label, results, acting) = match (&args.checkpoint, &args.variant) {
        (Some(path), _) => evaluate_checkpoint(path, &args, &scenes, &pairs, tasks)?,
        (None, Some(v)) if v == "random" => (
            "random".to_string(),
            evaluate_random(&pairs, tasks, args.seed)?,
            None,
        ),
        (None, Some(v)) => bail!("--variant {v:?}: only `random` runs without a checkpoint"),
        (None, None) => bail!("pass --checkpoint PATH or --variant random"),
    };
    report_evaluation(&args, &label, &results, acting)
}

/// A checkpoint's policy on `tasks`, with a progress bar: its label for the report, every
/// episode, and how it acted (`ActingArgs::resolve`: the flags', else the checkpoint's). The checkpoint must take the split's image size.
fn evaluate_checkpoint(
    path: &Path,
    args: &EvalArgs,
    scenes: &[Scene],
    pairs: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
) -> Result<(String, Vec<EpisodeResult>, Option<Acting>)> {
    let dir = resolve_checkpoint(path)?;
    let dev = device(args.device)?;
    let (model, meta) =
        checkpoint::load_model(&dir, &dev).with_context(|| format!("loading {}", dir.display()))?;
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
    let acting = args.acting.resolve(args.seed, &meta)?;
    let bar = progress::bar(tasks.len() as u64, "episodes");
    let results = evaluate_model_parallel(
        &model,
        &dev,
        meta.network.modality,
        pairs,
        tasks,
        acting,
        |chunk| {
            bar.inc(chunk.len() as u64);
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let label = format!(
        "{} ({}, step {}, {})",
        dir.display(),
        meta.variant,
        meta.step,
        describe(&acting)
    );
    Ok((label, results, Some(acting)))
}

/// The evaluation as JSON or a table, and its episodes as CSV where asked.
fn report_evaluation(
    args: &EvalArgs,
    label: &str,
    results: &[EpisodeResult],
    acting: Option<Acting>,
) -> Result<()> {
    let summary = Summary::of(results);
    if let Some(csv) = &args.csv {
        write_episodes_csv(
            csv,
            results.iter().map(|r| EpisodeRow {
                scene: &r.scene,
                task: r.task,
                success: r.success as u8,
                spl: r.spl,
                collisions: r.collisions,
                actions: r.actions,
                shortest_actions: r.shortest_actions,
            }),
        )?;
    }
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["policy"] = json!(label);
        v["split"] = json!(args.split);
        // As the settings were written (0.85), not as their f32 widens (0.8500000238…).
        let written = |x: f32| (f64::from(x) * 1e6).round() / 1e6;
        v["stop_threshold"] = json!(acting.map(|a| written(a.stop_threshold)));
        v["revisit_penalty"] = json!(acting.map(|a| written(a.revisit_penalty)));
        v["greedy"] = json!(acting.map(|a| a.greedy));
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "{label} on {}: {} episodes",
            args.split, summary.overall.episodes
        );
        let per_scene = summary.per_scene.iter().map(|(s, m)| (s.as_str(), m));
        println!("{}", metrics_table(per_scene, &summary.overall));
        println!("{}", path_table(&summary));
        if let Some(o) = summary.outcomes {
            println!(
                "{} successes, {} wrong stops, {} timeouts; of the failures {} passed through \
                 the goal's success region and {} came within 3 actions of it",
                o.successes,
                o.wrong_stops,
                o.timeouts,
                o.failures_through_goal,
                o.failures_near_goal
            );
        }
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
    let mut agent =
        neonav_model::acting::agent::Agent::new(&model, &dev, meta.network.modality, 0, true)?;
    let d = neonav_model::acting::diagnose::diagnose(&mut agent, &pairs, args.stride)?;
    let rollouts = if args.tasks > 0 {
        let file = dataset.load_tasks(&args.split, &scenes)?;
        let tasks = &file.tasks[..args.tasks.min(file.tasks.len())];
        // The walks act as evaluation does: sampling from the controller's softmax.
        agent.greedy = false;
        Some(neonav_model::acting::diagnose::probe_rollouts(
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
