//! `neonav`: one subcommand per job.

mod commands;
mod logging;
mod plot;
mod progress;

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
    /// Evaluate a checkpoint (or the random baseline) on a split's task file.
    Eval(commands::train::EvalArgs),
    /// Probe what a checkpoint has learned: feature spread, target checker, controller.
    Diagnose(commands::train::DiagnoseArgs),
    /// Redraw RUN/curves.png from RUN/metrics.jsonl.
    Curves { run: std::path::PathBuf },
    /// Run one episode of a checkpoint and draw its path on the map.
    Navigate(commands::navigate::NavigateArgs),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    logging::init(cli.log_format);
    let result = match cli.command {
        Command::Scenes(cmd) => commands::scenes::run(cmd),
        Command::Train(args) => commands::train::run_train(args),
        Command::Eval(args) => commands::train::run_eval(args),
        Command::Navigate(args) => commands::navigate::run_navigate(args),
        Command::Diagnose(args) => commands::train::run_diagnose(args),
        Command::Curves { run } => plot::read_metrics(&run.join("metrics.jsonl"))
            .and_then(|m| plot::plot_curves(&m, &run.join("curves.png")))
            .map(|()| println!("wrote {}", run.join("curves.png").display())),
        Command::Bench(cmd) => commands::bench::run(cmd),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
