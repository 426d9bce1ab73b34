//! The learner service. Workers stream trajectory shards in; each is validated, de-duplicated
//! and put into a bounded replay; a trainer thread draws batches from it, applies RMSprop
//! updates with the model crate's step, publishes versioned policy snapshots for the
//! workers' on-policy rollouts, and writes checkpoints on a timer and at shutdown. A
//! learner restarted on the same run directory continues from the newest valid checkpoint,
//! de-duplication table included, so a resent shard never trains twice; after a clean stop
//! it also gets back the replay it held (`saved_replay`), so nothing acked is lost.
//!
//! Pieces: `validate` (every field of a shard), `replay` (the shards, behind one lock),
//! `trainer` (the OS thread owning the model), `service` (the gRPC handlers).

pub mod error;
pub mod frozen;
pub mod listing;
pub mod metrics;
pub mod replay;
pub mod saved_replay;
pub mod service;
pub mod trainer;
pub mod validate;

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::frozen::FrozenCache;
use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_model::Recipe;
use neonav_model::checkpoint;
use neonav_model::config::{NetworkConfig, Variant};
use neonav_model::training::run::{check_dataset_fits, checkpoints_dir};
use neonav_model::training::trainer::Trainer;
use neonav_proto::MAX_MESSAGE_BYTES;
use neonav_proto::tensorboard::EventWriter;
use neonav_proto::v1::learner_server::LearnerServer;
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};

pub use error::{LearnerError, Result};
use replay::{DedupTable, ReplayConfig, ReplayHandle};
use service::LearnerService;
use trainer::{DEDUP_KEY, PolicySnapshot, TrainerSettings, TrainerStatus, TrainerThread};
use validate::Limits;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnerConfig {
    pub data: PathBuf,
    pub run: PathBuf,
    /// What the run learns (its rollout part is the workers').
    pub recipe: Recipe,
    /// A new run starts from this checkpoint's weights (see `checkpoint::init_from`).
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    pub replay: ReplayConfig,
    pub trainer: TrainerSettings,
    /// Largest shard payload accepted (below the gRPC message limit, so an oversized
    /// shard is refused with INVALID_ARGUMENT instead of breaking the stream).
    pub max_payload_bytes: usize,
    pub max_steps_per_shard: usize,
    pub seed: u64,
    /// Bearer token that may make every call (with no token of any kind: open).
    pub token: Option<String>,
    /// Bearer tokens limited to the worker's calls and to the client's
    /// (`neonav_proto::auth::Role`).
    #[serde(default, skip_serializing)]
    pub worker_token: Option<String>,
    #[serde(default, skip_serializing)]
    pub client_token: Option<String>,
    /// Serve TLS with this certificate and key (none: plaintext).
    #[serde(skip)]
    pub tls: Option<neonav_proto::auth::ServerTls>,
}

impl LearnerConfig {
    /// The bearer tokens the server accepts, by role.
    pub fn tokens(&self) -> neonav_proto::auth::Tokens {
        neonav_proto::auth::Tokens {
            any: self.token.clone(),
            worker: self.worker_token.clone(),
            client: self.client_token.clone(),
        }
    }

    pub fn new(data: PathBuf, run: PathBuf) -> Self {
        Self {
            data,
            run,
            recipe: Recipe::default(),
            init_from: None,
            replay: ReplayConfig::default(),
            trainer: TrainerSettings::default(),
            max_payload_bytes: 16 << 20,
            max_steps_per_shard: 1024,
            seed: 0,
            token: None,
            worker_token: None,
            client_token: None,
            tls: None,
        }
    }
}

/// What a learner starts from: its trainer, the de-duplication table, and the checkpoint
/// they came from (none for a new run).
struct Start {
    trainer: Trainer,
    dedup: DedupTable,
    checkpoint: Option<String>,
    /// The run's id: the checkpoint's for a resumed run, a new one otherwise.
    run_id: String,
}

/// The replay's settings with the batch the recipe describes: `segments` segments of
/// `segment_len` steps and `sampled_states` single states, what `neonav train` makes of
/// the same recipe, drawn only once the replay holds that many shards. Workers send each
/// sampled state as a shard of its own and the replay draws shards alike, so a batch draws
/// one shard per segment or state of an update, and holds as many steps as `train`'s on
/// average.
fn batch_shape(replay: ReplayConfig, recipe: &Recipe) -> ReplayConfig {
    let shards = recipe.rollout.segments + recipe.rollout.sampled_states;
    ReplayConfig {
        segments_per_batch: shards,
        steps_per_segment: recipe.rollout.segment_len,
        min_shards: replay.min_shards.max(shards),
        rate_limit: recipe.rate_limit,
        ..replay
    }
}

/// The trainer for `config`'s run: resumed from the newest valid checkpoint when there is
/// one, new otherwise; with the de-duplication table that checkpoint kept.
fn open_trainer(config: &LearnerConfig, network: &NetworkConfig, device: &Device) -> Result<Start> {
    config.recipe.check()?;
    let optim = config.recipe.optim;
    let root = checkpoints_dir(&config.run);
    match checkpoint::latest_valid(&root)? {
        Some((dir, meta)) => {
            let trainer = checkpoint::resume_matching(&dir, &meta, network, device)?;
            neonav_model::training::trainer::warn_unless_kept(&trainer.optim_config, &optim);
            let dedup = match meta.extra.get(DEDUP_KEY) {
                Some(v) => serde_json::from_value(v.clone()).map_err(|e| {
                    LearnerError::Config(format!("{}: unreadable {DEDUP_KEY}: {e}", dir.display()))
                })?,
                None => DedupTable::new(),
            };
            let run_id = match listing::run_id_of(&meta) {
                id if id.is_empty() => {
                    let id = listing::new_run_id();
                    tracing::info!(run_id = %id, "the checkpoint names no run; its later checkpoints name this one");
                    id
                }
                id => id,
            };
            Ok(Start {
                trainer,
                dedup,
                checkpoint: dir.file_name().map(|n| n.to_string_lossy().into_owned()),
                run_id,
            })
        }
        None => Ok(Start {
            trainer: {
                let loss = config.recipe.loss_config()?;
                match &config.init_from {
                    Some(dir) => checkpoint::init_from(dir, network, loss, optim, device)?,
                    None => config.recipe.fresh_trainer(network, device, config.seed)?,
                }
            },
            dedup: DedupTable::new(),
            checkpoint: None,
            run_id: listing::new_run_id(),
        }),
    }
}

/// Serves the learner on `listener` until `shutdown` resolves (or the trainer fails), then
/// stops the trainer, which writes a final checkpoint. `device` must have autodiff enabled.
pub async fn serve(
    config: LearnerConfig,
    listener: TcpListener,
    device: Device,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<()> {
    let recipe = &config.recipe;
    let (network, start) = prepare(&config, &device)?;
    let Start {
        mut trainer,
        dedup,
        checkpoint,
        run_id,
    } = start;
    tracing::info!(%run_id, resumed_from = ?checkpoint, "learner run");
    // The run's recipe says how its checkpoints' agents act, resumed or not.
    trainer.acting = recipe.acting();
    let limits = shard_limits(&config, &network);
    let checkpoints = checkpoints_dir(&config.run);
    let (dedup, restored) =
        saved_or_checkpoint(&checkpoints, checkpoint.as_deref(), &run_id, dedup, &limits)?;
    let replay = ReplayHandle::new(
        batch_shape(config.replay, recipe),
        dedup,
        config.seed ^ trainer.step,
    );
    replay.restore(restored);
    let (policy_tx, policy_rx) = watch::channel(Arc::new(PolicySnapshot::of(&trainer)?));
    let frozen = FrozenCache::for_model(
        &trainer.model,
        network.modality,
        &device.clone().without_autodiff(),
    )
    .map(|cache| Dataset::open(&config.data).map(|dataset| (cache, dataset)))
    .transpose()?;
    // Known before the trainer thread runs, which starts from it: a status asked for
    // before its first report still names the checkpoint the run resumed from.
    let (status_tx, status_rx) = watch::channel(TrainerStatus {
        step: trainer.step,
        latest_checkpoint: checkpoint,
        ..Default::default()
    });
    let stop = Arc::new(AtomicBool::new(false));
    let (closing_tx, closing) = watch::channel(false);
    let final_status = status_rx.clone();
    let saving = (replay.clone(), checkpoints.clone(), run_id.clone());
    let service = LearnerService {
        limits,
        replay: replay.clone(),
        policy: policy_rx,
        status: status_rx,
        checkpoints: checkpoints.clone(),
        listing: Arc::new(listing::CheckpointListing::new(checkpoints.clone())),
        variant: recipe.variant.name().into(),
        preset: recipe.preset.as_str().into(),
        closing,
    };
    tokio::spawn(metrics::sample_forever(
        replay.clone(),
        service.status.clone(),
        service.policy.clone(),
    ));
    let thread = TrainerThread {
        trainer,
        run_id,
        recipe: recipe.clone(),
        checkpoints,
        settings: config.trainer,
        replay: replay.clone(),
        policy: policy_tx,
        status: status_tx,
        stop: stop.clone(),
        frozen,
        // A new event file per start, beside the run's checkpoints.
        events: EventWriter::create_or_warn(&config.run.join("tensorboard")),
    }
    .spawn()?;
    let (trainer_done, failed_rx) = join_in_background(thread, replay);

    let learner = LearnerServer::new(service)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let stopping = async move {
        tokio::select! {
            _ = shutdown => tracing::info!("shutting down: final checkpoint, closing streams"),
            Ok(reason) = failed_rx => tracing::error!(%reason, "the trainer failed; shutting down"),
        }
        // Open streams end now (UNAVAILABLE), so the drain does not wait on workers.
        closing_tx.send_replace(true);
    };
    neonav_proto::serving::serve(
        learner,
        config.tls.as_ref(),
        config.tokens(),
        listener,
        stopping,
    )
    .await
    .map_err(|e| LearnerError::Serve {
        addr: e.addr,
        reason: e.reason,
    })?;
    stop.store(true, Ordering::Relaxed);
    let trained = trainer_done
        .await
        .map_err(|_| LearnerError::Stopped("trainer thread"))?;
    // Nothing is received any more and the trainer has written its last checkpoint: the
    // replay goes beside it, whichever way training ended.
    let latest = final_status.borrow().latest_checkpoint.clone();
    let (replay, checkpoints, run_id) = saving;
    let saved = match latest {
        Some(latest) => tokio::task::spawn_blocking(move || {
            save_replay(&replay, &checkpoints, &latest, &run_id)
        })
        .await
        .map_err(|_| LearnerError::Stopped("replay writer"))?,
        None => Ok(()),
    };
    trained.and(saved)
}

/// Writes the replay beside `checkpoint` (`saved_replay`), logging what it took.
fn save_replay(
    replay: &ReplayHandle,
    checkpoints: &std::path::Path,
    checkpoint: &str,
    run_id: &str,
) -> Result<()> {
    let span = tracing::info_span!("checkpoint", id = checkpoint);
    let _guard = span.enter();
    let (dedup, shards) = replay.snapshot();
    let saved = saved_replay::save(checkpoints, checkpoint, run_id, dedup, &shards)?;
    tracing::info!(
        shards = saved.shards,
        mb = saved.bytes as f64 / 1048576.0,
        seconds = saved.seconds,
        "replay saved for the next start"
    );
    Ok(())
}

/// The de-duplication table and the shards to start the replay with: a saved replay's,
/// when one was written beside the checkpoint resumed from; the checkpoint's table alone
/// otherwise.
fn saved_or_checkpoint(
    checkpoints: &std::path::Path,
    checkpoint: Option<&str>,
    run_id: &str,
    dedup: DedupTable,
    limits: &Limits,
) -> Result<(DedupTable, Vec<validate::ValidShard>)> {
    let Some(checkpoint) = checkpoint else {
        return Ok((dedup, Vec::new()));
    };
    match saved_replay::load(checkpoints, checkpoint, run_id, limits)? {
        saved_replay::Restore::Missing => Ok((dedup, Vec::new())),
        saved_replay::Restore::Other {
            checkpoint: other,
            run_id: other_run,
        } => {
            tracing::info!(saved_for = %other, run = %other_run, resumed_from = %checkpoint, "the saved replay belongs to another checkpoint; starting without it (a stop that was not clean loses the replay)");
            Ok((dedup, Vec::new()))
        }
        saved_replay::Restore::Found {
            dedup: saved,
            shards,
            lost,
            seconds,
        } => {
            tracing::info!(
                shards = shards.len(),
                seconds,
                "replay restored from the last clean stop"
            );
            if lost > 0 {
                tracing::warn!(lost, "saved shards could not be restored");
            }
            Ok((saved, shards))
        }
    }
}

/// What a shard may hold: images of the network's size and modality, within the
/// configured sizes (four panorama views and a target a step, and the last step's next
/// view: the most distinct observations that many steps can reference).
fn shard_limits(config: &LearnerConfig, network: &NetworkConfig) -> Limits {
    Limits {
        image_size: network.image_size as u32,
        modality: network.modality,
        max_payload_bytes: config.max_payload_bytes,
        max_steps: config.max_steps_per_shard,
        max_observations: 5 * config.max_steps_per_shard + 1,
        memory_width: network.memory_width().unwrap_or(0),
    }
}

/// Checks the recipe and the dataset against each other and opens the trainer (resumed
/// from the run's newest checkpoint where there is one), before anything listens.
fn prepare(config: &LearnerConfig, device: &Device) -> Result<(NetworkConfig, Start)> {
    let recipe = &config.recipe;
    if recipe.variant == Variant::Random {
        return Err(LearnerError::Config(
            "the random variant has nothing to train".into(),
        ));
    }
    let dataset = Dataset::open(&config.data)?;
    let network = recipe.network();
    network.validate()?;
    check_dataset_fits(&dataset, recipe.preset.as_str(), &network)?;
    std::fs::create_dir_all(&config.run).map_err(|source| LearnerError::Io {
        path: config.run.clone(),
        source,
    })?;
    let start = open_trainer(config, &network, device)?;
    Ok((network, start))
}

/// Joins the trainer thread on a blocking task: its result, and its error message as soon
/// as it fails, so that serving stops then rather than at the next signal. Once it has
/// stopped, however it stopped, the replay's rate limiter holds no worker any more
/// (nothing will draw).
fn join_in_background(
    thread: std::thread::JoinHandle<Result<()>>,
    replay: ReplayHandle,
) -> (
    tokio::task::JoinHandle<Result<()>>,
    oneshot::Receiver<String>,
) {
    let (failed_tx, failed_rx) = oneshot::channel::<String>();
    let done = tokio::task::spawn_blocking(move || {
        let result = thread
            .join()
            .unwrap_or(Err(LearnerError::Stopped("trainer thread (it panicked)")));
        replay.release();
        if let Err(e) = &result {
            let _ = failed_tx.send(e.to_string());
        }
        result
    });
    (done, failed_rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_draws_one_shard_per_segment_and_per_sampled_state() {
        let mut recipe = Recipe::default();
        recipe.rollout.segments = 8;
        recipe.rollout.segment_len = 16;
        recipe.rollout.sampled_states = 128;
        let shape = batch_shape(ReplayConfig::default(), &recipe);
        assert_eq!(shape.segments_per_batch, 136);
        assert_eq!(shape.steps_per_segment, 16);
        assert!(shape.min_shards >= 136);
        recipe.rollout.sampled_states = 0;
        assert_eq!(
            batch_shape(ReplayConfig::default(), &recipe).segments_per_batch,
            8
        );
    }
}
