//! `neonav evaluator` (the service) and its clients `neonav eval request|list|show`.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use neonav_env::metrics::Metrics;
use neonav_evaluator::{EvaluatorConfig, Follow};
use neonav_proto::auth::Evaluator;
use neonav_proto::v1::{
    Evaluation, GetEvaluationRequest, JobState, ListEvaluationsRequest, RequestEvaluationRequest,
    WatchEvaluationRequest,
};
use tokio_stream::StreamExt;

use crate::commands::acting::describe;
use crate::commands::device::{DeviceKind, device};
use crate::commands::plumbing::{
    Auth, ExampleTokenArgs, MetricsArgs, ServerTlsArgs, answered, runtime, stop_signal,
};
use crate::progress;
use crate::results::{EpisodeRow, metrics_table, write_episodes_csv};

#[derive(Args)]
pub struct EvaluatorArgs {
    /// The learner's URL, where checkpoints come from.
    #[arg(long)]
    learner: String,
    /// Dataset directory with the splits' task files.
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "127.0.0.1:50052")]
    listen: String,
    /// Directory of the results database and downloaded checkpoints.
    #[arg(long)]
    store: PathBuf,
    /// Evaluate every new checkpoint of the learner as it appears.
    #[arg(long)]
    follow: bool,
    #[arg(long, default_value = "test")]
    follow_split: String,
    #[arg(long, default_value_t = 100)]
    follow_tasks: u32,
    /// Seconds between looks at the learner's checkpoints.
    #[arg(long, default_value_t = 10)]
    follow_every: u64,
    /// The stop threshold of follow mode's evaluations, in [0, 1).
    #[arg(long, default_value_t = neonav_model::acting::agent::DEFAULT_STOP_THRESHOLD)]
    follow_stop_threshold: f32,
    /// Seconds a job may keep failing to reach the learner (it tries again, behind the
    /// jobs queued after it) before it fails with the last error.
    #[arg(long, default_value_t = neonav_evaluator::DEFAULT_RETRY_DEADLINE.as_secs())]
    job_retry_deadline_secs: u64,
    #[command(flatten)]
    auth: Auth,
    #[command(flatten)]
    metrics: MetricsArgs,
    #[command(flatten)]
    tls: ServerTlsArgs,
    #[command(flatten)]
    example_token: ExampleTokenArgs,
}

pub fn run_evaluator(args: EvaluatorArgs) -> Result<()> {
    args.example_token.check(
        &neonav_proto::auth::Tokens::single(args.auth.token.clone()),
        &args.listen,
    )?;
    let config = EvaluatorConfig {
        learner: args.learner,
        token: args.auth.token.clone(),
        tls: args.tls.load()?,
        learner_tls_ca: args.auth.ca_pem()?,
        data: args.data,
        store: args.store,
        follow: args.follow.then(|| Follow {
            split: args.follow_split,
            tasks: args.follow_tasks,
            seed: 0,
            every: Duration::from_secs(args.follow_every.max(1)),
            stop_threshold: args.follow_stop_threshold,
        }),
        retry_deadline: Duration::from_secs(args.job_retry_deadline_secs),
    };
    let dev = device(DeviceKind::Cpu)?;
    let rt = runtime()?;
    let stop = stop_signal(&rt)?;
    let result = rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        args.metrics.install()?;
        println!("evaluator listening on {}", listener.local_addr()?);
        std::io::stdout().flush()?;
        neonav_evaluator::serve(config, listener, dev, stop)
            .await
            .context("evaluator")
    });
    // An episode chunk still running is redone after a restart; don't wait for it.
    rt.shutdown_timeout(Duration::from_secs(1));
    result
}

#[derive(Subcommand)]
pub enum RemoteEval {
    /// Ask an evaluator service to evaluate a checkpoint of its learner.
    Request(RequestArgs),
    /// The evaluator's jobs, newest first.
    List {
        #[arg(long)]
        evaluator: String,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        auth: Auth,
    },
    /// One job's results: overall, per scene, and per episode with --csv.
    Show {
        #[arg(long)]
        evaluator: String,
        job: String,
        #[arg(long)]
        json: bool,
        /// Write per-episode rows keyed by (scene, task) to this CSV file.
        #[arg(long)]
        csv: Option<PathBuf>,
        #[command(flatten)]
        auth: Auth,
    },
}

/// What `eval request` asks for.
#[derive(Args)]
pub struct RequestArgs {
    #[arg(long)]
    pub evaluator: String,
    /// A checkpoint id or `latest`.
    #[arg(long, default_value = "latest")]
    pub checkpoint: String,
    #[arg(long, default_value = "test")]
    pub split: String,
    /// The first N tasks of the split's file (0: all).
    #[arg(long, default_value_t = 100)]
    pub tasks: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub greedy: bool,
    /// Stop when the target checker's probability of the goal being reached exceeds
    /// this, in [0, 1) (the evaluator's default: 0.5).
    #[arg(long)]
    pub stop_threshold: Option<f32>,
    /// Lower a move's logit by this for every time the agent took it before from the same
    /// panorama (the evaluator's default: 0, none).
    #[arg(long)]
    pub revisit_penalty: Option<f32>,
    /// Follow the job to its end and print the results.
    #[arg(long)]
    pub wait: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub auth: Auth,
}

pub async fn evaluator_client(url: &str, auth: &Auth) -> Result<Evaluator> {
    Ok(auth.remote(url)?.evaluator().await?)
}

fn state_name(code: i32) -> &'static str {
    match JobState::try_from(code) {
        Ok(JobState::Queued) => "queued",
        Ok(JobState::Running) => "running",
        Ok(JobState::Done) => "done",
        Ok(JobState::Failed) => "failed",
        _ => "unknown",
    }
}

fn status_error(s: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("{}: {}", s.code(), s.message())
}

pub fn evaluation_json(e: &Evaluation, with_rows: bool) -> serde_json::Value {
    let m = |m: Option<neonav_proto::v1::Metrics>| {
        let m = m.unwrap_or_default();
        serde_json::json!({"success": m.success, "spl": m.spl, "collisions": m.collisions, "episodes": m.episodes})
    };
    let mut v = serde_json::json!({
        "job_id": e.job_id, "checkpoint": e.checkpoint, "step": e.step, "variant": e.variant,
        "run_id": e.run_id, "checkpoint_sha256": e.checkpoint_sha256,
        "split": e.split, "tasks": e.tasks, "seed": e.seed, "greedy": e.greedy,
        "stop_threshold": e.stop_threshold, "revisit_penalty": e.revisit_penalty,
        "state": state_name(e.state), "episodes_done": e.episodes_done,
        "episodes_total": e.episodes_total, "error": e.error, "created": e.created,
        "overall": m(e.overall),
        "scenes": e.scenes.iter().map(|s| (s.scene.clone(), m(s.metrics))).collect::<serde_json::Map<_, _>>(),
    });
    if with_rows {
        v["episodes"] = e
            .episodes
            .iter()
            .map(|r| serde_json::json!({"scene": r.scene, "task": r.task_id, "success": r.success, "spl": r.spl, "collisions": r.collisions, "actions": r.actions, "shortest": r.shortest}))
            .collect();
    }
    v
}

/// The wire's metrics as the environment's.
fn metrics_of(m: neonav_proto::v1::Metrics) -> Metrics {
    Metrics {
        episodes: m.episodes as usize,
        success: m.success,
        spl: m.spl,
        collisions: m.collisions,
    }
}

pub fn print_evaluation(e: &Evaluation) {
    let o = e.overall.unwrap_or_default();
    println!(
        "{} {} of {} (step {}, {}), split {}, {}: {} of {} episodes",
        e.job_id,
        state_name(e.state),
        e.checkpoint,
        e.step,
        e.variant,
        e.split,
        describe(
            &neonav_model::acting::evaluate::Acting::new(e.seed, e.greedy)
                .with_stop_threshold(e.stop_threshold)
                .with_revisit_penalty(e.revisit_penalty)
        ),
        e.episodes_done,
        e.episodes_total
    );
    if !e.error.is_empty() {
        println!("error: {}", e.error);
    }
    let per_scene: Vec<(&str, Metrics)> = e
        .scenes
        .iter()
        .map(|s| (s.scene.as_str(), metrics_of(s.metrics.unwrap_or_default())))
        .collect();
    println!(
        "{}",
        metrics_table(per_scene.iter().map(|(s, m)| (*s, m)), &metrics_of(o))
    );
}

/// Follows a job with a progress bar until it ends; returns its results.
pub async fn wait_for(client: &mut Evaluator, job: &str) -> Result<Evaluation> {
    let mut stream = answered(
        "watching the job",
        client.watch_evaluation(WatchEvaluationRequest { job_id: job.into() }),
    )
    .await?;
    let bar = progress::bar(0, "evaluate");
    while let Some(p) = stream.next().await {
        let p = p.map_err(status_error)?;
        bar.set_length(p.episodes_total as u64);
        bar.set_position(p.episodes_done as u64);
        bar.set_message(state_name(p.state));
    }
    bar.finish_and_clear();
    Ok(answered(
        "reading the job's results",
        client.get_evaluation(GetEvaluationRequest { job_id: job.into() }),
    )
    .await?)
}

pub fn run_remote(cmd: RemoteEval) -> Result<()> {
    runtime()?.block_on(async move {
        match cmd {
            RemoteEval::Request(args) => request_remote(args).await,
            RemoteEval::List {
                evaluator,
                json,
                auth,
            } => list_remote(&evaluator, json, &auth).await,
            RemoteEval::Show {
                evaluator,
                job,
                json,
                csv,
                auth,
            } => show_remote(&evaluator, job, json, csv, &auth).await,
        }
    })
}

/// `eval request`: queues the evaluation and, with `--wait`, follows it to the end.
async fn request_remote(args: RequestArgs) -> Result<()> {
    let request = RequestEvaluationRequest {
        checkpoint: args.checkpoint,
        split: args.split,
        tasks: args.tasks,
        seed: args.seed,
        greedy: args.greedy,
        stop_threshold: args.stop_threshold,
        revisit_penalty: args.revisit_penalty,
    };
    let mut client = evaluator_client(&args.evaluator, &args.auth).await?;
    let r = answered(
        "requesting the evaluation",
        client.request_evaluation(request),
    )
    .await?;
    if !args.wait {
        if args.json {
            println!(
                "{}",
                serde_json::json!({"job_id": r.job_id, "checkpoint": r.checkpoint})
            );
        } else {
            println!("{} queued for {}", r.job_id, r.checkpoint);
        }
        return Ok(());
    }
    let e = wait_for(&mut client, &r.job_id).await?;
    if args.json {
        println!("{}", evaluation_json(&e, false));
    } else {
        print_evaluation(&e);
    }
    if e.state == JobState::Failed as i32 {
        bail!("the evaluation failed: {}", e.error);
    }
    Ok(())
}

/// `eval list`: every evaluation the evaluator holds, page by page.
async fn list_remote(evaluator: &str, json: bool, auth: &Auth) -> Result<()> {
    let mut client = evaluator_client(evaluator, auth).await?;
    let mut evaluations = Vec::new();
    let mut page_token = String::new();
    loop {
        let page = answered(
            "listing evaluations",
            client.list_evaluations(ListEvaluationsRequest {
                page_size: 0,
                page_token,
            }),
        )
        .await?;
        evaluations.extend(page.evaluations);
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    for e in evaluations {
        if json {
            println!("{}", evaluation_json(&e, false));
        } else {
            let o = e.overall.unwrap_or_default();
            println!(
                "{}  {:<8} {}  {} {}/{}  success {:.3}  spl {:.3}",
                e.job_id,
                state_name(e.state),
                e.checkpoint,
                e.split,
                e.episodes_done,
                e.episodes_total,
                o.success,
                o.spl
            );
        }
    }
    Ok(())
}

/// `eval show`: one job's results, its episodes to CSV where asked.
async fn show_remote(
    evaluator: &str,
    job: String,
    json: bool,
    csv: Option<PathBuf>,
    auth: &Auth,
) -> Result<()> {
    let mut client = evaluator_client(evaluator, auth).await?;
    let e = answered(
        "reading the job",
        client.get_evaluation(GetEvaluationRequest { job_id: job }),
    )
    .await?;
    if let Some(path) = csv {
        write_episodes_csv(
            &path,
            e.episodes.iter().map(|r| EpisodeRow {
                scene: &r.scene,
                task: r.task_id,
                success: r.success as u8,
                spl: r.spl,
                collisions: r.collisions,
                actions: r.actions,
                shortest_actions: r.shortest,
            }),
        )?;
    }
    if json {
        println!("{}", evaluation_json(&e, true));
    } else {
        print_evaluation(&e);
    }
    Ok(())
}
