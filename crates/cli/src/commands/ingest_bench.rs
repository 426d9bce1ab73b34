//! `neonav bench ingest`: how fast a learner on loopback takes shards in (validated,
//! de-duplicated, in the replay, acked), against the same bytes through a bare loopback TCP
//! socket in the same run. The learner does not train here (`--steps 0`), so the figure is
//! the ingest path alone.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::Args;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::scene::Scene;
use neonav_learner::LearnerConfig;
use neonav_model::data::{Actor, Collector, RolloutConfig};
use neonav_proto::v1::learner_server::{Learner, LearnerServer};
use neonav_proto::v1::{AckStatus, GetStatusRequest, Shard, ShardAck};
use neonav_worker::shard::{seal, shard_data, split_by_scene};
use prost::Message;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use crate::commands::service::runtime;

#[derive(Args)]
pub struct IngestArgs {
    /// Dataset whose train split the shards come from (64×64 for the default preset).
    #[arg(long, default_value = "data/benchmark")]
    data: PathBuf,
    /// Concurrent shard streams.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Shards per stream.
    #[arg(long, default_value_t = 400)]
    shards: usize,
    #[arg(long, default_value = "small")]
    preset: neonav_model::Preset,
    #[arg(long)]
    json: bool,
}

/// Expert rollouts: realistic shards without a policy.
struct NoPolicy;
impl Actor for NoPolicy {
    fn act(
        &mut self,
        _: &Scene,
        _: usize,
        _: [u32; 4],
        _: u32,
        _: Option<neonav_env::Action>,
    ) -> neonav_env::Action {
        neonav_env::Action::Stop
    }
}

fn make_shards(data: &Path, count: usize) -> Result<Vec<neonav_proto::v1::ShardData>> {
    let dataset = Dataset::open(data)?;
    let scenes = dataset.load_split("train")?;
    let experts: Vec<SceneExperts> = dataset.experts(&scenes);
    let pairs: Vec<(&Scene, &SceneExperts)> = scenes.iter().zip(&experts).collect();
    let config = RolloutConfig {
        expert_mix: 1.0,
        ..RolloutConfig::default()
    };
    let mut collector = Collector::new(pairs, dataset.meta.sampler, config, 5)?;
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        for segment in collector.collect(&mut NoPolicy)? {
            for (scene, steps) in split_by_scene(&segment) {
                out.push(shard_data(&scenes[scene], steps, 1, false));
            }
        }
    }
    out.truncate(count);
    Ok(out)
}

pub fn bench_ingest(args: IngestArgs) -> Result<()> {
    if args.workers == 0 || args.shards == 0 {
        bail!("--workers and --shards must be positive");
    }
    let payloads = make_shards(&args.data, args.shards)?;
    let streams: Vec<Vec<Shard>> = (0..args.workers)
        .map(|w| {
            let sender = neonav_worker::shard::Sender::new(&format!("bench-{w}"));
            payloads
                .iter()
                .enumerate()
                .map(|(i, d)| seal(&sender, i as u64 + 1, d))
                .collect()
        })
        .collect();
    let total_bytes: usize = streams.iter().flatten().map(|s| s.encoded_len()).sum();
    let total_shards = args.workers * args.shards;
    // The learner's run directory, removed when the benchmark ends, whichever way.
    let run = tempfile::tempdir().context("cannot create a temporary run directory")?;
    let mut config = LearnerConfig::new(args.data.clone(), run.path().to_path_buf());
    config.recipe.preset = args.preset;
    config.trainer.max_steps = Some(0);
    config.replay.capacity_bytes = 1 << 30;

    let rt = runtime()?;
    let (ingest_s, tonic_s, raw_s) = rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let url = format!("http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(neonav_learner::serve(
            config,
            listener,
            Device::flex().autodiff(),
            async {
                let _ = stopped.await;
            },
        ));
        let remote = neonav_proto::Remote::new(&url, None);
        // Wait until it serves.
        let mut client = loop {
            if let Ok(mut c) = remote.learner().await
                && c.get_status(GetStatusRequest {}).await.is_ok()
            {
                break c;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let ingest_s = push_all(&remote, &streams).await?;
        let status = client.get_status(GetStatusRequest {}).await?.into_inner();
        anyhow::ensure!(
            status.shards_accepted as usize == total_shards,
            "the learner counted {} accepted shards of {total_shards}",
            status.shards_accepted
        );
        let _ = stop.send(());
        server.await??;

        // The same shards through bare tonic: a server that acks without looking.
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let sink_remote =
            neonav_proto::Remote::new(format!("http://{}", listener.local_addr()?), None);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let sink = tokio::spawn(neonav_proto::serving::serve(
            LearnerServer::new(Sink)
                .max_decoding_message_size(neonav_proto::MAX_MESSAGE_BYTES)
                .max_encoding_message_size(neonav_proto::MAX_MESSAGE_BYTES),
            None,
            neonav_proto::auth::Tokens::default(),
            listener,
            async {
                let _ = stopped.await;
            },
        ));
        let tonic_s = push_all(&sink_remote, &streams).await?;
        let _ = stop.send(());
        sink.await??;

        // The same bytes over bare loopback TCP, length-prefixed, read and discarded.
        let raw = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let raw_addr = raw.local_addr()?;
        let workers = streams.len();
        let sink = tokio::spawn(async move {
            let mut readers = Vec::new();
            for _ in 0..workers {
                let (mut sock, _) = raw.accept().await?;
                readers.push(tokio::spawn(async move {
                    let mut buf = vec![0u8; 1 << 20];
                    let mut n = 0usize;
                    loop {
                        let k = sock.read(&mut buf).await?;
                        if k == 0 {
                            break;
                        }
                        n += k;
                    }
                    std::io::Result::Ok(n)
                }));
            }
            let mut total = 0;
            for r in readers {
                total += r.await??;
            }
            anyhow::Ok(total)
        });
        let started = Instant::now();
        let mut senders = Vec::new();
        for shards in streams {
            senders.push(tokio::spawn(async move {
                let mut sock = tokio::net::TcpStream::connect(raw_addr).await?;
                sock.set_nodelay(true)?;
                for s in shards {
                    let bytes = s.encode_to_vec();
                    sock.write_all(&(bytes.len() as u32).to_le_bytes()).await?;
                    sock.write_all(&bytes).await?;
                }
                sock.shutdown().await?;
                anyhow::Ok(())
            }));
        }
        for s in senders {
            s.await??;
        }
        let received = sink.await??;
        let raw_s = started.elapsed().as_secs_f64();
        anyhow::ensure!(
            received >= total_bytes,
            "raw TCP moved {received} of {total_bytes} bytes"
        );
        anyhow::Ok((ingest_s, tonic_s, raw_s))
    })?;
    drop(run);
    let mb = total_bytes as f64 / 1e6;
    let ingest = mb / ingest_s;
    let bare_tonic = mb / tonic_s;
    let raw = mb / raw_s;
    if !args.json {
        println!(
            "{} streams × {} shards, {:.1} MB ({:.0} KB per shard)",
            args.workers,
            args.shards,
            mb,
            total_bytes as f64 / total_shards as f64 / 1e3
        );
        println!(
            "learner ingest: {:.0} shards/s, {:.0} MB/s; bare tonic stream: {:.0} MB/s; raw loopback TCP: {:.0} MB/s",
            total_shards as f64 / ingest_s,
            ingest,
            bare_tonic,
            raw
        );
        println!(
            "ingest / raw TCP {:.2}, ingest / bare tonic {:.2}",
            ingest / raw,
            ingest / bare_tonic
        );
    }
    println!(
        "{}",
        json!({
            "workers": args.workers,
            "shards": total_shards,
            "bytes": total_bytes,
            "ingest_shards_per_s": total_shards as f64 / ingest_s,
            "ingest_mb_per_s": ingest,
            "bare_tonic_mb_per_s": bare_tonic,
            "raw_tcp_mb_per_s": raw,
            "ratio": ingest / raw,
            "ratio_to_bare_tonic": ingest / bare_tonic,
        })
    );
    Ok(())
}

/// Pushes every stream concurrently (one connection each) and waits for all acks; seconds.
async fn push_all(remote: &neonav_proto::Remote, streams: &[Vec<Shard>]) -> Result<f64> {
    let started = Instant::now();
    let mut tasks = Vec::new();
    for shards in streams.iter().cloned() {
        let remote = remote.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = remote.learner().await?;
            let n = shards.len();
            let mut acks = c
                .push_shards(tokio_stream::iter(shards))
                .await?
                .into_inner();
            let mut accepted = 0;
            while let Some(ack) = acks.next().await {
                if ack?.status == AckStatus::Accepted as i32 {
                    accepted += 1;
                }
                if accepted == n {
                    break;
                }
            }
            anyhow::ensure!(accepted == n, "only {accepted} of {n} shards accepted");
            anyhow::Ok(())
        }));
    }
    for t in tasks {
        t.await??;
    }
    Ok(started.elapsed().as_secs_f64())
}

/// A learner that acks every shard at once: the transport alone, for comparison.
#[derive(Clone)]
struct Sink;

use neonav_proto::serving::ResponseStream;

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
        Err(Status::unimplemented("sink"))
    }
    type GetPolicyStream = ResponseStream<neonav_proto::v1::PolicyChunk>;
    async fn get_policy(
        &self,
        _: Request<neonav_proto::v1::GetPolicyRequest>,
    ) -> Result<Response<Self::GetPolicyStream>, Status> {
        Err(Status::unimplemented("sink"))
    }
    type WatchPolicyStream = ResponseStream<neonav_proto::v1::PolicyVersion>;
    async fn watch_policy(
        &self,
        _: Request<neonav_proto::v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        Err(Status::unimplemented("sink"))
    }
    async fn list_checkpoints(
        &self,
        _: Request<neonav_proto::v1::ListCheckpointsRequest>,
    ) -> Result<Response<neonav_proto::v1::ListCheckpointsResponse>, Status> {
        Err(Status::unimplemented("sink"))
    }
    type DownloadCheckpointStream = ResponseStream<neonav_proto::v1::CheckpointChunk>;
    async fn download_checkpoint(
        &self,
        _: Request<neonav_proto::v1::DownloadCheckpointRequest>,
    ) -> Result<Response<Self::DownloadCheckpointStream>, Status> {
        Err(Status::unimplemented("sink"))
    }
    async fn get_status(
        &self,
        _: Request<GetStatusRequest>,
    ) -> Result<Response<neonav_proto::v1::LearnerStatus>, Status> {
        Err(Status::unimplemented("sink"))
    }
}
