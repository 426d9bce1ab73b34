//! The wire types and service stubs of `neonav.v1`, generated at build time from the .proto
//! files in `proto/neonav/v1`, which are the contract; and how clients reach a service and
//! servers check who calls (`auth`).

pub mod auth;
pub mod serving;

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

/// Large enough for a shard of 64×64 RGB-D observations and for policy and checkpoint
/// chunks; set on every server and client instead of tonic's 4 MiB default.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// HTTP/2 flow-control windows for every server and client. hyper's 64 KiB default lets a
/// stream of 250 KB shards move only a window per round trip; these let many shards fly.
pub const STREAM_WINDOW_BYTES: u32 = 8 * 1024 * 1024;
pub const CONNECTION_WINDOW_BYTES: u32 = 32 * 1024 * 1024;

/// Size of the data chunks of policy snapshots and checkpoint downloads.
pub const CHUNK_BYTES: usize = 1024 * 1024;
