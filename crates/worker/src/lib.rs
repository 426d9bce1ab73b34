//! The environment worker. Rollout threads play the training split with the newest policy
//! snapshot, relabel every step with the expert (the model crate's collector), cut the
//! trajectories into shards and hand them to the uplink, which delivers them to the learner
//! exactly once in effect. A worker may join or leave at any time: it needs only the
//! learner's address and the dataset.

pub mod error;
pub mod policy;
pub mod shard;
pub mod uplink;

use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use burn::module::Module;
use burn::tensor::Device;
use neonav_env::Modality;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::rng::mix_seed;
use neonav_env::scene::Scene;
use neonav_env::tasks::SamplerConfig;
use neonav_model::acting::agent::Agent;
use neonav_model::checkpoint::model_from_weights;
use neonav_model::network::NeoNav;
use neonav_model::training::pooled::PooledImages;
use neonav_model::training::rollouts::{Collector, RolloutConfig};
use neonav_proto::v1::Shard;
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, watch};

pub use error::{Result, WorkerError};
use policy::FetchedPolicy;
use uplink::{Uplink, UplinkConfig, UplinkCounters};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorkerConfig {
    /// The learner's URL, e.g. `http://127.0.0.1:50051`.
    pub learner: String,
    /// Bearer token for the learner, when it requires one.
    pub token: Option<String>,
    /// PEM of the authority that signed the learner's TLS certificate.
    #[serde(skip)]
    pub tls_ca: Option<Vec<u8>>,
    pub data: PathBuf,
    pub id: String,
    pub threads: usize,
    pub rollout: RolloutConfig,
    pub uplink: UplinkConfig,
    pub policy_poll: Duration,
    /// Stop after producing this many shards (for tests and benchmarks).
    pub max_shards: Option<u64>,
    /// After a stop is asked for, how long the uplink may go on delivering what it holds
    /// before the worker gives up on it and exits.
    pub drain_deadline: Duration,
    pub seed: u64,
}

impl WorkerConfig {
    pub fn new(learner: String, data: PathBuf, id: String) -> Self {
        Self {
            learner,
            token: None,
            tls_ca: None,
            data,
            id,
            threads: 1,
            rollout: RolloutConfig::default(),
            uplink: UplinkConfig::default(),
            policy_poll: Duration::from_millis(250),
            max_shards: None,
            drain_deadline: Duration::from_secs(30),
            seed: 0,
        }
    }
}

/// Everything a rollout thread shares with the others.
struct Shared {
    scenes: Vec<Scene>,
    experts: Vec<SceneExperts>,
    sampler: SamplerConfig,
    config: WorkerConfig,
    device: Device,
    sender: shard::Sender,
    next_sequence: AtomicU64,
    last_sequence: Option<u64>,
    stop: AtomicBool,
    /// Every training home's frozen encoder inputs (the pooled grid and the backbone's
    /// features), computed with the first policy that has a backbone: the backbone is
    /// frozen for the whole run, so later snapshots carry the same one (checked on one
    /// view each), and without this each new policy would run the CNN again over every
    /// view it meets.
    frozen_inputs: std::sync::Mutex<Option<Arc<Vec<PooledImages>>>>,
}

fn rollout_thread(
    shared: Arc<Shared>,
    thread: usize,
    mut policies: watch::Receiver<Option<Arc<FetchedPolicy>>>,
    uplink: mpsc::Sender<Shard>,
) -> Result<()> {
    let cfg = &shared.config;
    let pairs: Vec<(&Scene, &SceneExperts)> = shared.scenes.iter().zip(&shared.experts).collect();
    let seed = mix_seed(&[cfg.seed, thread as u64, shared.sender.incarnation]);
    let mut collector = Collector::new(pairs, shared.sampler, cfg.rollout, seed)?;
    let mut round = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        let Some(policy) = policies.borrow_and_update().clone() else {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        };
        let modality = policy.network.modality;
        let with_rgb = matches!(modality, Modality::Rgb | Modality::RgbD);
        let model = model_from_weights(
            &policy.network,
            policy.weights.clone(),
            &shared.device,
            Path::new("policy snapshot"),
        )?
        .valid();
        // Sampled expert states need no policy, so nothing is encoded for them.
        let acts = !cfg.rollout.expert_states;
        let frozen = match policy.network.backbone() {
            Some(_) if acts => Some(shared.frozen_inputs(&model, modality)?),
            _ => None,
        };
        let mut agent = Agent::new(
            &model,
            &shared.device,
            modality,
            mix_seed(&[seed, round]),
            false,
        )?;
        if let Some(frozen) = &frozen {
            agent = agent.with_pooled_images(frozen.iter());
        }
        tracing::debug!(thread, version = policy.version, "acting with a new policy");
        // A network with a value head trains an actor-critic term, which divides by the
        // probability each executed move was chosen with; the expert's share decays with
        // the updates the policy has had.
        collector.record_behaviour(policy.network.has_value_head());
        collector.set_update(policy.version.saturating_sub(1));
        while !shared.stop.load(Ordering::Relaxed) {
            round += 1;
            let segments = collector.collect(&mut agent)?;
            for segment in &segments {
                for (scene, steps) in shard::split_by_scene(segment) {
                    let sequence = shared.next_sequence.fetch_add(1, Ordering::Relaxed);
                    if shared.last_sequence.is_some_and(|last| sequence > last) {
                        return Ok(());
                    }
                    let data =
                        shard::shard_data(&shared.scenes[scene], steps, policy.version, with_rgb);
                    let span = tracing::debug_span!("shard", sequence);
                    let _guard = span.enter();
                    if uplink
                        .blocking_send(shard::seal(&shared.sender, sequence, &data))
                        .is_err()
                    {
                        return Err(WorkerError::Stopped("uplink"));
                    }
                }
            }
            if policies.has_changed().unwrap_or(false) {
                break;
            }
        }
    }
    Ok(())
}

impl Shared {
    /// The training homes' frozen encoder inputs under `model`'s backbone: computed by the
    /// first thread to ask (the others wait for it rather than compute them too), and
    /// again only for a policy whose backbone is not the one they were made with (a
    /// learner restarted on another run while this worker went on).
    fn frozen_inputs(&self, model: &NeoNav, modality: Modality) -> Result<Arc<Vec<PooledImages>>> {
        let mut slot = self
            .frozen_inputs
            .lock()
            .map_err(|_| WorkerError::Stopped("rollout thread"))?;
        if let Some(inputs) = slot.as_ref() {
            if inputs[0].encoded_by(&self.scenes[0], modality, &model.phi, &self.device)? {
                return Ok(inputs.clone());
            }
            tracing::warn!(
                "the policy's frozen backbone differs from the one the cached encoder inputs were made with; encoding again"
            );
        }
        let started = std::time::Instant::now();
        let inputs = self
            .scenes
            .iter()
            .map(|scene| PooledImages::from_encoder(scene, modality, &model.phi, &self.device))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        tracing::info!(
            homes = inputs.len(),
            seconds = started.elapsed().as_secs_f64(),
            "frozen encoder inputs cached"
        );
        let inputs = Arc::new(inputs);
        *slot = Some(inputs.clone());
        Ok(inputs)
    }

    /// Checks the configuration and loads the train split the rollout threads share.
    fn open(config: &WorkerConfig, device: Device) -> Result<Self> {
        neonav_proto::check_worker_id(&config.id)
            .map_err(|e| WorkerError::Config(format!("--id: {e}")))?;
        if config.threads == 0 || config.threads > neonav_proto::MAX_ROLLOUT_THREADS {
            return Err(WorkerError::Config(format!(
                "--threads must be 1 to {}, got {}",
                neonav_proto::MAX_ROLLOUT_THREADS,
                config.threads
            )));
        }
        let window = config.uplink.window;
        if window == 0 || window > neonav_proto::MAX_UNACKED_SHARDS {
            return Err(WorkerError::Config(format!(
                "--window must be 1 to {} (the learner recognises resends only that far back), got {window}",
                neonav_proto::MAX_UNACKED_SHARDS
            )));
        }
        let dataset = Dataset::open(&config.data)?;
        let scenes = dataset.load_split("train")?;
        if scenes.is_empty() {
            return Err(WorkerError::Config("the train split is empty".into()));
        }
        let experts = dataset.experts(&scenes);
        // A restarted worker is a new incarnation, so its numbers start at 1 again (as the
        // contract says) without the learner taking its shards for resends of its earlier life.
        let sender = shard::Sender::new(&config.id);
        let first_sequence = 1;
        Ok(Shared {
            sender,
            scenes,
            experts,
            sampler: dataset.meta.sampler,
            last_sequence: config
                .max_shards
                .map(|m| first_sequence + m.saturating_sub(1)),
            next_sequence: AtomicU64::new(first_sequence),
            stop: AtomicBool::new(false),
            frozen_inputs: std::sync::Mutex::new(None),
            device,
            config: config.clone(),
        })
    }
}

/// Runs a worker until `shutdown` resolves (or `max_shards` are made), then lets the uplink
/// deliver what it holds: after a `shutdown`, for at most `drain_deadline`, past which it
/// fails with `Undelivered`, naming how many shards the learner never acked. Returns the
/// uplink's counters.
pub async fn run(
    config: WorkerConfig,
    device: Device,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<UplinkCounters> {
    let shared = Arc::new(Shared::open(&config, device)?);
    let sender = shared.sender.clone();
    tracing::info!(id = %config.id, incarnation = sender.incarnation, learner = %config.learner, threads = config.threads, "worker starting");

    let (policy_tx, policy_rx) = watch::channel(None);
    let remote = neonav_proto::Remote::new(config.learner.clone(), config.token.clone())
        .with_tls_ca(config.tls_ca.clone());
    let follower = tokio::spawn(policy::follow(
        remote.clone(),
        config.policy_poll,
        policy_tx,
    ));
    let (shard_tx, shard_rx) = mpsc::channel(config.uplink.window.max(1));
    let (counters_tx, counters_rx) = watch::channel(UplinkCounters::default());
    let uplink = tokio::spawn(
        Uplink {
            learner: remote,
            config: config.uplink,
            inbox: shard_rx,
            counters: counters_tx,
            seed: mix_seed(&[config.seed, sender.incarnation]),
        }
        .run(),
    );
    let threads: Vec<_> = (0..config.threads)
        .map(|t| {
            let (shared, rx, tx) = (shared.clone(), policy_rx.clone(), shard_tx.clone());
            tokio::task::spawn_blocking(move || rollout_thread(shared, t, rx, tx))
        })
        .collect();
    drop((shard_tx, policy_rx));
    let uplink_abort = uplink.abort_handle();
    // The rollouts end (at their next shard once stopped), then the uplink delivers.
    let work = async move {
        let results = futures_join(threads).await;
        (results, uplink.await)
    };
    tokio::pin!(work);
    let finished = tokio::select! {
        out = &mut work => Some(out),
        _ = shutdown => {
            tracing::info!(deadline_s = config.drain_deadline.as_secs(), "shutting down: delivering what is pending");
            shared.stop.store(true, Ordering::Relaxed);
            tokio::time::timeout(config.drain_deadline, &mut work).await.ok()
        }
    };
    follower.abort();
    let Some((results, uplink_result)) = finished else {
        // Dropping the uplink's inbox also frees rollout threads waiting to hand it a shard.
        uplink_abort.abort();
        let pending = counters_rx.borrow().pending;
        tracing::error!(pending, "the learner did not take what was pending in time");
        return Err(WorkerError::Undelivered {
            pending,
            deadline_s: config.drain_deadline.as_secs(),
        });
    };
    uplink_result.map_err(|_| WorkerError::Stopped("uplink"))?;
    for r in results {
        r.map_err(|_| WorkerError::Stopped("rollout thread"))??;
    }
    let counters = *counters_rx.borrow();
    tracing::info!(?counters, "worker stopped");
    Ok(counters)
}

async fn futures_join<T>(
    handles: Vec<tokio::task::JoinHandle<T>>,
) -> Vec<std::result::Result<T, tokio::task::JoinError>> {
    let mut out = Vec::with_capacity(handles.len());
    for h in handles {
        out.push(h.await);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window or thread count past what the learner's de-duplication covers is refused
    /// before the dataset is read, naming the flag.
    #[test]
    fn windows_and_threads_past_the_learners_bounds_are_refused() {
        let config = WorkerConfig::new(
            "http://127.0.0.1:1".into(),
            "no-such-data".into(),
            "w".into(),
        );
        for (window, threads, flag) in [
            (neonav_proto::MAX_UNACKED_SHARDS + 1, 1, "--window"),
            (0, 1, "--window"),
            (32, neonav_proto::MAX_ROLLOUT_THREADS + 1, "--threads"),
        ] {
            let mut config = config.clone();
            config.uplink.window = window;
            config.threads = threads;
            let err = Shared::open(&config, Device::flex())
                .err()
                .expect("refused")
                .to_string();
            assert!(err.contains(flag), "{err}");
        }
        let mut fits = config.clone();
        fits.uplink.window = neonav_proto::MAX_UNACKED_SHARDS;
        let err = Shared::open(&fits, Device::flex())
            .err()
            .expect("no dataset")
            .to_string();
        assert!(
            !err.contains("--window"),
            "the largest window is allowed: {err}"
        );
    }
}
