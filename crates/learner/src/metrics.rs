//! Prometheus figures of the learner (through the `metrics` facade; the binary decides
//! whether and where they are served). Sampled once a second from the status channels, so
//! the hot paths stay free of it.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use crate::replay::ReplayHandle;
use crate::trainer::{PolicySnapshot, TrainerStatus};

pub async fn sample_forever(
    replay: ReplayHandle,
    status: watch::Receiver<TrainerStatus>,
    policy: watch::Receiver<Arc<PolicySnapshot>>,
) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tick.tick().await;
        let r = replay.counters();
        for (outcome, n) in [
            ("accepted", r.shards_accepted),
            ("duplicate", r.shards_duplicate),
            ("rejected", r.shards_rejected),
        ] {
            metrics::counter!("neonav_learner_shards_total", "outcome" => outcome).absolute(n);
        }
        metrics::counter!("neonav_learner_steps_received_total").absolute(r.steps_received);
        metrics::counter!("neonav_learner_steps_trained_total").absolute(r.steps_drawn);
        metrics::counter!("neonav_learner_ingest_holds_total").absolute(r.ingest_holds);
        metrics::gauge!("neonav_learner_ingest_held_seconds").set(r.ingest_held_s);
        metrics::counter!("neonav_learner_worker_id_conflicts_total")
            .absolute(r.worker_id_conflicts);
        metrics::gauge!("neonav_learner_replay_steps").set(r.steps_held as f64);
        metrics::gauge!("neonav_learner_replay_bytes").set(r.bytes_held as f64);
        metrics::gauge!("neonav_learner_replay_capacity_bytes").set(r.capacity_bytes as f64);
        let t = status.borrow().clone();
        metrics::counter!("neonav_learner_updates_total").absolute(t.step);
        metrics::gauge!("neonav_learner_samples_per_second").set(t.samples_per_s);
        metrics::gauge!("neonav_learner_starved_fraction").set(t.starved_fraction);
        metrics::gauge!("neonav_learner_policy_lag").set(t.policy_lag);
        metrics::gauge!("neonav_learner_policy_lag_max").set(t.policy_lag_max as f64);
        for (term, v) in t.loss.named() {
            metrics::gauge!("neonav_learner_loss", "term" => term).set(v);
        }
        metrics::gauge!("neonav_learner_policy_version").set(policy.borrow().version as f64);
    }
}
