//! The distributed service from the command line: `neonav learner`, `neonav worker`,
//! `neonav status` and `neonav checkpoint list|download`.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use neonav_learner::LearnerConfig;
use neonav_proto::v1::{GetStatusRequest, ListCheckpointsRequest};
use neonav_worker::WorkerConfig;

use crate::commands::device::{DeviceKind, device};
use crate::commands::plumbing::{
    Auth, ExampleTokenArgs, MetricsArgs, ServerTlsArgs, answered, runtime, stop_signal,
};
use crate::commands::recipe::{RecipeArgs, WorkerRecipeArgs};
use crate::commands::train::init_checkpoint;

#[derive(Args)]
pub struct LearnerArgs {
    /// Address to serve on, e.g. 0.0.0.0:50051 (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: String,
    /// Dataset directory (its images' size must fit the preset).
    #[arg(long)]
    data: PathBuf,
    /// Run directory: checkpoints. A learner restarted on it continues from its newest
    /// valid checkpoint.
    #[arg(long)]
    run: PathBuf,
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Start a new run from this checkpoint's weights (a checkpoint or run directory), with
    /// fresh optimiser state. Ignored by a run that already has checkpoints.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Stop training after this many updates in total (the learner keeps serving).
    #[arg(long)]
    steps: Option<u64>,
    /// Checkpoint every N updates (0: only on the timer and at shutdown).
    #[arg(long, default_value_t = 0)]
    checkpoint_every: u64,
    /// Checkpoint at least this often, in seconds.
    #[arg(long, default_value_t = 120)]
    checkpoint_secs: u64,
    #[arg(long, default_value_t = 3)]
    keep_checkpoints: usize,
    /// Publish a policy snapshot every N updates.
    #[arg(long, default_value_t = 5)]
    policy_every: u64,
    /// Memory cap of the replay, MiB.
    #[arg(long, default_value_t = 512)]
    replay_mb: usize,
    /// Steps drawn for training per step received, at most.
    #[arg(long, default_value_t = 4.0)]
    max_reuse: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
    #[command(flatten)]
    auth: Auth,
    #[command(flatten)]
    roles: RoleTokens,
    #[command(flatten)]
    metrics: MetricsArgs,
    #[command(flatten)]
    tls: ServerTlsArgs,
    #[command(flatten)]
    example_token: ExampleTokenArgs,
}

/// Tokens of one role each, beside `--token` (which may call everything).
#[derive(Args, Clone, Debug, Default)]
pub struct RoleTokens {
    /// A token that may only push shards and read the policy (give it to workers).
    #[arg(long, env = "NEONAV_WORKER_TOKEN", hide_env_values = true)]
    worker_token: Option<String>,
    /// A token that may only read status and checkpoints (give it to evaluators and users).
    #[arg(long, env = "NEONAV_CLIENT_TOKEN", hide_env_values = true)]
    client_token: Option<String>,
}

pub fn run_learner(args: LearnerArgs) -> Result<()> {
    let mut config = LearnerConfig::new(args.data, args.run);
    config.recipe = args.recipe.resolve()?;
    config.init_from = init_checkpoint(args.init_from.as_deref())?;
    config.trainer.max_steps = args.steps;
    config.trainer.checkpoint_every = args.checkpoint_every;
    config.trainer.checkpoint_interval = Duration::from_secs(args.checkpoint_secs.max(1));
    config.trainer.keep_checkpoints = args.keep_checkpoints;
    config.trainer.policy_every = args.policy_every;
    config.replay.capacity_bytes = args.replay_mb << 20;
    config.replay.max_reuse = args.max_reuse;
    config.seed = args.seed;
    config.token = args.auth.token.clone();
    config.worker_token = args.roles.worker_token.clone();
    config.client_token = args.roles.client_token.clone();
    args.example_token.check(&config.tokens(), &args.listen)?;
    config.tls = args.tls.load()?;
    if !args.max_reuse.is_finite() || args.max_reuse <= 0.0 {
        bail!("--max-reuse must be positive");
    }
    let dev = device(args.device)?.autodiff();
    let rt = runtime()?;
    let stop = stop_signal(&rt)?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let addr = listener.local_addr()?;
        args.metrics.install()?;
        // One line on stdout that scripts (and `cluster local`) wait for.
        println!("learner listening on {addr}");
        std::io::stdout().flush()?;
        neonav_learner::serve(config, listener, dev, stop)
            .await
            .context("learner")
    })
}

#[derive(Args)]
pub struct WorkerArgs {
    /// The learner's URL, e.g. http://127.0.0.1:50051.
    #[arg(long)]
    learner: String,
    /// Dataset directory; rollouts use its train split.
    #[arg(long)]
    data: PathBuf,
    /// This worker's name, unique in the cluster (letters, digits, '.', '_', '-').
    #[arg(long)]
    id: String,
    /// Rollout threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    recipe: WorkerRecipeArgs,
    /// Unacked shards in flight, at most.
    #[arg(long, default_value_t = 32)]
    window: usize,
    /// Stop after this many shards.
    #[arg(long)]
    max_shards: Option<u64>,
    /// After SIGTERM or Ctrl-C, seconds to go on delivering unacked shards before exiting
    /// with an error that says how many were lost.
    #[arg(long, default_value_t = 30)]
    drain_deadline_secs: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    auth: Auth,
}

pub fn run_worker(args: WorkerArgs) -> Result<()> {
    let mut config = WorkerConfig::new(args.learner, args.data, args.id);
    config.threads = args.threads;
    config.rollout = args.recipe.resolve()?.rollout;
    config.uplink.window = args.window;
    config.max_shards = args.max_shards;
    config.drain_deadline = std::time::Duration::from_secs(args.drain_deadline_secs);
    config.seed = args.seed;
    config.token = args.auth.token.clone();
    config.tls_ca = args.auth.ca_pem()?;
    let dev = device(DeviceKind::Cpu)?;
    let rt = runtime()?;
    let stop = stop_signal(&rt)?;
    let counters = rt
        .block_on(neonav_worker::run(config, dev, stop))
        .context("worker")?;
    println!("{}", serde_json::to_string(&counters)?);
    Ok(())
}

#[derive(Args)]
pub struct StatusArgs {
    #[arg(long)]
    learner: String,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    auth: Auth,
}

pub fn run_status(args: StatusArgs) -> Result<()> {
    runtime()?.block_on(async move {
        let mut client = args.auth.remote(&args.learner)?.learner().await?;
        let s = answered(
            "the learner's status",
            client.get_status(GetStatusRequest {}),
        )
        .await?;
        if args.json {
            let loss: serde_json::Map<String, serde_json::Value> = s
                .loss
                .iter()
                .map(|(k, v)| (k.clone(), (*v).into()))
                .collect();
            println!(
                "{}",
                serde_json::json!({
                    "step": s.step, "samples_per_s": s.samples_per_s,
                    "shards_accepted": s.shards_accepted, "shards_rejected": s.shards_rejected,
                    "shards_duplicate": s.shards_duplicate, "steps_received": s.steps_received,
                    "replay_steps": s.replay_steps, "replay_bytes": s.replay_bytes,
                    "replay_capacity_bytes": s.replay_capacity_bytes,
                    "policy_version": s.policy_version, "starved_fraction": s.starved_fraction,
                    "latest_checkpoint": s.latest_checkpoint, "variant": s.variant,
                    "preset": s.preset, "loss": loss,
                    "policy_lag": s.policy_lag, "policy_lag_max": s.policy_lag_max,
                    "steps_trained": s.steps_trained, "ingest_holds": s.ingest_holds,
                    "ingest_held_s": s.ingest_held_s, "shards_restored": s.shards_restored,
                })
            );
        } else {
            println!(
                "step {} ({} / {}), {:.1} samples/s, starved {:.1}%",
                s.step,
                s.preset,
                s.variant,
                s.samples_per_s,
                100.0 * s.starved_fraction
            );
            println!(
                "shards: {} accepted, {} rejected, {} duplicate",
                s.shards_accepted, s.shards_rejected, s.shards_duplicate
            );
            println!("steps: {}", intake_summary(&s));
            println!(
                "replay: {} steps, {:.1} of {:.0} MiB ({} shards restored at start)",
                s.replay_steps,
                s.replay_bytes as f64 / 1048576.0,
                s.replay_capacity_bytes as f64 / 1048576.0,
                s.shards_restored
            );
            println!(
                "policy version {}, lag {:.1} versions (at most {}), latest checkpoint {}",
                s.policy_version,
                s.policy_lag,
                s.policy_lag_max,
                if s.latest_checkpoint.is_empty() {
                    "none"
                } else {
                    &s.latest_checkpoint
                }
            );
            let mut terms: Vec<_> = s.loss.iter().collect();
            terms.sort_by(|a, b| a.0.cmp(b.0));
            println!(
                "loss: {}",
                terms
                    .iter()
                    .map(|(k, v)| format!("{k} {v:.4}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(())
    })
}

#[derive(Subcommand)]
pub enum CheckpointCommand {
    /// The learner's checkpoints, oldest first.
    List {
        #[arg(long)]
        learner: String,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        auth: Auth,
    },
    /// Copy a checkpoint from the learner, verifying every file's sha256.
    Download {
        #[arg(long)]
        learner: String,
        /// A checkpoint id from `list`, or `latest`.
        #[arg(long, default_value = "latest")]
        id: String,
        /// The checkpoint is written to OUT/<id>/.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        auth: Auth,
    },
    /// Write a local checkpoint's weights, verified, as a checkpoint of its own without
    /// optimiser state (a third of the size): for evaluation, policies and fine-tuning
    /// (`train --init-from`), not for resuming.
    Export {
        /// A checkpoint directory, or a run directory (its newest valid checkpoint).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The directory to create (refused if it exists).
        #[arg(long)]
        out: PathBuf,
        /// Record this stop threshold in the export (chosen on validation homes:
        /// `neonav eval --stop-threshold` on each candidate); `eval` and `navigate` then act
        /// with it. Default: the source's.
        #[arg(long)]
        stop_threshold: Option<f32>,
        /// Record this revisit penalty in the export (chosen on validation homes like the
        /// threshold: `neonav eval --revisit-penalty`); 0 turns it off. Default: the
        /// source's.
        #[arg(long)]
        revisit_penalty: Option<f32>,
        /// Record whether the agent takes the most likely move (`true`) or samples
        /// (`false`), chosen on validation homes (`neonav eval --greedy`). Default: the
        /// source's.
        #[arg(long)]
        greedy: Option<bool>,
    },
    /// Write the mean of several local checkpoints' weights (one run's, same network) as a
    /// checkpoint of its own without optimiser state: a candidate to evaluate like any
    /// other. Float weights are averaged; the meta is the last checkpoint's, with the
    /// sources listed.
    Average {
        /// Checkpoint directories, two or more (repeat the flag).
        #[arg(long = "checkpoint", required = true, num_args = 1)]
        checkpoints: Vec<PathBuf>,
        /// The directory to create (refused if it exists).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run_checkpoint(cmd: CheckpointCommand) -> Result<()> {
    match &cmd {
        CheckpointCommand::Export {
            checkpoint,
            out,
            stop_threshold,
            revisit_penalty,
            greedy,
        } => {
            let src = crate::commands::train::resolve_checkpoint(checkpoint)?;
            let acting = neonav_model::checkpoint::ActingRecord {
                stop_threshold: *stop_threshold,
                revisit_penalty: *revisit_penalty,
                greedy: *greedy,
            };
            let dir = neonav_model::checkpoint::export_weights(&src, out, acting)
                .with_context(|| format!("exporting {}", src.display()))?;
            println!("{}", dir.display());
            return Ok(());
        }
        CheckpointCommand::Average { checkpoints, out } => {
            let device = burn::tensor::Device::flex();
            let dir = neonav_model::averaging::average_weights(checkpoints, out, &device)
                .with_context(|| format!("averaging {} checkpoints", checkpoints.len()))?;
            println!("{}", dir.display());
            return Ok(());
        }
        _ => {}
    }
    runtime()?.block_on(async move {
        match cmd {
            CheckpointCommand::Export { .. } | CheckpointCommand::Average { .. } => {
                unreachable!("handled above")
            }
            CheckpointCommand::List {
                learner,
                json,
                auth,
            } => {
                let mut client = auth.remote(&learner)?.learner().await?;
                let list = answered(
                    "listing checkpoints",
                    client.list_checkpoints(ListCheckpointsRequest {}),
                )
                .await?;
                for c in list.checkpoints {
                    let bytes: u64 = c.files.iter().map(|f| f.bytes).sum();
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({"id": c.id, "step": c.step, "variant": c.variant, "preset": c.preset, "bytes": bytes})
                        );
                    } else {
                        println!("{}  step {}  {} / {}  {:.1} MiB", c.id, c.step, c.preset, c.variant, bytes as f64 / 1048576.0);
                    }
                }
                Ok(())
            }
            CheckpointCommand::Download {
                learner,
                id,
                out,
                auth,
            } => {
                let remote = auth.remote(&learner)?;
                let dir = neonav_evaluator::fetch::download_checkpoint(&remote, &id, &out).await?;
                println!("{}", dir.display());
                Ok(())
            }
        }
    })
}

/// Steps received against steps trained, and how long the rate limiter held intake: what
/// the workers made against what the learner used.
pub fn intake_summary(s: &neonav_proto::v1::LearnerStatus) -> String {
    let per_trained = if s.steps_trained == 0 {
        "none trained yet".to_string()
    } else {
        format!(
            "{:.2} received per step trained",
            s.steps_received as f64 / s.steps_trained as f64
        )
    };
    format!(
        "{} received, {} trained ({per_trained}); intake held {} times, {:.1} s in all",
        s.steps_received, s.steps_trained, s.ingest_holds, s.ingest_held_s
    )
}
