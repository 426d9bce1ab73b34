//! `neonav cluster local`: the whole service on one machine, as separate processes on
//! loopback: a learner, N workers and an evaluator. Prints where each listens, shows the
//! training's progress, then has the evaluator evaluate the final checkpoint and prints it.
//! Every process is stopped (SIGTERM, then killed) when the command ends, whichever way.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use neonav_proto::v1::{GetStatusRequest, RequestEvaluationRequest};

use crate::commands::evaluation::{evaluator_client, print_evaluation, wait_for};
use crate::commands::recipe::{RecipeArgs, recipe_file_args};
use crate::commands::service::{Auth, answered, runtime};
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

/// A child process, stopped when dropped.
struct Service {
    name: String,
    child: Child,
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = Command::new("kill")
                .args(["-TERM", &self.child.id().to_string()])
                .status();
            let deadline = Instant::now() + Duration::from_secs(20);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            tracing::warn!(service = %self.name, "did not stop on SIGTERM; killing it");
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts `neonav ARGS`, its log in `log`; with `announces`, waits for its
/// "... listening on ADDR" line and returns ADDR.
fn start(
    name: &str,
    args: &[String],
    log: &Path,
    announces: bool,
    token: Option<&str>,
) -> Result<(Service, Option<String>)> {
    let exe = std::env::current_exe().context("cannot find the neonav binary")?;
    let log_file = File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut child = Command::new(exe)
        .args(args)
        .envs(token.map(|t| ("NEONAV_TOKEN", t)))
        .stdout(if announces {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stderr(log_file)
        .spawn()
        .with_context(|| format!("cannot start the {name}"))?;
    let mut addr = None;
    if announces {
        let stdout = child.stdout.take().context("no stdout")?;
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line)?;
        match line.trim().split_once(" listening on ") {
            Some((_, a)) => addr = Some(a.to_string()),
            None => {
                let _ = child.kill();
                bail!("the {name} did not start; see {}", log.display());
            }
        }
    }
    Ok((
        Service {
            name: name.into(),
            child,
        },
        addr,
    ))
}

fn s(v: impl ToString) -> String {
    v.to_string()
}

pub fn run(cmd: ClusterCommand) -> Result<()> {
    let ClusterCommand::Local(args) = cmd;
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    if !args.data.join("dataset.json").is_file() {
        println!(
            "generating the default benchmark in {}",
            args.data.display()
        );
        let exe = std::env::current_exe()?;
        let status = Command::new(exe)
            .args(["scenes", "generate", "--out"])
            .arg(&args.data)
            .status()?;
        if !status.success() {
            bail!("generating the benchmark failed");
        }
    }
    let logs = args.run.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    // One recipe file for every process, so that the learner and the workers cannot
    // disagree on what is being trained.
    // The shipped model's recipe unless told otherwise: a newcomer's first run should show
    // what neonav learns (`--recipe recipes/paper.json` gives the paper-faithful model).
    let recipe = args
        .recipe
        .resolve_over(neonav_model::Recipe::transfer()?)?;
    let recipe_file = args.run.join("recipe.json");
    recipe.save(&recipe_file)?;
    let data = s(args.data.display());
    let mut learner_args = vec![
        s("learner"),
        s("--listen"),
        s("127.0.0.1:0"),
        s("--data"),
        data.clone(),
        s("--run"),
        s(args.run.join("learner").display()),
        s("--steps"),
        s(args.steps),
        s("--checkpoint-every"),
        s((args.steps / 4).max(1)),
    ];
    learner_args.extend(recipe_file_args(&recipe_file));
    if let Some(dir) = &args.init_from {
        learner_args.extend([s("--init-from"), s(dir.display())]);
    }
    let (mut learner, addr) = start(
        "learner",
        &learner_args,
        &logs.join("learner.log"),
        true,
        args.auth.token.as_deref(),
    )?;
    let learner_url = format!("http://{}", addr.unwrap_or_default());
    println!(
        "learner    {learner_url}   (log {})",
        logs.join("learner.log").display()
    );
    let (evaluator, addr) = start(
        "evaluator",
        &[
            s("evaluator"),
            s("--listen"),
            s("127.0.0.1:0"),
            s("--learner"),
            learner_url.clone(),
            s("--data"),
            data.clone(),
            s("--store"),
            s(args.run.join("evaluator").display()),
        ],
        &logs.join("evaluator.log"),
        true,
        args.auth.token.as_deref(),
    )?;
    let evaluator_url = format!("http://{}", addr.unwrap_or_default());
    println!(
        "evaluator  {evaluator_url}   (log {})",
        logs.join("evaluator.log").display()
    );
    let mut workers = Vec::new();
    for i in 1..=args.workers {
        let log = logs.join(format!("worker-{i}.log"));
        let mut worker_args = vec![
            s("worker"),
            s("--learner"),
            learner_url.clone(),
            s("--data"),
            data.clone(),
            s("--id"),
            format!("local-{i}"),
            s("--seed"),
            s(i),
        ];
        worker_args.extend(recipe_file_args(&recipe_file));
        let (w, _) = start(
            "worker",
            &worker_args,
            &log,
            false,
            args.auth.token.as_deref(),
        )?;
        println!("worker {i}   (log {})", log.display());
        workers.push(w);
    }

    let rt = runtime()?;
    let result = rt.block_on(async {
        let mut learner_client = args.auth.remote(&learner_url)?.learner().await?;
        let bar = progress::bar(args.steps, "train");
        let final_id = neonav_model::checkpoint::dir_name(args.steps);
        loop {
            let st = answered(
                "the learner's status",
                learner_client.get_status(GetStatusRequest {}),
            )
            .await?;
            bar.set_position(st.step.min(args.steps));
            bar.set_message(format!(
                "loss {:.3}, {:.0} samples/s, {} shards",
                st.loss.get("total").copied().unwrap_or(0.0),
                st.samples_per_s,
                st.shards_accepted
            ));
            if st.latest_checkpoint >= final_id {
                break;
            }
            if let Ok(Some(code)) = learner.child.try_wait() {
                bail!(
                    "the learner exited ({code}); see {}",
                    logs.join("learner.log").display()
                );
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        bar.finish_and_clear();
        let st = answered(
            "the learner's status",
            learner_client.get_status(GetStatusRequest {}),
        )
        .await?;
        println!(
            "trained {} updates: {} shards from {} workers, {:.0} samples/s, starved {:.1}%",
            st.step,
            st.shards_accepted,
            args.workers,
            st.samples_per_s,
            100.0 * st.starved_fraction
        );
        let mut client = evaluator_client(&evaluator_url, &args.auth).await?;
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
        anyhow::Ok(())
    });
    drop(workers);
    drop(evaluator);
    drop(learner);
    result
}
