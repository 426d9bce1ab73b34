//! The job runner: takes job ids from a queue, loads the job's checkpoint copy (made when
//! the job was accepted, or now), loads the split and runs the episodes still missing, in
//! parallel on rayon, storing each finished chunk. A job interrupted by a restart resumes
//! from what the store holds.
//!
//! A job that meets a transient error (the learner unreachable, restarting or slow) goes
//! back to the end of the queue after a backoff, so one job waiting on the learner never
//! holds the jobs behind it; past its retry deadline it fails with the last error. Only a
//! permanent cause (a damaged or missing checkpoint, one replaced by other weights, a split
//! that does not fit) fails it at once.
//!
//! Copies (`Copies`) are kept under their meta.json's SHA-256 and pinned while a job that
//! names them is unfinished; of the others the newest `KEEP_COPIES` stay.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use burn::module::Module;
use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::scene::Scene;
use neonav_model::acting::evaluate::{Acting, evaluate_model_parallel};
use neonav_model::checkpoint;
use tokio::sync::{Semaphore, mpsc};
use tokio::time::Instant;
use tracing::Instrument;

use crate::error::{EvaluatorError, Result};
use crate::fetch::{copy_for_job, describe};
use crate::store::{Job, Row, State, StoreHandle};

/// Copies of checkpoints no unfinished job needs, kept after a job; older ones are deleted.
pub const KEEP_COPIES: usize = 4;

/// Waits between tries of a job that met a transient error.
const RETRY_FIRST: Duration = Duration::from_secs(1);
const RETRY_MAX: Duration = Duration::from_secs(60);

/// Checkpoint copies made at once when jobs are accepted.
const PINS_AT_ONCE: usize = 2;

/// The jobs' checkpoint copies, under `dir/<sha256 of meta.json>/`.
pub struct Copies {
    pub learner: neonav_proto::Remote,
    pub dir: PathBuf,
    pins: Semaphore,
    /// One lock per checkpoint hash: the pin made at acceptance and the job's own turn
    /// never download one checkpoint twice at once; the second finds the first's copy.
    making: Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>,
}

impl Copies {
    pub fn new(learner: neonav_proto::Remote, dir: PathBuf) -> Self {
        Self {
            learner,
            dir,
            pins: Semaphore::new(PINS_AT_ONCE),
            making: Mutex::default(),
        }
    }

    /// The copy of `job`'s checkpoint: the one kept if it verifies against the hash the
    /// job recorded, else downloaded (and checked against it). A job stored before hashes
    /// were kept takes the hash the learner gives now.
    pub async fn copy(&self, job: &Job) -> Result<PathBuf> {
        let sha256 = if job.spec.checkpoint_sha256.is_empty() {
            describe(&self.learner, &job.spec.checkpoint).await?.sha256
        } else {
            job.spec.checkpoint_sha256.clone()
        };
        let lock = self
            .making
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(sha256.clone())
            .or_default()
            .clone();
        let copied = {
            let _making = lock.lock().await;
            copy_for_job(&self.learner, &job.spec.checkpoint, &sha256, &self.dir).await
        };
        // The lock leaves the table once nobody else holds it.
        let mut making = self.making.lock().unwrap_or_else(|p| p.into_inner());
        if Arc::strong_count(&lock) == 2 {
            making.remove(&sha256);
        }
        copied
    }

    /// Makes `job`'s copy in the background, a few at a time: a queued job then no longer
    /// depends on the learner keeping its checkpoint. Failing is only logged; the runner
    /// tries again when the job's turn comes.
    pub fn pin_in_background(self: &Arc<Self>, job: &Job) {
        let (copies, job) = (self.clone(), job.clone());
        let span = tracing::info_span!("pin", job = %job.id, checkpoint = %job.spec.checkpoint);
        tokio::spawn(
            async move {
                let Ok(_permit) = copies.pins.acquire().await else {
                    return;
                };
                match copies.copy(&job).await {
                    Ok(dir) => tracing::debug!(copy = %dir.display(), "checkpoint pinned"),
                    Err(e) => tracing::warn!(error = %e, "cannot copy the checkpoint yet"),
                }
            }
            .instrument(span),
        );
    }

    /// Deletes copies no job in `pinned` (meta.json hashes) needs, all but the newest
    /// `KEEP_COPIES` of them; copies of the layout before hashes (`step-N`) count alike.
    /// Failing to is only logged.
    pub fn prune(&self, pinned: &BTreeSet<String>) {
        if let Err(e) = prune_copies(&self.dir, pinned, KEEP_COPIES) {
            tracing::warn!(error = %e, "cannot prune the checkpoint copies");
        }
    }
}

fn prune_copies(dir: &Path, pinned: &BTreeSet<String>, keep: usize) -> std::io::Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    let mut unpinned = Vec::new();
    for entry in entries {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let modified = entry.metadata()?.modified()?;
        // Hidden names are downloads in progress, or cut off: those a day old are left
        // over. (`checkpoint::prune` is for the learner's layout; copies are named by hash.)
        if name.starts_with('.') {
            let age = modified.elapsed().unwrap_or_default();
            if name.ends_with(".download") && age > Duration::from_secs(24 * 3600) {
                std::fs::remove_dir_all(entry.path())?;
            }
            continue;
        }
        if pinned.contains(&name) || !entry.path().is_dir() {
            continue;
        }
        unpinned.push((modified, entry.path()));
    }
    unpinned.sort();
    let excess = unpinned.len().saturating_sub(keep);
    for (_, path) in unpinned.into_iter().take(excess) {
        std::fs::remove_dir_all(&path)?;
    }
    Ok(())
}

/// A job that met a transient error: when its first one was, and its next wait.
struct Retrying {
    since: Instant,
    wait: Duration,
}

pub struct Runner {
    pub store: StoreHandle,
    pub copies: Arc<Copies>,
    pub data: PathBuf,
    pub device: Device,
    /// How long a job may keep meeting transient errors before it fails.
    pub retry_deadline: Duration,
    /// The queue the runner takes jobs from, to put a retried job back at its end.
    pub requeue: mpsc::Sender<String>,
    /// TensorBoard's event file, where each finished job's metrics go at its checkpoint's
    /// step (`None`: not written).
    pub events: Option<Arc<Mutex<neonav_proto::tensorboard::EventWriter>>>,
}

impl Runner {
    pub async fn run(self, mut queue: mpsc::Receiver<String>) {
        let retrying: Arc<Mutex<HashMap<String, Retrying>>> = Arc::default();
        while let Some(id) = queue.recv().await {
            // Attached to the job's future, not entered across its awaits, so that other
            // tasks' lines logged while it waits do not carry it.
            let span = tracing::info_span!("job", job = %id);
            self.take_turn(&id, &retrying).instrument(span).await;
        }
    }

    /// One turn of job `id`: run it, or put it back in the queue after a backoff if it meets
    /// a transient error within its retry deadline; record how it ended otherwise.
    async fn take_turn(&self, id: &str, retrying: &Arc<Mutex<HashMap<String, Retrying>>>) {
        tracing::info!("evaluation started");
        let outcome = match self.run_job(id).await {
            Err(e) if e.is_transient() => {
                let mut table = retrying.lock().unwrap_or_else(|p| p.into_inner());
                let entry = table.entry(id.to_string()).or_insert(Retrying {
                    since: Instant::now(),
                    wait: RETRY_FIRST,
                });
                if entry.since.elapsed() + entry.wait > self.retry_deadline {
                    let seconds = entry.since.elapsed().as_secs();
                    table.remove(id);
                    Err(EvaluatorError::GaveUp {
                        seconds,
                        cause: e.to_string(),
                    })
                } else {
                    let wait = entry.wait;
                    entry.wait = (entry.wait * 2).min(RETRY_MAX);
                    metrics::counter!("neonav_evaluator_retries_total").increment(1);
                    tracing::warn!(error = %e, retry_in_s = wait.as_secs(), "evaluation interrupted; the next jobs go first");
                    let (requeue, id) = (self.requeue.clone(), id.to_string());
                    tokio::spawn(async move {
                        tokio::time::sleep(wait).await;
                        let _ = requeue.send(id).await;
                    });
                    return;
                }
            }
            outcome => {
                retrying
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .remove(id);
                outcome
            }
        };
        match outcome {
            Ok(()) => {
                metrics::counter!("neonav_evaluator_jobs_total", "outcome" => "done").increment(1);
                tracing::info!("evaluation done")
            }
            Err(e) => {
                metrics::counter!("neonav_evaluator_jobs_total", "outcome" => "failed")
                    .increment(1);
                tracing::error!(error = %e, "evaluation failed");
                if let Err(e) = self.store.finish(id, State::Failed, &e.to_string()).await {
                    tracing::error!(error = %e, "cannot record the failure");
                }
            }
        }
        self.prune_copies().await;
    }

    /// Prunes the copies, keeping every one an unfinished job names.
    async fn prune_copies(&self) {
        match self.store.unfinished().await {
            Ok(jobs) => {
                let pinned = jobs
                    .into_iter()
                    .map(|j| j.spec.checkpoint_sha256)
                    .filter(|h| !h.is_empty())
                    .collect();
                self.copies.prune(&pinned);
            }
            Err(e) => tracing::warn!(error = %e, "cannot list the unfinished jobs; no pruning"),
        }
    }

    async fn run_job(&self, id: &str) -> Result<()> {
        let Some(job) = self.store.job(id).await? else {
            return Err(EvaluatorError::Config(format!("no job {id}")));
        };
        if job.state.finished() {
            return Ok(());
        }
        let dir = self.copies.copy(&job).await?;
        let (store, data, device, id, events) = (
            self.store.clone(),
            self.data.clone(),
            self.device.clone(),
            id.to_string(),
            self.events.clone(),
        );
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || -> Result<()> {
            let _guard = span.enter();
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
                    .with_stop_threshold(job.spec.stop_threshold)
                    .with_revisit_penalty(job.spec.revisit_penalty),
                |results| {
                    metrics::counter!("neonav_evaluator_episodes_total")
                        .increment(results.len() as u64);
                    store
                        .add_rows_blocking(&id, results.iter().map(Row::from).collect())
                        .map_err(|e| neonav_model::ModelError::Data(e.to_string()))
                },
            )?;
            handle.block_on(store.finish(&id, State::Done, ""))?;
            if let Some(events) = events
                && let Some((_, rows)) = store.get_blocking(&id)?
            {
                write_metrics(&events, &job.spec.split, meta.step, &rows);
            }
            Ok(())
        })
        .await
        .map_err(|_| EvaluatorError::Stopped("episode thread"))?
    }
}

/// A finished job's success, SPL and collisions (means over its episodes) as scalars at
/// its checkpoint's step, flushed at once: evaluations come minutes apart. A failed write
/// is logged; the job stays done.
fn write_metrics(
    events: &Mutex<neonav_proto::tensorboard::EventWriter>,
    split: &str,
    step: u64,
    rows: &[Row],
) {
    // The overall figures `eval show` reports, from the same rows.
    let results: Vec<_> = rows.iter().map(Row::to_result).collect();
    let m = neonav_env::metrics::Metrics::of(&results);
    let tags = [
        format!("eval/{split}/success"),
        format!("eval/{split}/spl"),
        format!("eval/{split}/collisions"),
    ];
    let values = [
        (tags[0].as_str(), m.success),
        (tags[1].as_str(), m.spl),
        (tags[2].as_str(), m.collisions),
    ];
    let mut events = events.lock().unwrap_or_else(|p| p.into_inner());
    if let Err(e) = events.scalars(step, &values).and_then(|()| events.flush()) {
        tracing::warn!(error = %e, file = %events.path().display(), "cannot write the TensorBoard event file");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::SystemTime;

    fn dir_aged(root: &Path, name: &str, age: Duration) {
        let path = root.join(name);
        std::fs::create_dir_all(&path).unwrap();
        std::fs::File::open(&path)
            .unwrap()
            .set_modified(SystemTime::now() - age)
            .unwrap();
    }

    #[test]
    fn pruning_keeps_pinned_copies_the_newest_others_and_downloads_in_progress() {
        let root = tempfile::tempdir().unwrap();
        let hour = Duration::from_secs(3600);
        for (name, hours) in [("a", 5), ("b", 4), ("c", 3), ("d", 2)] {
            dir_aged(root.path(), name, hour * hours);
        }
        dir_aged(root.path(), ".e.1.download", hour);
        dir_aged(root.path(), ".f.2.download", hour * 48);
        let pinned: BTreeSet<String> = ["a".to_string()].into();
        prune_copies(root.path(), &pinned, 1).unwrap();
        let mut left: Vec<String> = std::fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, vec![".e.1.download", "a", "d"]);
    }
}
