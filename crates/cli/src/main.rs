//! `neonav`: one subcommand per job.

mod allocator;
mod commands;
mod logging;
mod plot;
mod progress;
mod results;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "neonav",
    version,
    about = "Target-driven visual navigation: environments, training and evaluation"
)]
struct Cli {
    /// Log format on stderr.
    #[arg(long, global = true, value_enum, default_value_t = logging::LogFormat::Text)]
    log_format: logging::LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate, inspect, draw and import scenes.
    #[command(subcommand)]
    Scenes(commands::scenes::ScenesCommand),
    /// Train the navigation model on a benchmark (one process).
    Train(commands::train::TrainArgs),
    /// Evaluate a checkpoint (or the random baseline) on a split's task file, here; or, with
    /// `request`, `list` and `show`, through an evaluator service.
    Eval(EvalCommand),
    /// Pre-train a learned encoder's CNN, to be frozen as a recipe's backbone.
    #[command(subcommand)]
    Encoder(commands::encoder::EncoderCommand),
    /// Probe what a checkpoint has learned: feature spread, target checker, controller.
    Diagnose(commands::train::DiagnoseArgs),
    /// Redraw RUN/curves.png from RUN/metrics.jsonl.
    Curves { run: std::path::PathBuf },
    /// Draw the collision curves (share of running episodes colliding at step t) of
    /// evaluation summaries from `eval --json` in one PNG, and print their averages.
    CollisionCurves(commands::collisions::CollisionCurveArgs),
    /// Run one episode of a checkpoint and draw its path on the map.
    Navigate(commands::navigate::NavigateArgs),
    /// Serve the learner: shard ingest, training, policy snapshots, checkpoints (gRPC).
    Learner(commands::service::LearnerArgs),
    /// Run an environment worker that streams trajectory shards to a learner.
    Worker(commands::service::WorkerArgs),
    /// Serve evaluations of the learner's checkpoints (gRPC), results kept in SQLite.
    Evaluator(commands::evaluation::EvaluatorArgs),
    /// The whole service on this machine: learner, workers and evaluator processes.
    #[command(subcommand)]
    Cluster(commands::cluster::ClusterCommand),
    /// A learner's training status.
    Status(commands::service::StatusArgs),
    /// List or download a learner's checkpoints.
    #[command(subcommand)]
    Checkpoint(commands::service::CheckpointCommand),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
    /// Print the training recipe that a recipe file and flags resolve to, as JSON (what
    /// `--recipe` reads), or refuse it with the reason.
    Recipe(commands::recipe::RecipeArgs),
    /// Check that a command line parses, without running it: `neonav check-args -- worker
    /// --learner …`. Deployment checks run every container's arguments through it.
    #[command(hide = true)]
    CheckArgs {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

/// Parses `args` as a `neonav` command line; the error is clap's own message.
fn check_args(args: &[String]) -> anyhow::Result<()> {
    let line = std::iter::once("neonav".to_string()).chain(args.iter().cloned());
    match Cli::try_parse_from(line) {
        Ok(_) => {
            println!("ok: neonav {}", args.join(" "));
            Ok(())
        }
        Err(e) => anyhow::bail!("neonav {}: {}", args.join(" "), e.render()),
    }
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct EvalCommand {
    #[command(subcommand)]
    remote: Option<commands::evaluation::RemoteEval>,
    #[command(flatten)]
    local: commands::train::EvalArgs,
}

/// Large blocks of the async runtime's workers from mimalloc, the rest from glibc
/// (`allocator.rs` says why).
#[global_allocator]
static ALLOCATOR: allocator::RoutedAllocator = allocator::RoutedAllocator;

fn main() -> std::process::ExitCode {
    allocator::keep_freed_memory();
    let cli = Cli::parse();
    logging::init(cli.log_format);
    let result = match cli.command {
        Command::Scenes(cmd) => commands::scenes::run(cmd),
        Command::Train(args) => commands::train::run_train(args),
        Command::Eval(EvalCommand {
            remote: Some(cmd), ..
        }) => commands::evaluation::run_remote(cmd),
        Command::Eval(EvalCommand { local, .. }) => commands::train::run_eval(local),
        Command::Navigate(args) => commands::navigate::run_navigate(args),
        Command::Encoder(cmd) => commands::encoder::run(cmd),
        Command::Diagnose(args) => commands::train::run_diagnose(args),
        Command::Curves { run } => plot::read_metrics(&run.join("metrics.jsonl"))
            .and_then(|m| plot::plot_curves(&m, &run.join("curves.png")))
            .map(|()| println!("wrote {}", run.join("curves.png").display())),
        Command::CollisionCurves(args) => commands::collisions::run(args),
        Command::Bench(cmd) => commands::bench::run(cmd),
        Command::Learner(args) => commands::service::run_learner(args),
        Command::Worker(args) => commands::service::run_worker(args),
        Command::Status(args) => commands::service::run_status(args),
        Command::Cluster(cmd) => commands::cluster::run(cmd),
        Command::Evaluator(args) => commands::evaluation::run_evaluator(args),
        Command::Checkpoint(cmd) => commands::service::run_checkpoint(cmd),
        Command::Recipe(args) => commands::recipe::print(&args),
        Command::CheckArgs { args } => check_args(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
