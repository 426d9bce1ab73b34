//! The replay: the validated shards, behind one lock. Ingest streams insert (and hear back
//! whether a shard was new or a resend), the trainer thread takes the segments of the next
//! batch, and status readers copy its counters. Each of them holds the lock for a few
//! microseconds of bookkeeping; no image is copied and no shard freed under it. (It was an
//! actor; trading the hand-off of every shard to its task, and of the answer back, for this
//! lock raised intake from about 0.75 to 0.82 of a bare tonic stream, docs/benchmarks.md.)
//!
//! De-duplication is by (worker id, incarnation, sequence). Each worker process draws a
//! random incarnation when it starts, numbers its shards one by one from 1 and resends only
//! what was not acked, so per sender the replay remembers the highest sequence seen and
//! every sequence within `DEDUP_WINDOW` below it; anything older counts as a resend too.
//! The window is what a worker can hold back: at most `MAX_UNACKED_SHARDS` unacked and as
//! many again queued for its uplink, plus one numbered shard per rollout thread waiting to
//! be queued, so no shard a worker still holds is that far below the newest it sent.
//! A restarted worker, or a second process under the same id, is another sender: its
//! shards are never taken for resends. Two incarnations of one id sending in turn are
//! reported (a warning and `worker_id_conflicts`), since ids are meant to be unique. Senders
//! silent for `DEDUP_RETENTION` are forgotten, so a fleet of short-lived pods does not grow
//! the table without end. The table goes into every checkpoint, so a restarted learner
//! still knows what it trained on; at a clean stop the shards held are saved with the table
//! taken under the same lock (`snapshot`, `saved_replay`) and put back at start (`restore`).
//!
//! Memory is capped: the oldest shards leave first. Reuse is capped as well: the trainer
//! may draw at most `max_reuse` times as many steps as have arrived, which keeps training
//! close to on-policy and makes a trainer that outruns its workers wait (and count it).
//!
//! With a rate limit (`RateLimit`, Reverb's `SampleToInsertRatio`) the ratio of steps drawn
//! to steps received is held within a band both ways: a draw that would run more than the
//! band ahead of `samples_per_insert` × received waits for fresh steps, and an ingest
//! stream waits before reading its next shard while received steps run more than the band
//! ahead of what was drawn, so the worker's window of unacked shards fills and it blocks.
//! Nothing is dropped: a held shard is read once the trainer has drawn. Every draw wakes
//! the held streams, and `release` (the trainer has stopped) lets them all through for good.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use neonav_env::rng::Rng;
use neonav_model::recipe::RateLimit;
use serde::{Deserialize, Serialize};
use tokio::sync::Notify;

use crate::validate::ValidShard;

/// Sequences this far below a worker's highest are taken as resends without lookup: more
/// than any worker can still hold unsent or unacked (see the module doc).
pub const DEDUP_WINDOW: u64 =
    (2 * neonav_proto::MAX_UNACKED_SHARDS + neonav_proto::MAX_ROLLOUT_THREADS) as u64;

/// A sender silent this long is dropped from the de-duplication table. Resends come within
/// seconds of a reconnect; a day covers any partition a worker survives.
pub const DEDUP_RETENTION: std::time::Duration = std::time::Duration::from_secs(24 * 3600);

/// Inserts between sweeps of the table for silent senders.
const SWEEP_EVERY: u64 = 1024;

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
    /// Holds the ratio of steps drawn to steps received within a band (none: intake is
    /// not held back).
    #[serde(default)]
    pub rate_limit: Option<RateLimit>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity_bytes: 512 << 20,
            segments_per_batch: 6,
            steps_per_segment: 10,
            min_shards: 6,
            max_reuse: 4.0,
            rate_limit: None,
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
    /// Shards from an incarnation of a worker id after another incarnation of that id had
    /// begun sending: two live processes share the id.
    pub worker_id_conflicts: u64,
    /// Times an ingest stream waited for the trainer before reading a shard, and the
    /// seconds all of them waited (the rate limiter holding workers).
    #[serde(default)]
    pub ingest_holds: u64,
    #[serde(default)]
    pub ingest_held_s: f64,
    /// Shards and steps put back at start from the replay saved at the last clean stop
    /// (`saved_replay`): held, and drawn from, like the steps received.
    #[serde(default)]
    pub shards_restored: u64,
    #[serde(default)]
    pub steps_restored: u64,
}

impl ReplayCounters {
    /// Steps that came into the replay, over the network or restored: what reuse and the
    /// rate limit measure draws against.
    fn steps_in(&self) -> u64 {
        self.steps_received + self.steps_restored
    }
}

/// Per sender: the highest sequence seen and the recent ones.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SeenSequences {
    pub highest: u64,
    pub recent: BTreeSet<u64>,
    /// When the sender was last heard from (seconds since the Unix epoch; 0 in tables
    /// written before it was kept, which count from the learner's start).
    #[serde(default)]
    pub last_seen_s: u64,
}

/// The table's key for a sender: the worker id, and its incarnation after a `#` (none
/// for incarnation 0, which is also how tables written before incarnations read).
pub fn sender_key(worker_id: &str, incarnation: u64) -> String {
    if incarnation == 0 {
        worker_id.to_string()
    } else {
        format!("{worker_id}#{incarnation}")
    }
}

fn now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl SeenSequences {
    /// Records `seq`; false when it was seen before.
    fn insert(&mut self, seq: u64) -> bool {
        let below_window = self
            .highest
            .checked_sub(DEDUP_WINDOW)
            .is_some_and(|floor| seq <= floor);
        if below_window || self.recent.contains(&seq) {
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

/// The handle everyone holds: ingest streams, the trainer thread, status readers.
#[derive(Clone)]
pub struct ReplayHandle {
    replay: Arc<Mutex<Replay>>,
    /// Woken at every draw and at `release`: what held ingest streams wait on.
    room: Arc<Notify>,
    /// The config has a rate limit (fixed at construction): without one an ingest stream
    /// never takes the lock to ask for room.
    limited: bool,
}

impl ReplayHandle {
    pub fn new(config: ReplayConfig, dedup: DedupTable, seed: u64) -> Self {
        let counters = ReplayCounters {
            capacity_bytes: config.capacity_bytes as u64,
            ..Default::default()
        };
        Self {
            replay: Arc::new(Mutex::new(Replay::new(config, dedup, seed, counters))),
            room: Arc::new(Notify::new()),
            limited: config.rate_limit.is_some(),
        }
    }

    /// Whether an ingest stream may read its next shard now.
    pub fn has_room(&self) -> bool {
        !self.limited || self.lock().has_room()
    }

    /// Waits until an ingest stream may read its next shard (at once without a rate
    /// limit), counting the wait.
    pub async fn wait_for_room(&self) {
        if !self.limited {
            return;
        }
        let mut started: Option<Instant> = None;
        loop {
            // Registered before the check, so a draw between the two is not missed.
            let woken = self.room.notified();
            tokio::pin!(woken);
            woken.as_mut().enable();
            if self.has_room() {
                break;
            }
            started.get_or_insert_with(Instant::now);
            woken.await;
        }
        if let Some(started) = started {
            let mut replay = self.lock();
            replay.counters.ingest_holds += 1;
            replay.counters.ingest_held_s += started.elapsed().as_secs_f64();
        }
    }

    /// Lets every ingest stream through from now on: the trainer has stopped, and nothing
    /// will draw again.
    pub fn release(&self) {
        self.lock().released = true;
        self.room.notify_waiters();
    }

    fn lock(&self) -> MutexGuard<'_, Replay> {
        // Every update leaves the replay consistent before the next can fail, so one that
        // panicked midway poisons nothing worth refusing service over.
        self.replay
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Stores a validated shard, or recognises a resend. The shards it evicts are freed
    /// after the lock is released.
    pub fn insert(&self, shard: ValidShard) -> Insertion {
        // The guard is a temporary of this statement; `_evicted` lives to the end of the
        // function, so the evicted shards are freed after the lock is released.
        let (insertion, _evicted) = self.lock().insert(shard);
        insertion
    }

    pub fn count_rejected(&self) {
        self.lock().counters.shards_rejected += 1;
    }

    /// The next batch's segments, or `None` while there is not enough fresh data.
    pub fn draw(&self) -> Option<Draw> {
        let draw = self.lock().draw();
        if draw.is_some() {
            self.room.notify_waiters();
        }
        draw
    }

    /// The whole de-duplication table: every sequence received.
    pub fn dedup(&self) -> DedupTable {
        self.snapshot().0
    }

    /// The table a checkpoint keeps: every sequence received, less those of the shards held
    /// and never drawn. A learner that resumes from the checkpoint alone (after a SIGKILL;
    /// a clean stop saves the replay with the whole table) no longer has those, so a resend
    /// of one is taken as new: the table never answers Duplicate for a shard that is neither
    /// trained nor kept. (One drawn, or retired for room, may be answered Duplicate.)
    pub fn dedup_for_checkpoint(&self) -> DedupTable {
        let (seen, undrawn) = {
            let replay = self.lock();
            let undrawn: Vec<Arc<ValidShard>> = replay
                .shards
                .iter()
                .zip(&replay.drawn)
                .filter(|(_, drawn)| !**drawn)
                .map(|(shard, _)| Arc::clone(shard))
                .collect();
            (replay.seen_snapshot(), undrawn)
        };
        let mut table = table_of(seen);
        for shard in undrawn {
            if let Some(seen) = table.get_mut(&sender_key(&shard.worker_id, shard.incarnation)) {
                seen.recent.remove(&shard.sequence);
            }
        }
        table
    }

    pub fn counters(&self) -> ReplayCounters {
        self.lock().counters
    }

    /// What the replay holds and the de-duplication table, taken under one lock so that
    /// they agree (every shard held is in the table): what a clean stop saves. Under the
    /// lock it only takes references (an insert after it copies that one sender's sequences
    /// before changing them); the table is built after the lock is released.
    pub fn snapshot(&self) -> (DedupTable, Vec<Arc<ValidShard>>) {
        let (seen, shards) = {
            let replay = self.lock();
            let shards: Vec<Arc<ValidShard>> = replay.shards.iter().cloned().collect();
            (replay.seen_snapshot(), shards)
        };
        (table_of(seen), shards)
    }

    /// Puts back shards saved at a clean stop, oldest first, without asking the
    /// de-duplication table: the table they were saved with, which the replay was made
    /// with, has them all.
    pub fn restore(&self, shards: Vec<ValidShard>) {
        let _evicted = self.lock().restore(shards);
    }
}

/// A table from the senders' shared sequences, copied out of the lock.
fn table_of(seen: Vec<(String, Arc<SeenSequences>)>) -> DedupTable {
    seen.into_iter()
        .map(|(key, seen)| (key, SeenSequences::clone(&seen)))
        .collect()
}

struct Replay {
    config: ReplayConfig,
    shards: VecDeque<Arc<ValidShard>>,
    /// Per shard held, whether a batch has drawn it.
    drawn: VecDeque<bool>,
    /// Shared with the snapshots `dedup` takes, and copied on the next write after one.
    seen: HashMap<String, Arc<SeenSequences>>,
    /// Per worker id, the incarnation that began sending last, to notice two at once.
    newest_incarnation: HashMap<String, u64>,
    inserts: u64,
    counters: ReplayCounters,
    rng: Rng,
    /// The trainer has stopped: the rate limiter holds no one.
    released: bool,
}

impl Replay {
    fn new(config: ReplayConfig, dedup: DedupTable, seed: u64, counters: ReplayCounters) -> Self {
        let now = now_s();
        Replay {
            config,
            shards: VecDeque::new(),
            drawn: VecDeque::new(),
            seen: dedup
                .into_iter()
                .map(|(key, mut seen)| {
                    if seen.last_seen_s == 0 {
                        seen.last_seen_s = now;
                    }
                    (key, Arc::new(seen))
                })
                .collect(),
            newest_incarnation: HashMap::new(),
            inserts: 0,
            counters,
            rng: Rng::new(seed),
            released: false,
        }
    }

    /// Each sender's sequences, shared: copied on the next write to that sender.
    fn seen_snapshot(&self) -> Vec<(String, Arc<SeenSequences>)> {
        self.seen
            .iter()
            .map(|(key, seen)| (key.clone(), Arc::clone(seen)))
            .collect()
    }

    fn restore(&mut self, shards: Vec<ValidShard>) -> Vec<Arc<ValidShard>> {
        for shard in shards {
            let c = &mut self.counters;
            c.shards_restored += 1;
            c.steps_restored += shard.steps.len() as u64;
            self.hold(shard);
        }
        self.evict()
    }

    /// Adds a shard to what the replay holds.
    fn hold(&mut self, shard: ValidShard) {
        let c = &mut self.counters;
        c.shards_held += 1;
        c.steps_held += shard.steps.len() as u64;
        c.bytes_held += shard.bytes as u64;
        self.shards.push_back(Arc::new(shard));
        self.drawn.push_back(false);
    }

    /// The oldest shards, removed until the rest fit the capacity (the newest always stays).
    fn evict(&mut self) -> Vec<Arc<ValidShard>> {
        let mut evicted = Vec::new();
        while self.counters.bytes_held > self.config.capacity_bytes as u64 && self.shards.len() > 1
        {
            evicted.extend(self.remove_oldest());
        }
        evicted
    }

    /// Takes the oldest shard out of what the replay holds.
    fn remove_oldest(&mut self) -> Option<Arc<ValidShard>> {
        let old = self.shards.pop_front()?;
        self.drawn.pop_front();
        let c = &mut self.counters;
        c.shards_held -= 1;
        c.steps_held -= old.steps.len() as u64;
        c.bytes_held -= old.bytes as u64;
        Some(old)
    }

    /// Steps received beyond what the rate limit's target ratio has had drawn (negative
    /// when training runs ahead); `None` without a limit.
    fn intake_lead(&self) -> Option<(f64, RateLimit)> {
        let limit = self.config.rate_limit?;
        let c = &self.counters;
        let lead = limit.samples_per_insert * c.steps_in() as f64 - c.steps_drawn as f64;
        Some((lead, limit))
    }

    /// Intake waits while it runs more than the band ahead, except until the replay holds
    /// enough to train from at all, and once the trainer has stopped.
    fn has_room(&self) -> bool {
        match self.intake_lead() {
            None => true,
            Some(_) if self.released || self.shards.len() < self.config.min_shards.max(1) => true,
            Some((lead, limit)) => lead <= limit.tolerance_steps,
        }
    }

    /// Notes which incarnation of its id `shard` comes from, and reports a second live one.
    fn check_identity(&mut self, shard: &ValidShard, first_from_sender: bool) {
        let newest = self
            .newest_incarnation
            .entry(shard.worker_id.clone())
            .or_insert(shard.incarnation);
        if *newest == shard.incarnation {
            return;
        }
        if first_from_sender {
            // A restart, or the second of two processes starting: newest from now on.
            *newest = shard.incarnation;
        } else {
            // An older incarnation still sends after a newer one began: both are alive.
            self.counters.worker_id_conflicts += 1;
            if self.counters.worker_id_conflicts.is_power_of_two() {
                tracing::warn!(worker = %shard.worker_id, incarnations = ?(shard.incarnation, *newest), conflicts = self.counters.worker_id_conflicts, "two worker processes use one id; their shards are kept apart, but ids should be unique");
            }
        }
    }

    /// Forgets senders silent for longer than `DEDUP_RETENTION`, and the ids whose newest
    /// incarnation is among them.
    fn sweep(&mut self, now: u64) {
        let retention = DEDUP_RETENTION.as_secs();
        self.seen
            .retain(|_, seen| now.saturating_sub(seen.last_seen_s) <= retention);
        let seen = &self.seen;
        self.newest_incarnation
            .retain(|id, incarnation| seen.contains_key(&sender_key(id, *incarnation)));
    }

    /// What became of `shard`, and the shards it evicted: the caller drops them once it
    /// has let go of the replay.
    fn insert(&mut self, shard: ValidShard) -> (Insertion, Vec<Arc<ValidShard>>) {
        let now = now_s();
        self.inserts += 1;
        if self.inserts.is_multiple_of(SWEEP_EVERY) {
            self.sweep(now);
        }
        let key = sender_key(&shard.worker_id, shard.incarnation);
        let first_from_sender = !self.seen.contains_key(&key);
        self.check_identity(&shard, first_from_sender);
        let seen = Arc::make_mut(self.seen.entry(key).or_default());
        seen.last_seen_s = now;
        if !seen.insert(shard.sequence) {
            self.counters.shards_duplicate += 1;
            return (Insertion::Duplicate, Vec::new());
        }
        let c = &mut self.counters;
        c.shards_accepted += 1;
        c.steps_received += shard.steps.len() as u64;
        self.hold(shard);
        (Insertion::Accepted, self.evict())
    }

    fn draw(&mut self) -> Option<Draw> {
        let cfg = self.config;
        if self.shards.len() < cfg.min_shards.max(1) {
            return None;
        }
        let queue = cfg.rate_limit.is_some_and(|limit| limit.queue);
        let picked = if queue {
            self.oldest_undrawn(cfg.segments_per_batch)?
        } else {
            (0..cfg.segments_per_batch)
                .map(|_| self.rng.below(self.shards.len()))
                .collect()
        };
        let mut shards = Vec::with_capacity(cfg.segments_per_batch);
        let mut ranges = Vec::with_capacity(cfg.segments_per_batch);
        let mut steps = 0u64;
        for &at in &picked {
            let shard = &self.shards[at];
            let len = shard.steps.len();
            let take = cfg.steps_per_segment.clamp(1, len);
            // A queue trains every step of a shard once: from its start.
            let start = if queue {
                0
            } else {
                self.rng.below(len - take + 1)
            };
            steps += take as u64;
            shards.push(shard.clone());
            ranges.push(start..start + take);
        }
        let budget = cfg.max_reuse * self.counters.steps_in() as f64;
        if (self.counters.steps_drawn + steps) as f64 > budget {
            return None;
        }
        // With a rate limit a draw may not run more than the band ahead of the target.
        if let Some((lead, limit)) = self.intake_lead()
            && lead - (steps as f64) < -limit.tolerance_steps
        {
            return None;
        }
        self.counters.steps_drawn += steps;
        for at in picked {
            self.drawn[at] = true;
        }
        if queue {
            self.let_go_of_drawn();
        }
        Some(Draw { shards, ranges })
    }

    /// The indices of the `n` oldest shards no batch has drawn, or `None` while fewer wait.
    fn oldest_undrawn(&self, n: usize) -> Option<Vec<usize>> {
        let picked: Vec<usize> = (0..self.shards.len())
            .filter(|&at| !self.drawn[at])
            .take(n)
            .collect();
        (picked.len() == n).then_some(picked)
    }

    /// Removes the oldest shards while they have been drawn: a queue trains each once, and
    /// the room goes to fresh ones (the draw holds its own references).
    fn let_go_of_drawn(&mut self) {
        while self.drawn.front() == Some(&true) {
            self.remove_oldest();
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn replay() -> Replay {
        Replay::new(
            ReplayConfig::default(),
            DedupTable::new(),
            0,
            ReplayCounters::default(),
        )
    }

    /// An empty shard of one 1×1 observation's size from `worker_id`, acted by the expert.
    pub(crate) fn shard(worker_id: &str, incarnation: u64, sequence: u64) -> ValidShard {
        ValidShard {
            worker_id: worker_id.into(),
            incarnation,
            sequence,
            policy_version: 0,
            scene: "s".into(),
            resolution: neonav_env::scene::Resolution {
                width: 1,
                height: 1,
            },
            max_depth_m: 1.0,
            observations: Vec::new(),
            steps: Vec::new(),
            payload: bytes::Bytes::new(),
            bytes: 0,
        }
    }

    /// `shard` holding `steps` steps (all alike; the replay reads only their count).
    fn shard_of_steps(worker_id: &str, sequence: u64, steps: usize) -> ValidShard {
        let step = neonav_model::training::rollouts::Step {
            scene: 0,
            panorama: [0; 4],
            target_view: 0,
            next_view: 0,
            label: neonav_env::Action::Forward,
            previous: None,
            collision: [false; neonav_env::NUM_ACTIONS],
            stop: false,
            distance: 3,
            executed: neonav_env::Action::Forward,
            episode_start: true,
            memory: None,
            progress: 1,
            behaviour: None,
        };
        ValidShard {
            steps: vec![step; steps],
            ..shard(worker_id, 1, sequence)
        }
    }

    #[test]
    fn restored_shards_are_held_drawn_from_and_their_resends_are_duplicates() {
        let config = ReplayConfig {
            segments_per_batch: 2,
            steps_per_segment: 2,
            min_shards: 2,
            max_reuse: 1.0,
            ..ReplayConfig::default()
        };
        let before = ReplayHandle::new(config, DedupTable::new(), 0);
        for sequence in 1..=3 {
            assert_eq!(
                before.insert(shard_of_steps("w", sequence, 2)),
                Insertion::Accepted
            );
        }
        let (table, held) = before.snapshot();
        assert_eq!(held.len(), 3);
        assert_eq!(table, before.dedup());
        // A learner started from what was saved: nothing received yet, all of it held.
        let after = ReplayHandle::new(config, table, 0);
        after.restore(held.iter().map(|s| ValidShard::clone(s)).collect());
        let c = after.counters();
        assert_eq!((c.shards_restored, c.steps_restored), (3, 6));
        assert_eq!((c.shards_held, c.steps_held), (3, 6));
        assert_eq!(c.shards_accepted, 0);
        // Up to max_reuse (1) times the six restored steps may be drawn: one batch of 4.
        assert!(after.draw().is_some(), "restored steps are drawn from");
        assert!(
            after.draw().is_none(),
            "and count against reuse like received ones"
        );
        assert_eq!(
            after.insert(shard_of_steps("w", 2, 2)),
            Insertion::Duplicate,
            "a resend of a restored shard"
        );
        assert_eq!(after.insert(shard_of_steps("w", 4, 2)), Insertion::Accepted);
    }

    #[test]
    fn a_checkpoints_table_leaves_out_the_shards_held_and_never_drawn() {
        let config = ReplayConfig {
            segments_per_batch: 1,
            steps_per_segment: 1,
            min_shards: 1,
            ..ReplayConfig::default()
        };
        let replay = ReplayHandle::new(config, DedupTable::new(), 0);
        for sequence in 1..=3 {
            replay.insert(shard_of_steps("w", sequence, 1));
        }
        let drawn = replay.draw().unwrap().shards[0].sequence;
        let table = replay.dedup_for_checkpoint();
        let recent = &table[&sender_key("w", 1)].recent;
        assert_eq!(recent.iter().copied().collect::<Vec<_>>(), vec![drawn]);
        assert_eq!(
            replay.dedup()[&sender_key("w", 1)].recent.len(),
            3,
            "all received"
        );
        // Resumed from that checkpoint alone: what was trained is a resend, the rest new.
        let resumed = ReplayHandle::new(config, table, 0);
        for sequence in 1..=3 {
            let want = if sequence == drawn {
                Insertion::Duplicate
            } else {
                Insertion::Accepted
            };
            assert_eq!(resumed.insert(shard_of_steps("w", sequence, 1)), want);
        }
    }

    /// A limit of `samples_per_insert` within `tolerance_steps`, on batches of 4 shards of
    /// up to 2 steps each.
    fn limited(samples_per_insert: f64, tolerance_steps: f64) -> ReplayConfig {
        ReplayConfig {
            segments_per_batch: 4,
            steps_per_segment: 2,
            min_shards: 4,
            max_reuse: 100.0,
            rate_limit: Some(RateLimit {
                samples_per_insert,
                tolerance_steps,
                queue: false,
            }),
            ..ReplayConfig::default()
        }
    }

    #[test]
    fn the_rate_limit_holds_the_ratio_within_its_band_whichever_side_is_faster() {
        // Shards of 3 steps (1.5 of target each), batches of 8 steps: 10 shards a draw is
        // intake faster than training, 5 draws a shard training faster than intake.
        let (tolerance, shard_steps, batch_steps) = (20.0, 3.0, 8.0);
        for (inserts_per_draw, draws_per_insert) in [(10, 1), (1, 5)] {
            let mut r = Replay::new(
                limited(0.5, tolerance),
                DedupTable::new(),
                3,
                ReplayCounters::default(),
            );
            let mut sequence = 0;
            let (mut held, mut refused) = (0, 0);
            for _ in 0..2_000 {
                for _ in 0..inserts_per_draw {
                    if r.has_room() {
                        sequence += 1;
                        r.insert(shard_of_steps("w", sequence, 3));
                    } else {
                        held += 1;
                    }
                }
                for _ in 0..draws_per_insert {
                    if r.draw().is_none() {
                        refused += 1;
                    }
                }
                if r.shards.len() >= 4 {
                    let (lead, _) = r.intake_lead().unwrap();
                    // A shard read just inside the band, or a draw just inside it, may end
                    // up to its own size beyond it.
                    assert!(
                        lead <= tolerance + 0.5 * shard_steps && lead >= -tolerance - batch_steps,
                        "lead {lead} outside the band ({inserts_per_draw}:{draws_per_insert})"
                    );
                }
            }
            let c = r.counters;
            let ratio = c.steps_drawn as f64 / c.steps_received as f64;
            assert!((ratio - 0.5).abs() < 0.05, "ratio {ratio}");
            if inserts_per_draw > 1 {
                assert!(held > 5_000, "fast intake is held: {held}");
            } else {
                assert!(refused > 1_000, "a fast trainer waits: {refused}");
            }
        }
    }

    #[test]
    fn a_queue_trains_every_step_once_oldest_first_and_lets_drawn_shards_go() {
        let mut config = limited(1.0, 100.0);
        config.rate_limit = config.rate_limit.map(|l| RateLimit { queue: true, ..l });
        let mut r = Replay::new(config, DedupTable::new(), 0, ReplayCounters::default());
        // Shards of 1 and 2 steps alternating: 10 shards, 15 steps.
        for sequence in 1..=10 {
            r.insert(shard_of_steps("w", sequence, 1 + (sequence as usize % 2)));
        }
        let mut drawn = Vec::new();
        while let Some(draw) = r.draw() {
            for (shard, range) in draw.shards.iter().zip(&draw.ranges) {
                assert_eq!(*range, 0..shard.steps.len(), "every step of the shard");
                drawn.push(shard.sequence);
            }
        }
        // Two batches of 4 shards, the oldest first; the 2 left are fewer than a batch.
        assert_eq!(drawn, (1..=8).collect::<Vec<u64>>());
        assert_eq!(r.counters.shards_held, 2);
        assert_eq!(r.counters.steps_held, 3, "shards 9 (2 steps) and 10 (1)");
        assert_eq!(r.shards.front().map(|s| s.sequence), Some(9));
        assert_eq!(r.counters.steps_drawn + r.counters.steps_held, 15);
        // Two more make a batch again: 9, 10, 11, 12.
        for sequence in 11..=12 {
            r.insert(shard_of_steps("w", sequence, 1));
        }
        let next: Vec<u64> = r
            .draw()
            .unwrap()
            .shards
            .iter()
            .map(|s| s.sequence)
            .collect();
        assert_eq!(next, vec![9, 10, 11, 12]);
        assert_eq!(r.counters.shards_held, 0);
    }

    #[tokio::test]
    async fn a_held_stream_waits_for_a_draw_and_a_stopped_trainer_releases_it() {
        let replay = ReplayHandle::new(limited(1.0, 4.0), DedupTable::new(), 0);
        let mut sequence = 0;
        let mut fill = |replay: &ReplayHandle| {
            while replay.has_room() {
                sequence += 1;
                replay.insert(shard_of_steps("w", sequence, 2));
            }
        };
        fill(&replay);
        let waiting = tokio::spawn({
            let replay = replay.clone();
            async move { replay.wait_for_room().await }
        });
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        assert!(!waiting.is_finished(), "held while intake runs ahead");
        assert!(replay.draw().is_some());
        tokio::time::timeout(std::time::Duration::from_secs(5), waiting)
            .await
            .expect("a draw lets it read on")
            .unwrap();
        fill(&replay);
        let waiting = tokio::spawn({
            let replay = replay.clone();
            async move { replay.wait_for_room().await }
        });
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        assert!(!waiting.is_finished());
        replay.release();
        tokio::time::timeout(std::time::Duration::from_secs(5), waiting)
            .await
            .expect("a stopped trainer releases it")
            .unwrap();
        assert!(replay.has_room(), "and every later one");
        let c = replay.counters();
        assert_eq!(c.ingest_holds, 2);
        assert!(c.ingest_held_s >= 0.09, "{}", c.ingest_held_s);
    }

    #[test]
    fn incarnations_of_one_id_are_kept_apart_and_two_live_ones_are_reported() {
        let mut r = replay();
        assert_eq!(r.insert(shard("w", 7, 1)).0, Insertion::Accepted);
        assert_eq!(
            r.insert(shard("w", 7, 1)).0,
            Insertion::Duplicate,
            "a resend"
        );
        // A restart under the same name numbers from 1 again: new data, not resends.
        assert_eq!(r.insert(shard("w", 8, 1)).0, Insertion::Accepted);
        assert_eq!(r.insert(shard("w", 8, 2)).0, Insertion::Accepted);
        assert_eq!(
            r.counters.worker_id_conflicts, 0,
            "a restart is no conflict"
        );
        // The first incarnation sends again: two processes share the id.
        assert_eq!(r.insert(shard("w", 7, 2)).0, Insertion::Accepted);
        assert_eq!(r.counters.worker_id_conflicts, 1);
        assert_eq!(r.counters.shards_accepted, 4);
        assert_eq!(r.counters.shards_duplicate, 1);
    }

    #[test]
    fn inserts_from_many_threads_are_each_answered_and_memory_stays_capped() {
        let config = ReplayConfig {
            capacity_bytes: 1000,
            ..ReplayConfig::default()
        };
        let replay = ReplayHandle::new(config, DedupTable::new(), 0);
        std::thread::scope(|scope| {
            for w in 0..4 {
                let replay = replay.clone();
                scope.spawn(move || {
                    let id = format!("w{w}");
                    for sequence in 1..=100 {
                        let s = ValidShard {
                            bytes: 100,
                            ..shard(&id, 1, sequence)
                        };
                        assert_eq!(replay.insert(s), Insertion::Accepted);
                    }
                    let resend = ValidShard {
                        bytes: 100,
                        ..shard(&id, 1, 100)
                    };
                    assert_eq!(replay.insert(resend), Insertion::Duplicate);
                });
            }
        });
        let c = replay.counters();
        assert_eq!((c.shards_accepted, c.shards_duplicate), (400, 4));
        assert_eq!(
            (c.shards_held, c.bytes_held),
            (10, 1000),
            "the newest ten of 100 B"
        );
        let table = replay.dedup();
        assert_eq!(table.len(), 4);
        assert!(table.values().all(|seen| seen.highest == 100));
    }

    #[test]
    fn a_senders_table_holds_no_more_than_the_window() {
        // The furthest below its newest that a worker can still send a shard from.
        let lag = (2 * neonav_proto::MAX_UNACKED_SHARDS + neonav_proto::MAX_ROLLOUT_THREADS) as u64;
        let mut s = SeenSequences::default();
        for seq in 1..=3 * lag {
            assert!(s.insert(seq));
        }
        assert!(
            s.recent.len() as u64 <= lag + 1,
            "{} sequences kept",
            s.recent.len()
        );
        assert!(
            !s.insert(2 * lag + 1),
            "a resend that far back is recognised"
        );
    }

    #[test]
    fn a_checkpoints_table_shares_the_senders_until_they_change() {
        let replay = ReplayHandle::new(ReplayConfig::default(), DedupTable::new(), 0);
        for sequence in 1..=5 {
            replay.insert(shard("w", 1, sequence));
        }
        let snapshot = replay.lock().seen_snapshot();
        let shared = |replay: &ReplayHandle| {
            Arc::ptr_eq(&snapshot[0].1, &replay.lock().seen[&sender_key("w", 1)])
        };
        assert!(shared(&replay), "no copy of the sequences under the lock");
        replay.insert(shard("w", 1, 6));
        assert!(!shared(&replay), "the next insert copies before it writes");
        assert_eq!(snapshot[0].1.highest, 5, "the snapshot is as it was taken");
        assert_eq!(replay.dedup()[&sender_key("w", 1)].highest, 6);
    }

    #[test]
    fn sequences_near_the_top_of_the_range_do_not_overflow() {
        let mut s = SeenSequences::default();
        assert!(s.insert(u64::MAX));
        assert!(!s.insert(u64::MAX));
        assert!(s.insert(u64::MAX - 1), "within the window");
        assert!(!s.insert(1), "far below the highest: a resend");
    }

    #[test]
    fn senders_silent_past_the_retention_are_forgotten_and_old_tables_load() {
        let mut r = replay();
        r.insert(shard("old", 1, 1));
        r.insert(shard("fresh", 2, 1));
        let now = now_s();
        Arc::make_mut(r.seen.get_mut(&sender_key("old", 1)).unwrap()).last_seen_s =
            now - DEDUP_RETENTION.as_secs() - 1;
        r.sweep(now);
        let left: Vec<&String> = r.seen.keys().collect();
        assert_eq!(left, vec![&sender_key("fresh", 2)]);
        let ids: Vec<&String> = r.newest_incarnation.keys().collect();
        assert_eq!(ids, vec!["fresh"], "the silent id is forgotten too");
        // A table from before incarnations and last-seen times: its senders count from now.
        let mut table = DedupTable::new();
        table.insert(
            "w".into(),
            SeenSequences {
                highest: 5,
                recent: [5].into(),
                last_seen_s: 0,
            },
        );
        let mut loaded = Replay::new(ReplayConfig::default(), table, 0, ReplayCounters::default());
        assert!(loaded.seen["w"].last_seen_s >= now);
        assert_eq!(loaded.insert(shard("w", 0, 5)).0, Insertion::Duplicate);
    }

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
