//! The `neonav.v1.Learner` gRPC service: shard ingest, policy snapshots, checkpoints and
//! status. Handlers only validate, hand shards to the replay and read watch channels;
//! nothing here touches the model.

use std::path::PathBuf;
use std::sync::Arc;

use neonav_model::checkpoint;
use neonav_proto::CHUNK_BYTES;
use neonav_proto::v1::learner_server::Learner;
use neonav_proto::v1::{
    AckStatus, CheckpointChunk, DownloadCheckpointRequest, FileChunk, GetPolicyRequest,
    GetStatusRequest, LearnerStatus, ListCheckpointsRequest, ListCheckpointsResponse, PolicyChunk,
    PolicyHeader, PolicyVersion, Shard, ShardAck, WatchPolicyRequest, checkpoint_chunk,
    policy_chunk,
};
use tokio::sync::{mpsc, watch};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::{ReceiverStream, WatchStream};
use tonic::{Request, Response, Status, Streaming};

use crate::listing::{CheckpointListing, checkpoint_info};
use crate::replay::{Insertion, ReplayHandle};
use crate::trainer::{PolicySnapshot, TrainerStatus};
use crate::validate::{Limits, Rejection, validate};

use neonav_proto::serving::ResponseStream;

#[derive(Clone)]
pub struct LearnerService {
    pub limits: Limits,
    pub replay: ReplayHandle,
    pub policy: watch::Receiver<Arc<PolicySnapshot>>,
    pub status: watch::Receiver<TrainerStatus>,
    pub checkpoints: PathBuf,
    /// The checkpoints' descriptions, read again only when a meta.json changes.
    pub listing: Arc<CheckpointListing>,
    pub variant: String,
    pub preset: String,
    /// Turns true when the learner stops: open streams end with UNAVAILABLE instead of
    /// holding the shutdown up.
    pub closing: watch::Receiver<bool>,
}

/// What a stream ends with when the learner stops.
fn shutting_down() -> Status {
    Status::unavailable("the learner is shutting down")
}

/// Resolves once the learner stops (or is already gone).
async fn until_closing(mut closing: watch::Receiver<bool>) {
    // The guard `wait_for` returns is not `Send`: drop it here, not across an await.
    let _ = closing.wait_for(|c| *c).await.map(|_| ());
}

fn ack(shard: &Shard, status: AckStatus, rejection: Option<&Rejection>) -> ShardAck {
    ShardAck {
        worker_id: shard.worker_id.clone(),
        sequence: shard.sequence,
        status: status as i32,
        code: if rejection.is_some() {
            tonic::Code::InvalidArgument as i32
        } else {
            tonic::Code::Ok as i32
        },
        message: rejection.map(|r| r.message.clone()).unwrap_or_default(),
        field: rejection.map(|r| r.field.clone()).unwrap_or_default(),
    }
}

impl LearnerService {
    /// Validates and stores one shard; the ack says what became of it.
    fn ingest(&self, shard: &Shard) -> ShardAck {
        let span =
            tracing::debug_span!("shard", worker = %shard.worker_id, sequence = shard.sequence);
        let _guard = span.enter();
        match validate(shard, &self.limits) {
            Err(rejection) => {
                tracing::warn!(field = %rejection.field, reason = %rejection.message, "shard rejected");
                self.replay.count_rejected();
                ack(shard, AckStatus::Rejected, Some(&rejection))
            }
            Ok(valid) => match self.replay.insert(valid) {
                Insertion::Accepted => ack(shard, AckStatus::Accepted, None),
                Insertion::Duplicate => ack(shard, AckStatus::Duplicate, None),
            },
        }
    }
}

/// One `PushShards` call: the shards still to come and what to answer them with.
struct AckStream {
    service: LearnerService,
    incoming: Streaming<Shard>,
    closing: std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>,
    ended: bool,
}

impl AckStream {
    /// The answer to the next shard; `None` once the client's stream ends or fails. When
    /// the learner stops, UNAVAILABLE is the last item.
    async fn next_ack(&mut self) -> Option<Result<ShardAck, Status>> {
        if self.ended {
            return None;
        }
        // The rate limiter: the next shard is read (and acked) only once the trainer has
        // drawn enough, so a worker whose window is full waits.
        tokio::select! {
            () = self.service.replay.wait_for_room() => {}
            _ = &mut self.closing => {
                self.ended = true;
                return Some(Err(shutting_down()));
            }
        }
        let next = tokio::select! {
            next = self.incoming.next() => next,
            _ = &mut self.closing => {
                self.ended = true;
                return Some(Err(shutting_down()));
            }
        };
        match next? {
            Ok(shard) => Some(Ok(self.service.ingest(&shard))),
            Err(status) => {
                tracing::debug!(%status, "shard stream ended");
                None
            }
        }
    }
}

#[tonic::async_trait]
impl Learner for LearnerService {
    type PushShardsStream = ResponseStream<ShardAck>;

    async fn push_shards(
        &self,
        request: Request<Streaming<Shard>>,
    ) -> Result<Response<Self::PushShardsStream>, Status> {
        // The acks are made as hyper reads the response, on the stream's own task, the way a
        // bare tonic stream makes them: a shard goes from tonic's decoder through validation
        // into the replay with no second task or channel between it and its ack.
        let stream = AckStream {
            service: self.clone(),
            incoming: request.into_inner(),
            closing: Box::pin(until_closing(self.closing.clone())),
            ended: false,
        };
        let acks = futures_util::stream::unfold(stream, |mut s| async move {
            let ack = s.next_ack().await?;
            Some((ack, s))
        });
        Ok(Response::new(Box::pin(acks)))
    }

    async fn push_shard(&self, request: Request<Shard>) -> Result<Response<ShardAck>, Status> {
        tokio::select! {
            () = self.replay.wait_for_room() => {}
            () = until_closing(self.closing.clone()) => return Err(shutting_down()),
        }
        let ack = self.ingest(&request.into_inner());
        if ack.status == AckStatus::Rejected as i32 {
            return Err(Status::invalid_argument(format!(
                "{}: {}",
                ack.field, ack.message
            )));
        }
        Ok(Response::new(ack))
    }

    type GetPolicyStream = ResponseStream<PolicyChunk>;

    async fn get_policy(
        &self,
        request: Request<GetPolicyRequest>,
    ) -> Result<Response<Self::GetPolicyStream>, Status> {
        let newer_than = request.into_inner().newer_than;
        let snapshot = self.policy.borrow().clone();
        let unchanged = snapshot.version <= newer_than;
        let header = PolicyHeader {
            version: snapshot.version,
            step: snapshot.step,
            network_json: snapshot.network_json.clone(),
            total_bytes: if unchanged {
                0
            } else {
                snapshot.weights.len() as u64
            },
            sha256: snapshot.sha256.to_vec().into(),
            unchanged,
        };
        let mut chunks = vec![Ok(PolicyChunk {
            chunk: Some(policy_chunk::Chunk::Header(header)),
        })];
        if !unchanged {
            let w = &snapshot.weights;
            chunks.extend((0..w.len()).step_by(CHUNK_BYTES).map(|at| {
                Ok(PolicyChunk {
                    chunk: Some(policy_chunk::Chunk::Data(
                        w.slice(at..(at + CHUNK_BYTES).min(w.len())),
                    )),
                })
            }));
        }
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }

    type WatchPolicyStream = ResponseStream<PolicyVersion>;

    async fn watch_policy(
        &self,
        _request: Request<WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        let mut versions = WatchStream::new(self.policy.clone());
        let closing = until_closing(self.closing.clone());
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(async move {
            tokio::pin!(closing);
            loop {
                let reply = tokio::select! {
                    next = versions.next() => match next {
                        Some(s) => Ok(PolicyVersion { version: s.version, step: s.step }),
                        None => break,
                    },
                    _ = &mut closing => Err(shutting_down()),
                };
                let last = reply.is_err();
                if tx.send(reply).await.is_err() || last {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn list_checkpoints(
        &self,
        _request: Request<ListCheckpointsRequest>,
    ) -> Result<Response<ListCheckpointsResponse>, Status> {
        let listing = self.listing.clone();
        let checkpoints = tokio::task::spawn_blocking(move || {
            listing.list().map_err(|e| match e {
                crate::LearnerError::Model(e) => Status::data_loss(e.to_string()),
                e => Status::internal(e.to_string()),
            })
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(ListCheckpointsResponse { checkpoints }))
    }

    type DownloadCheckpointStream = ResponseStream<CheckpointChunk>;

    async fn download_checkpoint(
        &self,
        request: Request<DownloadCheckpointRequest>,
    ) -> Result<Response<Self::DownloadCheckpointStream>, Status> {
        let id = request.into_inner().id;
        let root = self.checkpoints.clone();
        let dir = if id == "latest" {
            checkpoint::list(&root)
                .map_err(|e| Status::internal(e.to_string()))?
                .pop()
                .ok_or_else(|| Status::not_found("the learner has no checkpoint yet"))?
        } else if checkpoint::parse_dir_name(&id).is_some() {
            root.join(&id)
        } else {
            return Err(Status::invalid_argument(format!(
                "id: {id:?} is neither \"latest\" nor a checkpoint id like step-0000000100"
            )));
        };
        if !dir.is_dir() {
            return Err(Status::not_found(format!("id: no checkpoint {id:?}")));
        }
        let latest = id == "latest";
        let chunks = tokio::task::spawn_blocking(move || -> Result<Vec<_>, Status> {
            // Refuse to serve a damaged checkpoint rather than let a client find out; the
            // bytes that were checked are the bytes sent. One pruned while it was read is
            // not damage: `latest` is worth asking again, a named one is gone.
            let mut verified =
                checkpoint::read_verified(&dir).map_err(|e| match (dir.exists(), latest) {
                    (true, _) => Status::data_loss(e.to_string()),
                    (false, true) => Status::unavailable(
                        "the latest checkpoint was pruned while being read; ask again",
                    ),
                    (false, false) => {
                        Status::not_found(format!("id: checkpoint {id:?} was pruned"))
                    }
                })?;
            let info = checkpoint_info(&dir, &verified.meta, &verified.meta_json);
            let mut chunks = Vec::new();
            for f in &info.files {
                let data = if f.name == checkpoint::META {
                    verified.meta_json.clone()
                } else {
                    verified.files.remove(&f.name).unwrap_or_default()
                };
                let data = bytes::Bytes::from(data);
                for at in (0..data.len().max(1)).step_by(CHUNK_BYTES) {
                    chunks.push(Ok(CheckpointChunk {
                        chunk: Some(checkpoint_chunk::Chunk::File(FileChunk {
                            file: f.name.clone(),
                            offset: at as u64,
                            data: data.slice(at..(at + CHUNK_BYTES).min(data.len())),
                        })),
                    }));
                }
            }
            chunks.insert(
                0,
                Ok(CheckpointChunk {
                    chunk: Some(checkpoint_chunk::Chunk::Info(info)),
                }),
            );
            Ok(chunks)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }

    async fn get_status(
        &self,
        _request: Request<GetStatusRequest>,
    ) -> Result<Response<LearnerStatus>, Status> {
        let t = self.status.borrow().clone();
        let r = self.replay.counters();
        let loss = t
            .loss
            .named()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        Ok(Response::new(LearnerStatus {
            step: t.step,
            samples_per_s: t.samples_per_s,
            shards_accepted: r.shards_accepted,
            shards_rejected: r.shards_rejected,
            shards_duplicate: r.shards_duplicate,
            worker_id_conflicts: r.worker_id_conflicts,
            replay_steps: r.steps_held,
            replay_bytes: r.bytes_held,
            replay_capacity_bytes: r.capacity_bytes,
            policy_version: self.policy.borrow().version,
            loss,
            starved_fraction: t.starved_fraction,
            latest_checkpoint: t.latest_checkpoint.unwrap_or_default(),
            steps_received: r.steps_received,
            steps_trained: r.steps_drawn,
            ingest_holds: r.ingest_holds,
            ingest_held_s: r.ingest_held_s,
            shards_restored: r.shards_restored,
            variant: self.variant.clone(),
            preset: self.preset.clone(),
            policy_lag: t.policy_lag,
            policy_lag_max: t.policy_lag_max,
        }))
    }
}
