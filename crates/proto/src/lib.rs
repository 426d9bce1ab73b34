//! The wire types and service stubs of `neonav.v1`, generated at build time from the .proto
//! files in `proto/neonav/v1`, which are the contract.

#![allow(clippy::all, missing_docs)]

pub mod v1 {
    tonic::include_proto!("neonav.v1");

    /// The encoded descriptor set, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("neonav_descriptor");
}

/// Large enough for a shard of 64×64 RGB-D observations and for policy and checkpoint
/// chunks; set on every server and client instead of tonic's 4 MiB default.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// Size of the data chunks of policy snapshots and checkpoint downloads.
pub const CHUNK_BYTES: usize = 1024 * 1024;

/// A client of the learner at `url` (e.g. `http://127.0.0.1:50051`) with the message
/// limits set.
pub async fn learner_client(
    url: &str,
) -> Result<v1::learner_client::LearnerClient<tonic::transport::Channel>, tonic::transport::Error> {
    let channel = tonic::transport::Endpoint::from_shared(url.to_string())?
        .connect_timeout(std::time::Duration::from_secs(5))
        .tcp_nodelay(true)
        .connect()
        .await?;
    Ok(v1::learner_client::LearnerClient::new(channel)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES))
}
