//! The evaluator service. Clients request evaluations of the learner's checkpoints
//! (`latest` or an id); each request becomes a job in an embedded SQLite store and is run
//! by the job runner: checkpoint copied from the learner and verified, episodes of the
//! split's task file run in parallel on rayon, results stored chunk by chunk. A restarted
//! evaluator keeps its history and resumes unfinished jobs. In follow mode it evaluates
//! every new checkpoint of the learner as it appears.
//!
//! Pieces: `store` (the database actor), `fetch` (verified checkpoint download), `jobs`
//! (the runner), `service` (the gRPC handlers).

pub mod error;
pub mod fetch;
pub mod jobs;
pub mod service;
pub mod store;

use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_model::acting::agent::{DEFAULT_STOP_THRESHOLD, check_stop_threshold};
use neonav_proto::MAX_MESSAGE_BYTES;
use neonav_proto::v1::ListCheckpointsRequest;
use neonav_proto::v1::evaluator_server::EvaluatorServer;
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::mpsc;

pub use error::{EvaluatorError, Result};
use jobs::{Copies, Runner};
use service::EvaluatorService;
use store::{JobSpec, StoreHandle};

/// Follow mode: evaluate every new checkpoint with these settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Follow {
    pub split: String,
    pub tasks: u32,
    pub seed: u64,
    pub every: Duration,
    /// The target checker's probability above which the agent stops, in [0, 1).
    #[serde(default = "default_stop_threshold")]
    pub stop_threshold: f32,
}

fn default_stop_threshold() -> f32 {
    DEFAULT_STOP_THRESHOLD
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvaluatorConfig {
    pub learner: String,
    /// Bearer token required of clients and sent to the learner.
    pub token: Option<String>,
    /// Serve TLS with this certificate and key (none: plaintext).
    #[serde(skip)]
    pub tls: Option<neonav_proto::auth::ServerTls>,
    /// PEM of the authority that signed the learner's TLS certificate.
    #[serde(skip)]
    pub learner_tls_ca: Option<Vec<u8>>,
    pub data: PathBuf,
    /// Directory of the results database (`results.sqlite`) and downloaded checkpoints.
    pub store: PathBuf,
    pub follow: Option<Follow>,
    /// How long a job may keep meeting transient errors (the learner unreachable) before
    /// it fails with the last one.
    #[serde(default = "default_retry_deadline")]
    pub retry_deadline: Duration,
}

/// `EvaluatorConfig::retry_deadline` unless set: ten minutes, longer than a learner takes
/// to restart.
pub const DEFAULT_RETRY_DEADLINE: Duration = Duration::from_secs(600);

fn default_retry_deadline() -> Duration {
    DEFAULT_RETRY_DEADLINE
}

async fn follow(service: EvaluatorService, follow: Follow) {
    loop {
        let evaluated = service.store.evaluated().await;
        let listed = async {
            let mut c = service.learner.learner().await.ok()?;
            neonav_proto::opened(c.list_checkpoints(ListCheckpointsRequest {}))
                .await
                .ok()?
                .ok()
        }
        .await;
        if let (Ok(evaluated), Some(listed)) = (evaluated, listed) {
            for c in listed.into_inner().checkpoints {
                // By name and hash: another run's checkpoint of the same name is new.
                if c.sha256.is_empty() || evaluated.contains(&(c.id.clone(), c.sha256.clone())) {
                    continue;
                }
                let spec = JobSpec {
                    checkpoint: c.id.clone(),
                    split: follow.split.clone(),
                    tasks: follow.tasks,
                    seed: follow.seed,
                    greedy: false,
                    stop_threshold: follow.stop_threshold,
                    revisit_penalty: neonav_model::acting::agent::DEFAULT_REVISIT_PENALTY,
                    run_id: c.run_id.clone(),
                    checkpoint_sha256: c.sha256.clone(),
                };
                match service.submit(spec).await {
                    Ok(job) => {
                        tracing::info!(job = %job.id, checkpoint = %c.id, "following: evaluation queued")
                    }
                    Err(status) => tracing::warn!(%status, "following: cannot queue"),
                }
            }
        }
        tokio::time::sleep(follow.every).await;
    }
}

/// Serves the evaluator on `listener` until `shutdown` resolves. Episodes run on `device`
/// (an inference device).
pub async fn serve(
    config: EvaluatorConfig,
    listener: TcpListener,
    device: Device,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<()> {
    if let Some(f) = &config.follow {
        check_stop_threshold(f.stop_threshold)
            .map_err(|e| EvaluatorError::Config(format!("follow mode's stop threshold: {e}")))?;
    }
    let dataset = Dataset::open(&config.data)?;
    // Only the task counts, to check requests: reading the task files is enough (a job
    // loads its split's scenes and validates the tasks against them when it runs).
    let splits: BTreeMap<String, usize> = dataset
        .meta
        .task_files
        .iter()
        .map(|(split, file)| {
            let tasks: neonav_env::tasks::TaskFile =
                neonav_env::io::read_json(&dataset.root.join(file))?;
            Ok((split.clone(), tasks.tasks.len()))
        })
        .collect::<Result<_>>()?;
    let store = StoreHandle::open(&config.store.join("results.sqlite"))?;
    let (queue, queue_rx) = mpsc::channel(4096);
    let unfinished = store.unfinished().await?;
    let learner = neonav_proto::Remote::new(config.learner.clone(), config.token.clone())
        .with_tls_ca(config.learner_tls_ca.clone());
    let copies = Arc::new(Copies::new(
        learner.clone(),
        config.store.join("checkpoints"),
    ));
    let runner = Runner {
        store: store.clone(),
        copies: copies.clone(),
        data: config.data.clone(),
        device,
        retry_deadline: config.retry_deadline,
        requeue: queue.clone(),
        // A new event file per start, beside the store.
        events: neonav_proto::tensorboard::EventWriter::create_or_warn(
            &config.store.join("tensorboard"),
        )
        .map(|w| Arc::new(std::sync::Mutex::new(w))),
    };
    tokio::spawn(runner.run(queue_rx));
    // Queued from a task of its own, with the runner already taking jobs: any number of
    // unfinished jobs fits through the bounded queue, and serving starts at once.
    let resume = queue.clone();
    tokio::spawn(async move {
        for job in unfinished {
            tracing::info!(job = %job.id, "resuming an unfinished evaluation");
            if resume.send(job.id).await.is_err() {
                break;
            }
        }
    });
    let service = EvaluatorService {
        store,
        queue,
        learner,
        splits,
        copies,
    };
    if let Some(f) = config.follow.clone() {
        tokio::spawn(follow(service.clone(), f));
    }
    neonav_proto::serving::serve(
        EvaluatorServer::new(service)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES),
        config.tls.as_ref(),
        neonav_proto::auth::Tokens::single(config.token.clone()),
        listener,
        shutdown,
    )
    .await
    .map_err(|e| EvaluatorError::Serve {
        addr: e.addr,
        reason: e.reason,
    })
}
