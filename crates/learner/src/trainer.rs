//! The trainer: a dedicated OS thread (burn never runs inside an async task) that draws
//! batches from the replay, applies the model crate's update, publishes policy snapshots
//! for the workers and writes checkpoints on a timer, every K updates and when it stops.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use burn::tensor::Device;
use bytes::Bytes;
use neonav_env::Modality;
use neonav_model::Recipe;
use neonav_model::checkpoint;
use neonav_model::training::batch::{Batch, make_batch};
use neonav_model::training::loss::LossTerms;
use neonav_model::training::rollouts::Step;
use neonav_model::training::run::RECIPE_KEY;
use neonav_model::training::trainer::Trainer;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tokio::sync::watch;

use crate::error::{LearnerError, Result};
use crate::replay::{DedupTable, Draw, ReplayHandle};
use crate::validate::ValidShard;

/// Weights the workers act with. `version` is the trainer step it was taken at plus one,
/// so versions keep growing across restarts of a run.
#[derive(Debug, Clone)]
pub struct PolicySnapshot {
    pub version: u64,
    pub step: u64,
    pub network_json: String,
    pub weights: Bytes,
    pub sha256: [u8; 32],
}

impl PolicySnapshot {
    pub fn of(trainer: &Trainer) -> Result<Self> {
        let weights = checkpoint::weights_bytes(&trainer.model, std::path::Path::new("policy"))?;
        let network_json = serde_json::to_string(&trainer.network)
            .map_err(|e| LearnerError::Config(e.to_string()))?;
        Ok(Self {
            version: trainer.step + 1,
            step: trainer.step,
            network_json,
            sha256: Sha256::digest(&weights).into(),
            weights: Bytes::from(weights),
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainerSettings {
    /// Publish a policy snapshot every this many updates.
    pub policy_every: u64,
    /// Checkpoint every this many updates (0: only on the timer and at exit)…
    pub checkpoint_every: u64,
    /// …and at least this often.
    pub checkpoint_interval: Duration,
    pub keep_checkpoints: usize,
    /// Stop training (but keep serving) after this many updates in total.
    pub max_steps: Option<u64>,
}

impl Default for TrainerSettings {
    fn default() -> Self {
        Self {
            policy_every: 5,
            checkpoint_every: 0,
            checkpoint_interval: Duration::from_secs(120),
            keep_checkpoints: 3,
            max_steps: None,
        }
    }
}

/// What the trainer thread reports after each update.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainerStatus {
    pub step: u64,
    pub loss: LossTerms,
    pub samples_per_s: f64,
    /// Updates that had to wait for data, as a share of all updates.
    pub starved_fraction: f64,
    pub latest_checkpoint: Option<String>,
    pub finished: bool,
}

pub struct TrainerThread {
    pub trainer: Trainer,
    /// The checkpoint the trainer was restored from, if any.
    pub latest_checkpoint: Option<String>,
    /// What the run learns; every checkpoint keeps it.
    pub recipe: Recipe,
    pub checkpoints: PathBuf,
    pub settings: TrainerSettings,
    pub replay: ReplayHandle,
    pub policy: watch::Sender<Arc<PolicySnapshot>>,
    pub status: watch::Sender<TrainerStatus>,
    pub stop: Arc<AtomicBool>,
}

/// Key under which checkpoints keep the replay's de-duplication table.
pub const DEDUP_KEY: &str = "ingest_dedup";

impl TrainerThread {
    pub fn spawn(self) -> Result<std::thread::JoinHandle<Result<()>>> {
        std::thread::Builder::new()
            .name("trainer".into())
            .spawn(move || self.run())
            .map_err(|e| LearnerError::Config(format!("cannot start the trainer thread: {e}")))
    }

    fn checkpoint(&self, status: &mut TrainerStatus) -> Result<()> {
        let span = tracing::info_span!("checkpoint", step = self.trainer.step);
        let _guard = span.enter();
        let dedup: DedupTable = self.replay.dedup();
        let mut extra = serde_json::json!({ DEDUP_KEY: dedup });
        extra[RECIPE_KEY] = serde_json::json!(self.recipe);
        let dir = checkpoint::save(
            &self.checkpoints,
            &self.trainer,
            self.recipe.preset.as_str(),
            extra,
        )?;
        checkpoint::prune(&self.checkpoints, self.settings.keep_checkpoints.max(1))?;
        tracing::info!(checkpoint = %dir.display(), "checkpoint written");
        status.latest_checkpoint = dir.file_name().map(|n| n.to_string_lossy().into_owned());
        self.status.send_replace(status.clone());
        Ok(())
    }

    /// The replay's next draw, waiting while it holds too little; None once stopping.
    /// Also whether it had to wait, which the trainer reports as starvation.
    fn next_draw(&self) -> (Option<Draw>, bool) {
        let mut waited = false;
        loop {
            match self.replay.draw() {
                Some(draw) => return (Some(draw), waited),
                None if self.stop.load(Ordering::Relaxed) => return (None, waited),
                None => {
                    waited = true;
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
    }

    fn run(mut self) -> Result<()> {
        let mut status = TrainerStatus {
            step: self.trainer.step,
            latest_checkpoint: self.latest_checkpoint.clone(),
            ..Default::default()
        };
        self.status.send_replace(status.clone());
        let modality = self.trainer.network.modality;
        let mut last_checkpoint = Instant::now();
        let (mut updates, mut starved) = (0u64, 0u64);
        let mut window = (Instant::now(), 0usize);
        let done = |t: &Trainer| self.settings.max_steps.is_some_and(|m| t.step >= m);
        // The step whose weights workers have: `serve` published the starting ones.
        let mut published = self.trainer.step;
        while !self.stop.load(Ordering::Relaxed) && !done(&self.trainer) {
            let (draw, waited) = self.next_draw();
            let Some(draw) = draw else { break };
            let span = tracing::info_span!("step", step = self.trainer.step + 1);
            let _guard = span.enter();
            let (batch, samples) = batch_of(&draw, modality, &self.trainer.device)?;
            let stats = self.trainer.update(&batch);
            if !stats.loss.total.is_finite() {
                tracing::error!(loss = stats.loss.total, "the loss is not finite; stopping");
                return Err(LearnerError::Config(format!(
                    "the loss became {} at step {}",
                    stats.loss.total, self.trainer.step
                )));
            }
            updates += 1;
            starved += waited as u64;
            window.1 += samples;
            let elapsed = window.0.elapsed().as_secs_f64();
            if elapsed >= 2.0 || status.samples_per_s == 0.0 {
                status.samples_per_s = window.1 as f64 / elapsed.max(1e-9);
                window = (Instant::now(), 0);
            }
            status.step = self.trainer.step;
            status.loss = stats.loss;
            status.starved_fraction = starved as f64 / updates as f64;
            self.status.send_replace(status.clone());
            if self
                .trainer
                .step
                .is_multiple_of(self.settings.policy_every.max(1))
            {
                self.policy
                    .send_replace(Arc::new(PolicySnapshot::of(&self.trainer)?));
                published = self.trainer.step;
            }
            let every = self.settings.checkpoint_every;
            if (every > 0 && self.trainer.step.is_multiple_of(every))
                || last_checkpoint.elapsed() >= self.settings.checkpoint_interval
            {
                self.checkpoint(&mut status)?;
                last_checkpoint = Instant::now();
            }
        }
        if status.latest_checkpoint.as_deref() != Some(&checkpoint::dir_name(self.trainer.step)) {
            self.checkpoint(&mut status)?;
        }
        // The last weights, unless workers have them already (a snapshot copies every
        // weight, work for nothing when no update came since).
        if self.trainer.step != published {
            self.policy
                .send_replace(Arc::new(PolicySnapshot::of(&self.trainer)?));
        }
        status.finished = true;
        self.status.send_replace(status);
        Ok(())
    }
}

/// The batch of a draw's steps, each pointing at its own shard's images; and how many
/// samples it holds.
fn batch_of(draw: &Draw, modality: Modality, device: &Device) -> Result<(Batch, usize)> {
    let steps: Vec<Step> = draw
        .shards
        .iter()
        .zip(&draw.ranges)
        .enumerate()
        .flat_map(|(i, (shard, range))| {
            shard.steps[range.clone()].iter().map(move |s| Step {
                scene: i,
                ..s.clone()
            })
        })
        .collect();
    let refs: Vec<&Step> = steps.iter().collect();
    let sources: Vec<&ValidShard> = draw.shards.iter().map(|s| s.as_ref()).collect();
    let batch = make_batch(&refs, &sources, modality, device)?;
    Ok((batch, steps.len()))
}
