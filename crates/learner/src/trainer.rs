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
use neonav_env::dataset::Dataset;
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
use crate::frozen::{CachedShard, FrozenCache};
use crate::listing::RUN_ID_KEY;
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
    /// The version of a snapshot of the weights after `step` updates.
    pub fn version_at(step: u64) -> u64 {
        step + 1
    }

    pub fn of(trainer: &Trainer) -> Result<Self> {
        let weights = checkpoint::weights_bytes(&trainer.model, std::path::Path::new("policy"))?;
        let network_json = serde_json::to_string(&trainer.network)
            .map_err(|e| LearnerError::Config(e.to_string()))?;
        Ok(Self {
            version: Self::version_at(trainer.step),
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
    /// The last update's mean policy lag over the steps a policy acted (see `policy_lag`).
    pub policy_lag: f64,
    /// The last update's largest policy lag.
    pub policy_lag_max: u64,
}

/// Policy lag of a draw: for each step acted by a policy snapshot (version > 0; 0 marks
/// the expert's shards), how many versions the weights being trained (`current_version`)
/// are past that snapshot. The mean and the largest; zeros when no step was a policy's.
pub fn policy_lag(draw: &Draw, current_version: u64) -> (f64, u64) {
    let (mut sum, mut steps, mut max) = (0u64, 0u64, 0u64);
    for (shard, range) in draw.shards.iter().zip(&draw.ranges) {
        if shard.policy_version == 0 {
            continue;
        }
        let lag = current_version.saturating_sub(shard.policy_version);
        sum += lag * range.len() as u64;
        steps += range.len() as u64;
        max = max.max(lag);
    }
    let mean = if steps == 0 {
        0.0
    } else {
        sum as f64 / steps as f64
    };
    (mean, max)
}

pub struct TrainerThread {
    pub trainer: Trainer,
    /// The run's id, kept in every checkpoint (`listing::RUN_ID_KEY`).
    pub run_id: String,
    /// What the run learns; every checkpoint keeps it.
    pub recipe: Recipe,
    pub checkpoints: PathBuf,
    pub settings: TrainerSettings,
    pub replay: ReplayHandle,
    pub policy: watch::Sender<Arc<PolicySnapshot>>,
    pub status: watch::Sender<TrainerStatus>,
    pub stop: Arc<AtomicBool>,
    /// A backbone's frozen encoder inputs by image (`None` without a backbone), and the
    /// dataset whose training homes fill it before the first update.
    pub frozen: Option<(FrozenCache, Dataset)>,
    /// TensorBoard's event file for the run's scalars (`None`: not written).
    pub events: Option<neonav_proto::tensorboard::EventWriter>,
}

/// Key under which checkpoints keep the replay's de-duplication table (an export drops it).
pub const DEDUP_KEY: &str = checkpoint::INGEST_DEDUP_KEY;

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
        let dedup: DedupTable = self.replay.dedup_for_checkpoint();
        let mut extra = serde_json::json!({ DEDUP_KEY: dedup, RUN_ID_KEY: self.run_id });
        extra[RECIPE_KEY] = serde_json::json!(self.recipe);
        let dir = checkpoint::save(
            &self.checkpoints,
            &self.trainer,
            self.recipe.preset.as_str(),
            extra,
        )?;
        checkpoint::prune(&self.checkpoints, self.settings.keep_checkpoints.max(1))?;
        // A replay saved beside an older checkpoint no longer matches any start.
        crate::saved_replay::remove(&self.checkpoints)?;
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
        // The channel starts with the resumed step and checkpoint (`serve`).
        let mut status = self.status.borrow().clone();
        let modality = self.trainer.network.modality;
        let memory_width = self.trainer.network.memory_width();
        let burn_in = self.recipe.rollout.burn_in;
        let mut last_checkpoint = Instant::now();
        let (mut updates, mut starved) = (0u64, 0u64);
        let mut window = (Instant::now(), 0usize, 0u64);
        let mut updates_per_s = 0.0;
        let max_steps = self.settings.max_steps;
        let done = move |t: &Trainer| max_steps.is_some_and(|m| t.step >= m);
        // The step whose weights workers have: `serve` published the starting ones.
        let mut published = self.trainer.step;
        let mut frozen = match self.frozen.take() {
            Some((mut cache, dataset)) => {
                cache.warm_from(&dataset)?;
                Some(cache)
            }
            None => None,
        };
        while !self.stop.load(Ordering::Relaxed) && !done(&self.trainer) {
            let (draw, waited) = self.next_draw();
            let Some(draw) = draw else { break };
            let span = tracing::info_span!("step", step = self.trainer.step + 1);
            let _guard = span.enter();
            let (batch, samples) = batch_of(
                &draw,
                modality,
                memory_width,
                burn_in,
                frozen.as_mut(),
                &self.trainer.device,
            )?;
            // The weights about to be updated are what a snapshot now would hold.
            (status.policy_lag, status.policy_lag_max) =
                policy_lag(&draw, PolicySnapshot::version_at(self.trainer.step));
            let stats = self.trainer.update(&batch)?;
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
            window.2 += 1;
            let elapsed = window.0.elapsed().as_secs_f64();
            if elapsed >= 2.0 || status.samples_per_s == 0.0 {
                status.samples_per_s = window.1 as f64 / elapsed.max(1e-9);
                updates_per_s = window.2 as f64 / elapsed.max(1e-9);
                window = (Instant::now(), 0, 0);
            }
            status.step = self.trainer.step;
            status.loss = stats.loss;
            status.starved_fraction = starved as f64 / updates as f64;
            self.status.send_replace(status.clone());
            self.write_scalars(&status, updates_per_s);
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
        if let Some(cache) = &frozen {
            tracing::info!(
                hits = cache.hits,
                misses = cache.misses,
                cached = cache.len(),
                "frozen encoder inputs: images found in the cache and encoded live"
            );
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
        if let Some(events) = &mut self.events
            && let Err(e) = events.flush()
        {
            tracing::warn!(error = %e, "cannot write the TensorBoard event file");
        }
        Ok(())
    }

    /// The update's scalars into the TensorBoard event file. A failed write is logged
    /// and ends the file, never the training.
    fn write_scalars(&mut self, status: &TrainerStatus, updates_per_s: f64) {
        let Some(events) = &mut self.events else {
            return;
        };
        let r = self.replay.counters();
        let loss: Vec<(String, f64)> = status
            .loss
            .named()
            .into_iter()
            .map(|(name, v)| (format!("loss/{name}"), v))
            .collect();
        let mut values: Vec<(&str, f64)> = loss.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        values.extend([
            ("train/samples_per_s", status.samples_per_s),
            ("train/updates_per_s", updates_per_s),
            ("train/starved_fraction", status.starved_fraction),
            ("train/policy_lag", status.policy_lag),
            ("train/policy_lag_max", status.policy_lag_max as f64),
            ("replay/steps", r.steps_held as f64),
            (
                "replay/fill",
                r.bytes_held as f64 / r.capacity_bytes.max(1) as f64,
            ),
            ("intake/shards_accepted", r.shards_accepted as f64),
            ("intake/shards_duplicate", r.shards_duplicate as f64),
            ("intake/shards_rejected", r.shards_rejected as f64),
            ("intake/steps_received", r.steps_received as f64),
            ("intake/steps_trained", r.steps_drawn as f64),
        ]);
        if let Err(e) = events.scalars(status.step, &values) {
            tracing::warn!(error = %e, file = %events.path().display(), "cannot write the TensorBoard event file; no more scalars go to it");
            self.events = None;
        }
    }
}

/// The batch of a draw's steps, each pointing at its own shard's images (or, with a
/// backbone, at their frozen encoder inputs from `frozen`); and how many samples it holds.
fn batch_of(
    draw: &Draw,
    modality: Modality,
    memory_width: Option<usize>,
    burn_in: usize,
    frozen: Option<&mut FrozenCache>,
    device: &Device,
) -> Result<(Batch, usize)> {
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
    let mut batch = match frozen {
        Some(cache) => {
            let cached = draw
                .shards
                .iter()
                .map(|s| cache.shard_rows(s))
                .collect::<Result<Vec<_>>>()?;
            let sources: Vec<&CachedShard> = cached.iter().collect();
            make_batch(&refs, &sources, modality, device)?
        }
        None => {
            let sources: Vec<&ValidShard> = draw.shards.iter().map(|s| s.as_ref()).collect();
            make_batch(&refs, &sources, modality, device)?
        }
    };
    // Each drawn range is a segment: a recurrent network unrolls its state through it,
    // from the state its first step was acted with, and an actor-critic term bootstraps
    // from its last step.
    let lengths: Vec<usize> = draw.ranges.iter().map(|r| r.len()).collect();
    batch = batch.in_segments(&refs, &lengths, memory_width, burn_in, device)?;
    Ok((batch, steps.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shard(policy_version: u64) -> Arc<ValidShard> {
        let mut shard = crate::replay::tests::shard("w", 1, policy_version);
        shard.policy_version = policy_version;
        Arc::new(shard)
    }

    #[test]
    fn policy_lag_weighs_each_policy_acted_step_and_leaves_the_expert_out() {
        // Version 7 trains: 3 steps acted by version 5 (lag 2), 1 by version 7 (lag 0), 4 by
        // the expert (left out), 2 by version 9, newer than the weights (counted as 0).
        let draw = Draw {
            shards: vec![shard(5), shard(7), shard(0), shard(9)],
            ranges: vec![0..3, 2..3, 0..4, 1..3],
        };
        let (mean, max) = policy_lag(&draw, 7);
        assert!((mean - 6.0 / 6.0).abs() < 1e-12, "{mean}");
        assert_eq!(max, 2);
        let experts_only = Draw {
            shards: vec![shard(0), shard(0)],
            ranges: vec![0..4, 1..2],
        };
        assert_eq!(policy_lag(&experts_only, 7), (0.0, 0));
        assert_eq!(PolicySnapshot::version_at(6), 7);
    }
}
