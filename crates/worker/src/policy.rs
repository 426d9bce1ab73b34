//! Policy snapshots from the learner: fetched in chunks, checked against their length and
//! SHA-256, and offered to the rollout threads through a watch channel. Every wait on the
//! learner has a deadline, so a link that died silently costs one failed poll, not the
//! follower.

use std::sync::Arc;
use std::time::Duration;

use neonav_model::config::NetworkConfig;
use neonav_proto::v1::{GetPolicyRequest, policy_chunk};
use sha2::{Digest, Sha256};
use tokio::sync::watch;

use crate::error::{Result, WorkerError};

/// The longest wait for the next chunk of a snapshot once it has started.
const CHUNK_DEADLINE: Duration = Duration::from_secs(30);

/// Larger snapshots are refused before any memory is reserved for them: the size comes
/// from the learner, and a policy is megabytes.
const MAX_POLICY_BYTES: u64 = 2 * 1024 * 1024 * 1024;

/// A policy as the rollout threads need it.
#[derive(Debug, Clone)]
pub struct FetchedPolicy {
    pub version: u64,
    pub network: NetworkConfig,
    pub weights: Vec<u8>,
}

/// The newest snapshot if it is above `newer_than`, `None` when the learner has nothing newer.
pub async fn fetch(
    client: &mut neonav_proto::auth::Learner,
    newer_than: u64,
) -> Result<Option<FetchedPolicy>> {
    let mut stream = neonav_proto::opened(client.get_policy(GetPolicyRequest { newer_than }))
        .await
        .map_err(|e| WorkerError::Learner(format!("policy: {e}")))?
        .map_err(|s| WorkerError::Learner(s.to_string()))?
        .into_inner();
    let mut next = async || {
        neonav_proto::next_within(&mut stream, CHUNK_DEADLINE)
            .await
            .map_err(|e| WorkerError::Learner(format!("the policy stream stalled: {e}")))
    };
    let Some(first) = next().await? else {
        return Err(WorkerError::Policy("empty policy stream".into()));
    };
    let first = first.map_err(|s| WorkerError::Learner(s.to_string()))?;
    let Some(policy_chunk::Chunk::Header(header)) = first.chunk else {
        return Err(WorkerError::Policy(
            "the first chunk is not a header".into(),
        ));
    };
    if header.unchanged {
        return Ok(None);
    }
    if header.total_bytes > MAX_POLICY_BYTES {
        return Err(WorkerError::Policy(format!(
            "total_bytes: {} is over the {MAX_POLICY_BYTES}-byte limit",
            header.total_bytes
        )));
    }
    let mut weights = Vec::with_capacity(header.total_bytes as usize);
    while let Some(chunk) = next().await? {
        match chunk
            .map_err(|s| WorkerError::Learner(s.to_string()))?
            .chunk
        {
            Some(policy_chunk::Chunk::Data(d)) => {
                if (weights.len() + d.len()) as u64 > header.total_bytes {
                    return Err(WorkerError::Policy(format!(
                        "more bytes of weights than the header's {}",
                        header.total_bytes
                    )));
                }
                weights.extend_from_slice(&d)
            }
            _ => return Err(WorkerError::Policy("a second header".into())),
        }
    }
    if weights.len() as u64 != header.total_bytes {
        return Err(WorkerError::Policy(format!(
            "got {} bytes of weights, the header says {}",
            weights.len(),
            header.total_bytes
        )));
    }
    if Sha256::digest(&weights).as_slice() != &header.sha256[..] {
        return Err(WorkerError::Policy(
            "the weights do not match their sha256".into(),
        ));
    }
    let network: NetworkConfig = serde_json::from_str(&header.network_json)
        .map_err(|e| WorkerError::Policy(format!("network_json: {e}")))?;
    Ok(Some(FetchedPolicy {
        version: header.version,
        network,
        weights,
    }))
}

/// Polls the learner for newer snapshots until every receiver is gone.
pub async fn follow(
    learner: neonav_proto::Remote,
    every: Duration,
    updates: watch::Sender<Option<Arc<FetchedPolicy>>>,
) {
    let mut client = None;
    let mut version = 0;
    while !updates.is_closed() {
        if client.is_none() {
            client = match learner.learner().await {
                Ok(c) => Some(c),
                Err(e) => {
                    tracing::debug!(error = %e, "policy: learner unreachable");
                    None
                }
            };
        }
        if let Some(c) = client.as_mut() {
            match fetch(c, version).await {
                Ok(Some(policy)) => {
                    tracing::debug!(version = policy.version, "new policy");
                    version = policy.version;
                    updates.send_replace(Some(Arc::new(policy)));
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::debug!(error = %e, "policy fetch failed");
                    client = None;
                }
            }
        }
        tokio::time::sleep(every).await;
    }
}
