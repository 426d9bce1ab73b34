//! A learner that acks every shard at once without looking at it: the transport alone,
//! the yardstick the intake benchmark holds the real learner against.

use neonav_proto::serving::ResponseStream;
use neonav_proto::v1::learner_server::Learner;
use neonav_proto::v1::{
    AckStatus, CheckpointChunk, DownloadCheckpointRequest, GetPolicyRequest, GetStatusRequest,
    LearnerStatus, ListCheckpointsRequest, ListCheckpointsResponse, PolicyChunk, PolicyVersion,
    Shard, ShardAck, WatchPolicyRequest,
};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

#[derive(Clone)]
pub struct Sink;

fn not_here<T>() -> Result<T, Status> {
    Err(Status::unimplemented("the sink only takes shards"))
}

#[tonic::async_trait]
impl Learner for Sink {
    type PushShardsStream = ResponseStream<ShardAck>;
    async fn push_shards(
        &self,
        request: Request<Streaming<Shard>>,
    ) -> Result<Response<Self::PushShardsStream>, Status> {
        let acks = request.into_inner().map(|shard| {
            shard.map(|s| ShardAck {
                worker_id: s.worker_id,
                sequence: s.sequence,
                status: AckStatus::Accepted as i32,
                ..Default::default()
            })
        });
        Ok(Response::new(Box::pin(acks)))
    }
    async fn push_shard(&self, _: Request<Shard>) -> Result<Response<ShardAck>, Status> {
        not_here()
    }
    type GetPolicyStream = ResponseStream<PolicyChunk>;
    async fn get_policy(
        &self,
        _: Request<GetPolicyRequest>,
    ) -> Result<Response<Self::GetPolicyStream>, Status> {
        not_here()
    }
    type WatchPolicyStream = ResponseStream<PolicyVersion>;
    async fn watch_policy(
        &self,
        _: Request<WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        not_here()
    }
    async fn list_checkpoints(
        &self,
        _: Request<ListCheckpointsRequest>,
    ) -> Result<Response<ListCheckpointsResponse>, Status> {
        not_here()
    }
    type DownloadCheckpointStream = ResponseStream<CheckpointChunk>;
    async fn download_checkpoint(
        &self,
        _: Request<DownloadCheckpointRequest>,
    ) -> Result<Response<Self::DownloadCheckpointStream>, Status> {
        not_here()
    }
    async fn get_status(
        &self,
        _: Request<GetStatusRequest>,
    ) -> Result<Response<LearnerStatus>, Status> {
        not_here()
    }
}
