//! The replay: an actor that owns the validated shards. Ingest streams insert (and hear
//! back whether a shard was new or a resend), the trainer thread asks for the segments of
//! the next batch, and status readers watch its counters.
//!
//! De-duplication is by (worker id, sequence). A worker numbers its shards one by one and
//! resends only what was not acked, so per worker the replay remembers the highest
//! sequence seen and every sequence within `DEDUP_WINDOW` below it; anything older counts as
//! a resend too. The table goes into every checkpoint, so a restarted learner still knows
//! what it trained on.
//!
//! Memory is capped: the oldest shards leave first. Reuse is capped as well: the trainer
//! may draw at most `max_reuse` times as many steps as have arrived, which keeps training
//! close to on-policy and makes a trainer that outruns its workers wait (and count it).

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::Arc;

use neonav_env::rng::Rng;
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot, watch};

use crate::validate::ValidShard;

/// Sequences this far below a worker's highest are taken as resends without lookup.
pub const DEDUP_WINDOW: u64 = 1 << 16;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReplayConfig {
    pub capacity_bytes: usize,
    /// Shards (trajectory segments) per batch.
    pub segments_per_batch: usize,
    /// Steps taken from each segment.
    pub steps_per_segment: usize,
    /// Shards the replay must hold before training starts.
    pub min_shards: usize,
    /// Steps drawn for training per step received, at most.
    pub max_reuse: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity_bytes: 512 << 20,
            segments_per_batch: 6,
            steps_per_segment: 10,
            min_shards: 6,
            max_reuse: 4.0,
        }
    }
}

/// What became of an inserted shard.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Insertion {
    Accepted,
    Duplicate,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ReplayCounters {
    pub shards_accepted: u64,
    pub shards_duplicate: u64,
    pub shards_rejected: u64,
    pub steps_received: u64,
    pub steps_drawn: u64,
    pub shards_held: u64,
    pub steps_held: u64,
    pub bytes_held: u64,
    pub capacity_bytes: u64,
}

/// Per worker: the highest sequence seen and the recent ones.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SeenSequences {
    pub highest: u64,
    pub recent: BTreeSet<u64>,
}

impl SeenSequences {
    /// Records `seq`; false when it was seen before.
    fn insert(&mut self, seq: u64) -> bool {
        if seq + DEDUP_WINDOW <= self.highest || self.recent.contains(&seq) {
            return false;
        }
        self.recent.insert(seq);
        if seq > self.highest {
            self.highest = seq;
            let floor = self.highest.saturating_sub(DEDUP_WINDOW);
            self.recent = self.recent.split_off(&floor);
        }
        true
    }
}

/// The de-duplication table, as checkpoints store it.
pub type DedupTable = BTreeMap<String, SeenSequences>;

/// One batch's worth of segments: the shards and, per shard, which steps to use.
#[derive(Debug, Clone)]
pub struct Draw {
    pub shards: Vec<Arc<ValidShard>>,
    pub ranges: Vec<std::ops::Range<usize>>,
}

enum Command {
    Insert {
        shard: ValidShard,
        reply: oneshot::Sender<Insertion>,
    },
    Rejected,
    Draw {
        reply: oneshot::Sender<Option<Draw>>,
    },
    Dedup {
        reply: oneshot::Sender<DedupTable>,
    },
}

/// The handle everyone else holds; the actor stops when the last handle is dropped.
#[derive(Clone)]
pub struct ReplayHandle {
    commands: mpsc::Sender<Command>,
    counters: watch::Receiver<ReplayCounters>,
}

impl ReplayHandle {
    /// Spawns the actor on the current tokio runtime.
    pub fn spawn(config: ReplayConfig, dedup: DedupTable, seed: u64) -> Self {
        let (commands, rx) = mpsc::channel(256);
        let initial = ReplayCounters {
            capacity_bytes: config.capacity_bytes as u64,
            ..Default::default()
        };
        let (counters_tx, counters) = watch::channel(initial);
        let actor = Replay {
            config,
            shards: VecDeque::new(),
            seen: dedup.into_iter().collect(),
            counters: initial,
            counters_tx,
            rng: Rng::new(seed),
        };
        tokio::spawn(actor.run(rx));
        Self { commands, counters }
    }

    /// Stores a validated shard; the answer comes once it is in the replay.
    pub async fn insert(&self, shard: ValidShard) -> Option<Insertion> {
        let (reply, rx) = oneshot::channel();
        self.commands
            .send(Command::Insert { shard, reply })
            .await
            .ok()?;
        rx.await.ok()
    }

    pub async fn count_rejected(&self) {
        let _ = self.commands.send(Command::Rejected).await;
    }

    /// The next batch's segments, or `None` while there is not enough fresh data. For the
    /// trainer's OS thread: it blocks, so it must not be called from async code.
    pub fn draw_blocking(&self) -> Option<Option<Draw>> {
        let (reply, rx) = oneshot::channel();
        self.commands.blocking_send(Command::Draw { reply }).ok()?;
        rx.blocking_recv().ok()
    }

    /// The de-duplication table (for checkpoints); blocking, like `draw_blocking`.
    pub fn dedup_blocking(&self) -> Option<DedupTable> {
        let (reply, rx) = oneshot::channel();
        self.commands.blocking_send(Command::Dedup { reply }).ok()?;
        rx.blocking_recv().ok()
    }

    pub fn counters(&self) -> ReplayCounters {
        *self.counters.borrow()
    }
}

struct Replay {
    config: ReplayConfig,
    shards: VecDeque<Arc<ValidShard>>,
    seen: HashMap<String, SeenSequences>,
    counters: ReplayCounters,
    counters_tx: watch::Sender<ReplayCounters>,
    rng: Rng,
}

impl Replay {
    async fn run(mut self, mut rx: mpsc::Receiver<Command>) {
        while let Some(command) = rx.recv().await {
            match command {
                Command::Insert { shard, reply } => {
                    let _ = reply.send(self.insert(shard));
                }
                Command::Rejected => self.counters.shards_rejected += 1,
                Command::Draw { reply } => {
                    let _ = reply.send(self.draw());
                }
                Command::Dedup { reply } => {
                    let _ = reply.send(self.seen.clone().into_iter().collect());
                }
            }
            self.counters_tx.send_replace(self.counters);
        }
    }

    fn insert(&mut self, shard: ValidShard) -> Insertion {
        let seen = self.seen.entry(shard.worker_id.clone()).or_default();
        if !seen.insert(shard.sequence) {
            self.counters.shards_duplicate += 1;
            return Insertion::Duplicate;
        }
        let c = &mut self.counters;
        c.shards_accepted += 1;
        c.steps_received += shard.steps.len() as u64;
        c.shards_held += 1;
        c.steps_held += shard.steps.len() as u64;
        c.bytes_held += shard.bytes as u64;
        self.shards.push_back(Arc::new(shard));
        while self.counters.bytes_held > self.config.capacity_bytes as u64 && self.shards.len() > 1
        {
            if let Some(old) = self.shards.pop_front() {
                let c = &mut self.counters;
                c.shards_held -= 1;
                c.steps_held -= old.steps.len() as u64;
                c.bytes_held -= old.bytes as u64;
            }
        }
        Insertion::Accepted
    }

    fn draw(&mut self) -> Option<Draw> {
        let cfg = self.config;
        if self.shards.len() < cfg.min_shards.max(1) {
            return None;
        }
        let mut shards = Vec::with_capacity(cfg.segments_per_batch);
        let mut ranges = Vec::with_capacity(cfg.segments_per_batch);
        let mut steps = 0u64;
        for _ in 0..cfg.segments_per_batch {
            let shard = &self.shards[self.rng.below(self.shards.len())];
            let len = shard.steps.len();
            let take = cfg.steps_per_segment.clamp(1, len);
            let start = self.rng.below(len - take + 1);
            steps += take as u64;
            shards.push(shard.clone());
            ranges.push(start..start + take);
        }
        let budget = cfg.max_reuse * self.counters.steps_received as f64;
        if (self.counters.steps_drawn + steps) as f64 > budget {
            return None;
        }
        self.counters.steps_drawn += steps;
        Some(Draw { shards, ranges })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_are_seen_once_and_old_ones_count_as_resends() {
        let mut s = SeenSequences::default();
        assert!(s.insert(5));
        assert!(!s.insert(5));
        assert!(s.insert(3), "an earlier number not seen yet is new");
        assert!(!s.insert(3));
        assert!(s.insert(5 + DEDUP_WINDOW * 2));
        assert!(!s.insert(4), "far below the highest: a resend");
        assert!(s.recent.len() <= 2, "the window is pruned: {:?}", s.recent);
    }
}
