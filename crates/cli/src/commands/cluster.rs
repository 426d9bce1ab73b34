//! `neonav cluster local`: the whole service on one machine (`neonav_cluster::local`).
//! Prints where each process listens and logs, shows the training's progress, then has the
//! evaluator evaluate the final checkpoint and prints it. Every process is stopped
//! (SIGTERM, then killed) when the command ends, whichever way.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use neonav_cluster::{LocalCluster, LocalSpec};
use neonav_proto::v1::RequestEvaluationRequest;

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
    /// Dataset directory; the default benchmark is generated there when it is missing.
    #[arg(long, default_value = "data/benchmark")]
    data: PathBuf,
    /// Run directory: checkpoints, the evaluator's store, each process's log.
    #[arg(long, default_value = "runs/cluster")]
    run: PathBuf,
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Training updates (a run directory with checkpoints continues from them).
    #[arg(long, default_value_t = 300)]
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
    #[command(flatten)]
    recipe: RecipeArgs,
    /// Start the learner from this checkpoint's weights (fine-tuning).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Test tasks in the final evaluation.
    #[arg(long, default_value_t = 100)]
    eval_tasks: u32,
    /// Every process requires (and sends) this token.
    #[command(flatten)]
    auth: Auth,
}

pub fn run(cmd: ClusterCommand) -> Result<()> {
    let ClusterCommand::Local(args) = cmd;
    // The shipped model's recipe unless told otherwise: a newcomer's first run should show
    // what neonav learns (`--recipe recipes/paper.json` gives the paper-faithful model).
    let recipe = args
        .recipe
        .resolve_over(neonav_model::Recipe::transfer()?)?;
    if !args.data.join("dataset.json").is_file() {
        println!(
            "generating the default benchmark in {}",
            args.data.display()
        );
    }
    // Caught from here on: a stop signal while the services start is answered once they
    // have (the cluster is dropped, stopping each), never by ending this process at once.
    let rt = runtime()?;
    let stop = stop_signal(&rt)?;
    let mut cluster = LocalCluster::start(&LocalSpec {
        data: args.data.clone(),
        run: args.run.clone(),
        workers: args.workers,
        steps: args.steps,
        checkpoint_every: args.checkpoint_every,
        keep_checkpoints: args.keep_checkpoints,
        replay_mb: args.replay_mb,
        recipe,
        init_from: args.init_from.clone(),
        token: args.auth.token.clone(),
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
            done = train_and_evaluate(&mut cluster, &args) => done,
            () = stop => {
                anyhow::bail!("stopped by a signal; stopping the learner, the workers and the evaluator")
            }
        }
    })
}

/// Trains to the last step, then has the evaluator evaluate the final checkpoint.
async fn train_and_evaluate(cluster: &mut LocalCluster, args: &LocalArgs) -> Result<()> {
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
        "trained {} updates: {} shards from {} workers, {:.0} samples/s, starved {:.1}%, policy lag {:.1} versions (at most {})",
        st.step,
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
            greedy: false,
            stop_threshold: None,
        }),
    )
    .await?;
    let e = wait_for(&mut client, &job.job_id).await?;
    print_evaluation(&e);
    Ok(())
}
