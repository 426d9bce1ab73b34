//! The uplink: an actor that owns the connection to the learner. Rollout threads hand it
//! shards through a bounded channel; it keeps every shard until the learner acks it, and
//! when the stream breaks it reconnects with exponential backoff and jitter and resends
//! what was not acked (the learner drops any duplicate by worker id and sequence). At most
//! `window` shards are unacked at once, so a slow learner slows the rollouts instead of
//! growing memory. A stream that takes longer than `OPEN_DEADLINE` to open, or that holds
//! unacked shards for `ack_deadline` without an ack, counts as broken: a link that died
//! silently (HTTP/2 keepalive catches most) or a learner that stopped taking shards must not
//! hold the worker forever.

use std::collections::VecDeque;
use std::time::Duration;

use neonav_env::rng::Rng;
use neonav_proto::v1::{AckStatus, Shard, ShardAck};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UplinkConfig {
    /// Unacked shards in flight, at most.
    pub window: usize,
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    /// With shards unacked, the longest wait for the next ack before reconnecting.
    pub ack_deadline: Duration,
}

impl Default for UplinkConfig {
    fn default() -> Self {
        Self {
            window: 32,
            backoff_initial: Duration::from_millis(100),
            // Short enough that a healed link carries shards again within seconds.
            backoff_max: Duration::from_secs(2),
            ack_deadline: Duration::from_secs(15),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UplinkCounters {
    /// Shards handed to the uplink.
    pub queued: u64,
    pub accepted: u64,
    pub duplicate: u64,
    pub rejected: u64,
    /// Shards sent again after a reconnect.
    pub resent: u64,
    pub connects: u64,
    /// Unacked shards held now.
    pub pending: u64,
    /// Acks whose status settled nothing (kept and sent again).
    #[serde(default)]
    pub unsettled: u64,
}

/// Exponential backoff with full jitter.
struct Backoff {
    next: Duration,
    config: UplinkConfig,
    rng: Rng,
}

impl Backoff {
    fn reset(&mut self) {
        self.next = self.config.backoff_initial;
    }
    fn delay(&mut self) -> Duration {
        let d = self.next.mul_f64(0.5 + 0.5 * self.rng.unit());
        self.next = (self.next * 2).min(self.config.backoff_max);
        d
    }
}

pub struct Uplink {
    pub learner: neonav_proto::Remote,
    pub config: UplinkConfig,
    pub inbox: mpsc::Receiver<Shard>,
    pub counters: watch::Sender<UplinkCounters>,
    pub seed: u64,
}

/// Whether an ack settled its shard (see `Uplink::acked`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Settled {
    Yes,
    /// The status it carried.
    No(i32),
}

enum StreamEnd {
    /// The inbox closed and every shard was acked.
    Drained,
    /// The connection broke; reconnect and resend.
    Broken(String),
}

impl Uplink {
    /// Runs until the inbox closes and every shard it gave was acked (or rejected).
    pub async fn run(mut self) {
        let mut pending: VecDeque<Shard> = VecDeque::new();
        let mut counters = UplinkCounters::default();
        let mut inbox_open = true;
        let mut backoff = Backoff {
            next: self.config.backoff_initial,
            config: self.config,
            rng: Rng::new(self.seed),
        };
        let mut first_connect = true;
        loop {
            if !inbox_open && pending.is_empty() {
                return;
            }
            let end = match self.learner.learner().await {
                Ok(client) => {
                    counters.connects += 1;
                    if !first_connect {
                        counters.resent += pending.len() as u64;
                    }
                    first_connect = false;
                    self.counters.send_replace(counters);
                    self.stream(
                        client,
                        &mut pending,
                        &mut counters,
                        &mut inbox_open,
                        &mut backoff,
                    )
                    .await
                }
                Err(e) => StreamEnd::Broken(format!("cannot connect: {e}")),
            };
            match end {
                StreamEnd::Drained => return,
                StreamEnd::Broken(reason) => {
                    let delay = backoff.delay();
                    tracing::warn!(%reason, pending = pending.len(), retry_in_ms = delay.as_millis() as u64, "learner unreachable");
                    // Keep taking shards while waiting, up to the window.
                    let deadline = tokio::time::sleep(delay);
                    tokio::pin!(deadline);
                    loop {
                        tokio::select! {
                            _ = &mut deadline => break,
                            shard = self.inbox.recv(), if inbox_open && pending.len() < self.config.window => {
                                match shard {
                                    Some(s) => {
                                        if let Some(s) = Self::admit(s, &mut counters) {
                                            pending.push_back(s);
                                        }
                                    }
                                    None => inbox_open = false,
                                }
                                counters.pending = pending.len() as u64;
                                self.counters.send_replace(counters);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Counts a shard handed over and keeps it, unless no learner could ever take it: one
    /// over the message limit would break every stream it is resent on, forever.
    fn admit(shard: Shard, counters: &mut UplinkCounters) -> Option<Shard> {
        counters.queued += 1;
        let bytes = prost::Message::encoded_len(&shard);
        if bytes > neonav_proto::MAX_MESSAGE_BYTES {
            counters.rejected += 1;
            tracing::error!(
                sequence = shard.sequence,
                bytes,
                limit = neonav_proto::MAX_MESSAGE_BYTES,
                "a shard over the message limit is dropped, not sent"
            );
            return None;
        }
        Some(shard)
    }

    /// Settles the shard `ack` answers: accepted, a duplicate or rejected, it leaves the
    /// pending set. Any other status (unspecified, or one this worker does not know, such as
    /// a later learner's "retry later") settles nothing: the shard stays pending and
    /// `Unsettled` asks for a reconnect, after which it is sent again.
    fn acked(
        pending: &mut VecDeque<Shard>,
        ack: &ShardAck,
        counters: &mut UplinkCounters,
    ) -> Settled {
        let outcome = match AckStatus::try_from(ack.status) {
            Ok(AckStatus::Accepted) => {
                counters.accepted += 1;
                Settled::Yes
            }
            Ok(AckStatus::Duplicate) => {
                counters.duplicate += 1;
                Settled::Yes
            }
            Ok(AckStatus::Rejected) => {
                counters.rejected += 1;
                tracing::error!(sequence = ack.sequence, field = %ack.field, reason = %ack.message, "the learner rejected a shard");
                Settled::Yes
            }
            Ok(AckStatus::Unspecified) | Err(_) => {
                counters.unsettled += 1;
                tracing::warn!(sequence = ack.sequence, status = ack.status, reason = %ack.message, "an ack that settles nothing; the shard is kept and sent again");
                Settled::No(ack.status)
            }
        };
        if outcome == Settled::Yes
            && let Some(i) = pending
                .iter()
                .position(|s| s.sequence == ack.sequence && s.worker_id == ack.worker_id)
        {
            pending.remove(i);
        }
        counters.pending = pending.len() as u64;
        outcome
    }

    async fn stream(
        &mut self,
        mut client: neonav_proto::auth::Learner,
        pending: &mut VecDeque<Shard>,
        counters: &mut UplinkCounters,
        inbox_open: &mut bool,
        backoff: &mut Backoff,
    ) -> StreamEnd {
        let (out, out_rx) = mpsc::channel(self.config.window.max(1) + 1);
        for shard in pending.iter() {
            if out.try_send(shard.clone()).is_err() {
                return StreamEnd::Broken("resend queue full".into());
            }
        }
        let opening = client.push_shards(ReceiverStream::new(out_rx));
        let mut acks = match neonav_proto::opened(opening).await {
            Ok(Ok(r)) => r.into_inner(),
            Ok(Err(status)) => return StreamEnd::Broken(status.to_string()),
            Err(e) => return StreamEnd::Broken(format!("opening the stream: {e}")),
        };
        let mut last_ack = tokio::time::Instant::now();
        loop {
            if !*inbox_open && pending.is_empty() {
                return StreamEnd::Drained;
            }
            // Waiting counts only while something is unacked: an idle stream is healthy.
            if pending.is_empty() {
                last_ack = tokio::time::Instant::now();
            }
            let ack_deadline = tokio::time::sleep_until(last_ack + self.config.ack_deadline);
            tokio::select! {
                _ = ack_deadline, if !pending.is_empty() => {
                    return StreamEnd::Broken(format!(
                        "no ack for {} s with {} shards unacked",
                        self.config.ack_deadline.as_secs(),
                        pending.len()
                    ));
                }
                shard = self.inbox.recv(), if *inbox_open && pending.len() < self.config.window => {
                    match shard {
                        Some(s) => {
                            let Some(s) = Self::admit(s, counters) else { continue };
                            pending.push_back(s.clone());
                            counters.pending = pending.len() as u64;
                            if out.send(s).await.is_err() {
                                return StreamEnd::Broken("the request stream closed".into());
                            }
                        }
                        None => *inbox_open = false,
                    }
                }
                ack = acks.message() => match ack {
                    Ok(Some(ack)) => {
                        last_ack = tokio::time::Instant::now();
                        if let Settled::No(status) = Self::acked(pending, &ack, counters) {
                            self.counters.send_replace(*counters);
                            return StreamEnd::Broken(format!(
                                "ack status {status} settles nothing; resending after a pause"
                            ));
                        }
                        backoff.reset();
                    }
                    Ok(None) => return StreamEnd::Broken("the learner closed the stream".into()),
                    Err(status) => return StreamEnd::Broken(status.to_string()),
                }
            }
            self.counters.send_replace(*counters);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shard(sequence: u64) -> Shard {
        Shard {
            worker_id: "w".into(),
            sequence,
            ..Default::default()
        }
    }

    fn ack(sequence: u64, status: i32) -> ShardAck {
        ShardAck {
            worker_id: "w".into(),
            sequence,
            status,
            ..Default::default()
        }
    }

    #[test]
    fn an_ack_that_settles_nothing_keeps_its_shard_pending() {
        let mut pending: VecDeque<Shard> = (1..=3).map(shard).collect();
        let mut counters = UplinkCounters::default();
        for status in [AckStatus::Unspecified as i32, 7] {
            assert_eq!(
                Uplink::acked(&mut pending, &ack(2, status), &mut counters),
                Settled::No(status)
            );
            assert_eq!(pending.len(), 3, "status {status} keeps the shard");
        }
        assert_eq!(counters.unsettled, 2);
        for (sequence, status) in [
            (2, AckStatus::Accepted),
            (1, AckStatus::Duplicate),
            (3, AckStatus::Rejected),
        ] {
            let settled = Uplink::acked(&mut pending, &ack(sequence, status as i32), &mut counters);
            assert_eq!(settled, Settled::Yes);
        }
        assert!(pending.is_empty());
        assert_eq!(
            (counters.accepted, counters.duplicate, counters.rejected),
            (1, 1, 1)
        );
        assert_eq!(counters.pending, 0);
    }
}
