//! The wire types and service stubs of `neonav.v1`, generated at build time from the .proto
//! files in `proto/neonav/v1`, which are the contract; and how clients reach a service and
//! servers check who calls (`auth`).

pub mod auth;
pub mod serving;
pub mod tensorboard;

#[allow(clippy::all, missing_docs)]
pub mod v1 {
    tonic::include_proto!("neonav.v1");

    /// The encoded descriptor set, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("neonav_descriptor");
}

pub use auth::{Remote, RemoteError};

/// The contract's rule for `Shard.worker_id`: 1 to 128 bytes of `[A-Za-z0-9._-]`. The
/// learner enforces it; workers check it early for a clear error.
pub fn check_worker_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > 128 {
        return Err(format!("must be 1 to 128 bytes, got {}", id.len()));
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return Err(format!(
            "{id:?} may hold only letters, digits, '.', '_' and '-'"
        ));
    }
    Ok(())
}

/// An encoded ShardData payload as a `Shard` from `worker_id` in `incarnation`, numbered
/// `sequence`, with its CRC-32C: how workers send a shard and how a saved replay stores one.
pub fn seal(
    worker_id: &str,
    incarnation: u64,
    sequence: u64,
    payload: prost::bytes::Bytes,
) -> v1::Shard {
    v1::Shard {
        worker_id: worker_id.to_string(),
        incarnation,
        sequence,
        payload_crc32c: Some(crc32c(&payload)),
        payload_sha256: Default::default(),
        payload,
    }
}

/// CRC-32C (Castagnoli), the checksum `Shard.payload_crc32c` carries: the one definition
/// workers seal with and the learner checks against.
pub fn crc32c(bytes: &[u8]) -> u32 {
    // CRC-32/ISCSI is CRC-32C's catalogue name; its 32-bit value comes back in a u64.
    crc_fast::checksum(crc_fast::CrcAlgorithm::Crc32Iscsi, bytes) as u32
}

/// A random non-zero number no other process, and no earlier life of this one, draws:
/// from the operating system's randomness (through std's hasher keys), the clock and the
/// process id, so that it holds whatever the clocks say. Worker incarnations and learner
/// run ids are drawn with it.
pub fn unique_u64() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    hasher.write_u128(nanos);
    hasher.write_u32(std::process::id());
    hasher.finish().max(1)
}

/// The most shards a worker may hold unacked (`--window`). The learner's de-duplication
/// window follows from it: a worker also queues as many for its uplink and numbers one more
/// per rollout thread, so no shard it can still send lies further below its newest.
pub const MAX_UNACKED_SHARDS: usize = 1024;

/// The most rollout threads one worker may run (`--threads`).
pub const MAX_ROLLOUT_THREADS: usize = 256;

/// Large enough for a shard of 64×64 RGB-D observations and for policy and checkpoint
/// chunks; set on every server and client instead of tonic's 4 MiB default.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// HTTP/2 flow-control windows for every server and client. hyper's 64 KiB default lets a
/// stream of 250 KB shards move only a window per round trip; these let many shards fly.
pub const STREAM_WINDOW_BYTES: u32 = 8 * 1024 * 1024;
pub const CONNECTION_WINDOW_BYTES: u32 = 32 * 1024 * 1024;

/// Size of the data chunks of policy snapshots and checkpoint downloads.
pub const CHUNK_BYTES: usize = 1024 * 1024;

/// How often an idle HTTP/2 connection is probed with a PING, on clients and servers, and
/// how long the answer may take before the connection counts as dead and every stream on it
/// fails. Without them a connection whose peer vanished silently (a cut link, a host that
/// froze) looks open until the kernel gives up, about 15 minutes later.
pub const KEEPALIVE_INTERVAL: std::time::Duration = std::time::Duration::from_secs(5);
pub const KEEPALIVE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// The longest a client waits for a service to answer a call's opening (a unary reply, or
/// the headers that open a stream). A live service answers in milliseconds; past this the
/// link or the service is taken as gone and the client retries.
pub const OPEN_DEADLINE: std::time::Duration = std::time::Duration::from_secs(5);

/// A wait on a peer that passed its deadline: the message every deadline in the clients
/// reports, so that logs and errors read the same everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("no answer within {} s", .0.as_secs())]
pub struct NoAnswer(pub std::time::Duration);

/// How long a person's command waits for a service's answer. A service's own calls to
/// another service wait `OPEN_DEADLINE` (the evaluator asking the learner which checkpoint
/// is `latest`), so a person waits longer than any service does and hears the service's own
/// reason ("the learner is unreachable") when there is one; and less than the keepalive
/// takes to drop a silent connection (interval plus timeout), so that the error names the
/// call rather than reading "http2 error".
pub const CALL_DEADLINE: std::time::Duration =
    std::time::Duration::from_secs(OPEN_DEADLINE.as_secs() + 3);

/// A call of a command-line client or a supervisor that did not give an answer, naming the
/// call (`what`: "the learner's status").
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    #[error("{what}: {code}: {message}")]
    Refused {
        what: String,
        code: tonic::Code,
        message: String,
    },
    #[error("{what}: {no_answer}")]
    NoAnswer { what: String, no_answer: NoAnswer },
}

/// A call's reply (a unary answer, or the headers that open a stream), given
/// `CALL_DEADLINE`: a peer that does not answer (a dead link, a frozen host) is an error
/// naming the call instead of a hang.
pub async fn answered<T>(
    what: &str,
    call: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T, CallError> {
    match tokio::time::timeout(CALL_DEADLINE, call).await {
        Ok(Ok(reply)) => Ok(reply.into_inner()),
        Ok(Err(s)) => Err(CallError::Refused {
            what: what.into(),
            code: s.code(),
            message: s.message().into(),
        }),
        Err(_) => Err(CallError::NoAnswer {
            what: what.into(),
            no_answer: NoAnswer(CALL_DEADLINE),
        }),
    }
}

/// `call` (a unary reply, or the headers that open a stream), given `OPEN_DEADLINE`.
pub async fn opened<F: std::future::Future>(call: F) -> Result<F::Output, NoAnswer> {
    tokio::time::timeout(OPEN_DEADLINE, call)
        .await
        .map_err(|_| NoAnswer(OPEN_DEADLINE))
}

/// The next item of `stream`, given `deadline`: a stream that stalls mid-way counts as gone.
pub async fn next_within<S>(
    stream: &mut S,
    deadline: std::time::Duration,
) -> Result<Option<S::Item>, NoAnswer>
where
    S: tokio_stream::Stream + Unpin,
{
    tokio::time::timeout(deadline, tokio_stream::StreamExt::next(stream))
        .await
        .map_err(|_| NoAnswer(deadline))
}

#[cfg(test)]
mod tests {
    /// CRC-32C bit by bit (reflected polynomial 0x82F63B78), as the definition reads.
    fn crc32c_bitwise(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0x82F6_3B78
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    #[test]
    fn the_shard_checksum_is_crc32c_at_every_length_and_alignment() {
        assert_eq!(
            super::crc32c(b"123456789"),
            0xE306_9283,
            "the catalogue's check value"
        );
        assert_eq!(super::crc32c(b""), 0);
        let data: Vec<u8> = (0..300_000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8)
            .collect();
        for (start, len) in [(0, 1), (1, 15), (3, 64), (7, 255), (5, 4097), (11, 249_000)] {
            let part = &data[start..start + len];
            assert_eq!(
                super::crc32c(part),
                crc32c_bitwise(part),
                "{len} bytes from {start}"
            );
        }
    }
}
