//! `neonav cluster local`: the whole service on one machine (`neonav_cluster::local`).
//! Prints where each process listens and logs, shows the training's progress, then has the
//! evaluator evaluate the final checkpoint and prints it. Every process is stopped
//! (SIGTERM, then killed) when the command ends, whichever way.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use neonav_cluster::{LocalCluster, LocalSpec};
use neonav_proto::v1::RequestEvaluationRequest;

use crate::commands::device::{DeviceKind, device};
use crate::commands::evaluation::{evaluator_client, print_evaluation, wait_for};
use crate::commands::plumbing::{Auth, answered, runtime, stop_signal};
use crate::commands::recipe::RecipeArgs;
use crate::commands::service::intake_summary;
use crate::progress;

#[derive(Subcommand)]
pub enum ClusterCommand {
    /// Learner, workers and evaluator as local processes; train, then evaluate.
    Local(LocalArgs),
}

#[derive(Args)]
pub struct LocalArgs {
    /// Dataset directory. When it is missing, the default benchmark is generated there
    /// with --train-homes training homes: its 3 test homes and 1,000 test tasks are those of
    /// `scenes generate` with its defaults (data/benchmark), whatever the training homes.
    #[arg(long, default_value = "data/homes64")]
    data: PathBuf,
    /// Training homes of a benchmark generated into --data (an existing one is used as it
    /// is). Eight homes are learnt as eight maps; with 64 the main job's recipe found the
    /// most goals in validation homes after its 2,500 updates (of 32, 64 and 128).
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..))]
    train_homes: u32,
    /// Run directory: checkpoints, the evaluator's store, each process's log.
    #[arg(long, default_value = "runs/cluster")]
    run: PathBuf,
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Training updates (a run directory with checkpoints continues from them). The main
    /// job's recipe lets its rate fall to nothing over 2,500 updates (`--lr-decay-steps`).
    #[arg(long, default_value_t = 2500)]
    steps: u64,
    /// The learner checkpoints every this many updates (default: a quarter of --steps).
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Checkpoints the learner keeps (default 3), for choosing one on validation homes
    /// afterwards (`neonav eval --checkpoint …` on each).
    #[arg(long)]
    keep_checkpoints: Option<usize>,
    /// The learner's replay in MiB (default 512): smaller keeps the steps it trains on
    /// fresher, so the policy that acted lags the trained weights less.
    #[arg(long)]
    replay_mb: Option<usize>,
    /// The learner publishes its weights to the workers every this many updates (default
    /// 5): fewer keeps the policy that acts closer to the one that trains.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    policy_every: Option<u64>,
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Start the learner from this checkpoint's weights (fine-tuning).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// The learner's device: `wgpu` trains on a GPU (or a software Vulkan device) in a
    /// build with `--features wgpu`. Workers and the evaluator act on the CPU.
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
    /// Seconds a learner that runs may leave its status unanswered before the run is given
    /// up: a machine loaded by other work (builds, a second run) can hold its answers for a
    /// while, a frozen learner never answers.
    #[arg(long, default_value_t = neonav_cluster::local::STATUS_PATIENCE.as_secs(),
          value_parser = clap::value_parser!(u64).range(1..))]
    status_patience: u64,
    /// Test tasks in the final evaluation (300: one standard error about 0.027 at SR 0.3).
    #[arg(long, default_value_t = 300)]
    eval_tasks: u32,
    /// Every process requires (and sends) this token.
    #[command(flatten)]
    auth: Auth,
}

pub fn run(cmd: ClusterCommand) -> Result<()> {
    let ClusterCommand::Local(args) = cmd;
    let started = Instant::now();
    // The main job's recipe unless told otherwise: a newcomer's first run should show
    // what neonav learns within minutes (`--recipe recipes/paper.json` gives the
    // paper-faithful model, `--recipe recipes/transfer.json` the shipped model's).
    let recipe = args
        .recipe
        .resolve_over(neonav_model::Recipe::main_job()?)?;
    // Every process loads the frozen encoder from this path, relative to where they run:
    // refused here, before anything starts, rather than in the learner's log.
    if let Some(backbone) = &recipe.backbone {
        neonav_model::backbone::read_meta(Path::new(&backbone.weights)).with_context(|| {
            format!(
                "the recipe's frozen encoder {}: run from the repository root (where \
                 models/encoder is), or pass --backbone DIR or another --recipe",
                backbone.weights
            )
        })?;
    }
    // The learner would fail in its log where the device is not there: refused here instead.
    if args.device != DeviceKind::Cpu {
        device(args.device).context("--device")?;
    }
    if !args.data.join("dataset.json").is_file() {
        println!(
            "generating the default benchmark with {} training homes in {}",
            args.train_homes,
            args.data.display()
        );
    }
    // Caught from here on: a stop signal while the services start is answered once they
    // have (the cluster is dropped, stopping each), never by ending this process at once.
    let rt = runtime()?;
    let stop = stop_signal(&rt)?;
    let acting = recipe.acting();
    let mut cluster = LocalCluster::start(&LocalSpec {
        data: args.data.clone(),
        train_homes: Some(args.train_homes as usize),
        run: args.run.clone(),
        workers: args.workers,
        steps: args.steps,
        checkpoint_every: args.checkpoint_every,
        keep_checkpoints: args.keep_checkpoints,
        replay_mb: args.replay_mb,
        policy_every: args.policy_every,
        recipe,
        init_from: args.init_from.clone(),
        learner_device: (args.device != DeviceKind::Cpu).then(|| args.device.name().into()),
        token: args.auth.token.clone(),
        status_patience: Duration::from_secs(args.status_patience),
    })?;
    for service in cluster.services() {
        match service.url() {
            Some(url) => println!(
                "{:<10} {url}   (log {})",
                service.name(),
                service.log().display()
            ),
            None => println!("{:<10} (log {})", service.name(), service.log().display()),
        }
    }
    // The learner's scalars and the evaluator's results, as TensorBoard event files.
    println!("watch it: tensorboard --logdir {}", args.run.display());
    // A stop signal ends the command like an error would: the cluster is dropped on the
    // way out, which stops every process it started (without this, SIGTERM would end this
    // process at once and leave its learner, workers and evaluator running).
    rt.block_on(async {
        tokio::select! {
            done = train_and_evaluate(&mut cluster, &args, acting) => done,
            () = stop => {
                anyhow::bail!("stopped by a signal; stopping the learner, the workers and the evaluator")
            }
        }
    })?;
    println!(
        "{:.0} s end to end (generating, starting, training and evaluating)",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Trains to the last step, then has the evaluator evaluate the final checkpoint acting as
/// the recipe says (stop threshold, revisit penalty, greedy; the evaluator's defaults
/// where it says nothing).
async fn train_and_evaluate(
    cluster: &mut LocalCluster,
    args: &LocalArgs,
    acting: neonav_model::checkpoint::ActingRecord,
) -> Result<()> {
    let training = Instant::now();
    let bar = progress::bar(args.steps, "train");
    let st = cluster
        .train(|st| {
            bar.set_position(st.step.min(args.steps));
            bar.set_message(format!(
                "loss {:.3}, {:.0} samples/s, {} shards",
                st.loss.get("total").copied().unwrap_or(0.0),
                st.samples_per_s,
                st.shards_accepted
            ));
        })
        .await?;
    bar.finish_and_clear();
    println!(
        "trained {} updates in {:.0} s: {} shards from {} workers, {:.0} samples/s, starved {:.1}%, policy lag {:.1} versions (at most {})",
        st.step,
        training.elapsed().as_secs_f64(),
        st.shards_accepted,
        args.workers,
        st.samples_per_s,
        100.0 * st.starved_fraction,
        st.policy_lag,
        st.policy_lag_max
    );
    println!("steps: {}", intake_summary(&st));
    let mut client = evaluator_client(&cluster.evaluator_url, &args.auth).await?;
    let job = answered(
        "requesting the final evaluation",
        client.request_evaluation(RequestEvaluationRequest {
            checkpoint: "latest".into(),
            split: "test".into(),
            tasks: args.eval_tasks,
            seed: 0,
            // As the trained checkpoint records it: the recipe's, chosen on validation homes.
            greedy: acting.greedy.unwrap_or(false),
            stop_threshold: acting.stop_threshold,
            revisit_penalty: acting.revisit_penalty,
        }),
    )
    .await?;
    let evaluating = Instant::now();
    let e = wait_for(&mut client, &job.job_id).await?;
    print_evaluation(&e);
    println!(
        "evaluated {} test tasks in {:.0} s",
        args.eval_tasks,
        evaluating.elapsed().as_secs_f64()
    );
    Ok(())
}
