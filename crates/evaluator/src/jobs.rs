//! The job runner: takes job ids from a queue, copies the job's checkpoint from the learner
//! (verified), loads the split and runs the episodes still missing, in parallel on rayon,
//! storing each finished chunk. A job interrupted by a restart resumes from what the store
//! holds. A job that meets a transient error (the learner unreachable, restarting or slow)
//! is tried again with backoff; only a permanent cause (a damaged or missing checkpoint, a
//! split that does not fit) fails it. Copies of checkpoints are kept to `KEEP_COPIES`.

use std::collections::BTreeSet;
use std::path::PathBuf;

use burn::module::Module;
use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::scene::Scene;
use neonav_model::acting::evaluate::{Acting, evaluate_model_parallel};
use neonav_model::checkpoint;
use tokio::sync::mpsc;

use crate::error::{EvaluatorError, Result};
use crate::fetch::download_checkpoint;
use crate::store::{Row, State, StoreHandle};

/// Downloaded checkpoint copies kept after a job; older ones are deleted.
pub const KEEP_COPIES: usize = 4;

/// Waits between tries of a job that met a transient error.
const RETRY_FIRST: std::time::Duration = std::time::Duration::from_secs(1);
const RETRY_MAX: std::time::Duration = std::time::Duration::from_secs(60);

pub struct Runner {
    pub store: StoreHandle,
    pub learner: neonav_proto::Remote,
    pub data: PathBuf,
    /// Where downloaded checkpoints are kept.
    pub checkpoints: PathBuf,
    pub device: Device,
}

impl Runner {
    pub async fn run(self, mut queue: mpsc::Receiver<String>) {
        while let Some(id) = queue.recv().await {
            let span = tracing::info_span!("job", job = %id);
            let _guard = span.enter();
            tracing::info!("evaluation started");
            let mut wait = RETRY_FIRST;
            let outcome = loop {
                match self.run_job(&id).await {
                    Err(e) if e.is_transient() => {
                        metrics::counter!("neonav_evaluator_retries_total").increment(1);
                        tracing::warn!(error = %e, retry_in_s = wait.as_secs(), "evaluation interrupted; trying again");
                        tokio::time::sleep(wait).await;
                        wait = (wait * 2).min(RETRY_MAX);
                    }
                    outcome => break outcome,
                }
            };
            self.prune_copies();
            match outcome {
                Ok(()) => {
                    metrics::counter!("neonav_evaluator_jobs_total", "outcome" => "done")
                        .increment(1);
                    tracing::info!("evaluation done")
                }
                Err(e) => {
                    metrics::counter!("neonav_evaluator_jobs_total", "outcome" => "failed")
                        .increment(1);
                    tracing::error!(error = %e, "evaluation failed");
                    if let Err(e) = self.store.finish(&id, State::Failed, &e.to_string()).await {
                        tracing::error!(error = %e, "cannot record the failure");
                    }
                }
            }
        }
    }

    /// Deletes all but the newest `KEEP_COPIES` downloaded checkpoints (by step; jobs run
    /// one at a time, so none is in use between them). Failing to is only logged.
    fn prune_copies(&self) {
        if let Err(e) = checkpoint::prune(&self.checkpoints, KEEP_COPIES) {
            tracing::warn!(error = %e, "cannot prune the downloaded checkpoints");
        }
    }

    async fn run_job(&self, id: &str) -> Result<()> {
        let Some(job) = self.store.job(id).await? else {
            return Err(EvaluatorError::Config(format!("no job {id}")));
        };
        if job.state.finished() {
            return Ok(());
        }
        let dir =
            download_checkpoint(&self.learner, &job.spec.checkpoint, &self.checkpoints).await?;
        let (store, data, device, id) = (
            self.store.clone(),
            self.data.clone(),
            self.device.clone(),
            id.to_string(),
        );
        tokio::task::spawn_blocking(move || -> Result<()> {
            let (model, meta) = checkpoint::load_model(&dir, &device)?;
            let model = model.valid();
            let dataset = Dataset::open(&data)?;
            let scenes: Vec<Scene> = dataset.load_split(&job.spec.split)?;
            let experts: Vec<SceneExperts> = dataset.experts(&scenes);
            let file = dataset.load_tasks(&job.spec.split, &scenes)?;
            let count = match job.spec.tasks {
                0 => file.tasks.len(),
                n => (n as usize).min(file.tasks.len()),
            };
            let tasks = &file.tasks[..count];
            let (_, done_rows) = store
                .get_blocking(&id)?
                .ok_or(EvaluatorError::Stopped("results store"))?;
            let done: BTreeSet<(String, u32)> =
                done_rows.into_iter().map(|r| (r.scene, r.task)).collect();
            let remaining: Vec<_> = tasks
                .iter()
                .filter(|t| !done.contains(&(t.scene.clone(), t.id)))
                .cloned()
                .collect();
            if !done.is_empty() {
                tracing::info!(done = done.len(), remaining = remaining.len(), "resuming");
            }
            let handle = tokio::runtime::Handle::current();
            handle.block_on(store.started(&id, meta.step, &meta.variant, count as u32))?;
            let pairs: Vec<(&Scene, &SceneExperts)> = scenes.iter().zip(&experts).collect();
            evaluate_model_parallel(
                &model,
                &device,
                meta.network.modality,
                &pairs,
                &remaining,
                Acting::new(job.spec.seed, job.spec.greedy)
                    .with_stop_threshold(job.spec.stop_threshold),
                |results| {
                    metrics::counter!("neonav_evaluator_episodes_total")
                        .increment(results.len() as u64);
                    store
                        .add_rows_blocking(&id, results.iter().map(Row::from).collect())
                        .map_err(|e| neonav_model::ModelError::Data(e.to_string()))
                },
            )?;
            handle.block_on(store.finish(&id, State::Done, ""))?;
            Ok(())
        })
        .await
        .map_err(|_| EvaluatorError::Stopped("episode thread"))?
    }
}
