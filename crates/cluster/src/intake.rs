//! How fast a learner on loopback takes shards in (validated, de-duplicated, in the
//! replay, acked), against the same shards through a bare tonic stream (`sink::Sink`) and
//! the same bytes through bare loopback TCP, all in one run. The learner does not train
//! (`max_steps = 0`), so the figure is the intake path alone.
//!
//! Each of the three takes two passes of the shards. The first fills a learner's empty
//! replay, which holds exactly one pass: every byte it keeps is memory the process has
//! never used, faulted in and zeroed by the kernel. The second pass is a learner at work,
//! its replay full, each new shard evicting the oldest and reusing its memory. The second
//! passes are compared (`ratio_to_bare_tonic`); the first pass of the learner is reported
//! beside them (`cold_*`). The second pass comes from other senders, so that none of it
//! is a resend the learner could skip.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_env::episode::{Policy, StepInput};
use neonav_env::expert::SceneExperts;
use neonav_env::scene::Scene;
use neonav_learner::LearnerConfig;
use neonav_model::training::rollouts::{Collector, RolloutConfig};
use neonav_proto::v1::learner_server::LearnerServer;
use neonav_proto::v1::{AckStatus, GetStatusRequest, Shard, ShardData};
use neonav_worker::shard::{Sender, seal, shard_data, split_by_scene};
use prost::Message;
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_stream::StreamExt;

use crate::error::{ClusterError, Result};
use crate::sink::Sink;

/// What to push.
#[derive(Debug, Clone)]
pub struct IntakeSpec {
    /// Dataset whose train split the shards come from.
    pub data: PathBuf,
    /// Concurrent shard streams, one connection each.
    pub streams: usize,
    pub shards_per_stream: usize,
    pub preset: neonav_model::Preset,
}

/// The figures of one run; ratios are of throughputs measured in that run.
#[derive(Debug, Clone, Serialize)]
pub struct IntakeReport {
    pub workers: usize,
    pub shards: usize,
    pub bytes: usize,
    pub ingest_shards_per_s: f64,
    pub ingest_mb_per_s: f64,
    /// The learner's first pass, into an empty replay.
    pub cold_ingest_mb_per_s: f64,
    pub cold_ratio_to_bare_tonic: f64,
    pub bare_tonic_mb_per_s: f64,
    pub raw_tcp_mb_per_s: f64,
    /// Learner intake over raw TCP.
    pub ratio: f64,
    pub ratio_to_bare_tonic: f64,
}

fn measure(what: impl Into<String>) -> ClusterError {
    ClusterError::Measure(what.into())
}

fn io(what: &str) -> impl Fn(std::io::Error) -> ClusterError + '_ {
    move |e| measure(format!("{what}: {e}"))
}

/// Expert rollouts: realistic shards without a policy.
struct NoPolicy;
impl Policy for NoPolicy {
    fn act(&mut self, _: &StepInput<'_>) -> neonav_env::Action {
        neonav_env::Action::Stop
    }
}

/// `count` shards of expert rollouts in `data`'s train split, as workers would send them.
pub fn make_shards(data: &Path, count: usize) -> Result<Vec<ShardData>> {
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

/// Runs the three measurements on `spec`'s shards.
pub async fn measure_intake(spec: &IntakeSpec) -> Result<IntakeReport> {
    if spec.streams == 0 || spec.shards_per_stream == 0 {
        return Err(ClusterError::Invalid(
            "--workers and --shards must be positive".into(),
        ));
    }
    let payloads = make_shards(&spec.data, spec.shards_per_stream)?;
    let sealed = |pass: &str| -> Vec<Vec<Shard>> {
        (0..spec.streams)
            .map(|w| {
                let sender = Sender::new(&format!("bench-{pass}-{w}"));
                payloads
                    .iter()
                    .enumerate()
                    .map(|(i, d)| seal(&sender, i as u64 + 1, d))
                    .collect()
            })
            .collect()
    };
    let passes = [sealed("fill"), sealed("steady")];
    let bytes: usize = passes[1].iter().flatten().map(|s| s.encoded_len()).sum();
    let shards = spec.streams * spec.shards_per_stream;

    let [cold_s, ingest_s] = through_learner(spec, &passes, bytes).await?;
    let [_, tonic_s] = through_sink(&passes).await?;
    let [_, raw_s] = through_raw_tcp(&passes, bytes).await?;

    let mb = bytes as f64 / 1e6;
    let (ingest, bare_tonic, raw) = (mb / ingest_s, mb / tonic_s, mb / raw_s);
    Ok(IntakeReport {
        workers: spec.streams,
        shards,
        bytes,
        ingest_shards_per_s: shards as f64 / ingest_s,
        ingest_mb_per_s: ingest,
        cold_ingest_mb_per_s: mb / cold_s,
        cold_ratio_to_bare_tonic: mb / cold_s / bare_tonic,
        bare_tonic_mb_per_s: bare_tonic,
        raw_tcp_mb_per_s: raw,
        ratio: ingest / raw,
        ratio_to_bare_tonic: ingest / bare_tonic,
    })
}

/// Seconds for a learner (serving from a temporary run directory, its replay holding
/// `replay_bytes`) to ack every shard of each pass.
async fn through_learner(
    spec: &IntakeSpec,
    passes: &[Vec<Vec<Shard>>; 2],
    replay_bytes: usize,
) -> Result<[f64; 2]> {
    let run = tempfile::tempdir().map_err(io("a temporary run directory"))?;
    let mut config = LearnerConfig::new(spec.data.clone(), run.path().to_path_buf());
    config.recipe.preset = spec.preset;
    config.trainer.max_steps = Some(0);
    config.replay.capacity_bytes = replay_bytes;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(io("a loopback port"))?;
    let url = format!(
        "http://{}",
        listener.local_addr().map_err(io("its address"))?
    );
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
    // Timing starts once the learner is at rest: serving, and done with the checkpoint its
    // trainer writes when it has nothing to train, which would otherwise share the CPU
    // with the first shards and count as intake.
    let mut client = loop {
        if let Ok(mut c) = remote.learner().await
            && let Ok(status) = c.get_status(GetStatusRequest {}).await
            && !status.into_inner().latest_checkpoint.is_empty()
        {
            break c;
        }
        if server.is_finished() {
            server
                .await
                .map_err(|e| measure(format!("the learner's task: {e}")))??;
            return Err(measure("the learner stopped before it served"));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let mut seconds = [0.0; 2];
    for (pass, streams) in passes.iter().enumerate() {
        seconds[pass] = push_all(&remote, streams).await?;
    }
    let status = client
        .get_status(GetStatusRequest {})
        .await
        .map_err(|status| ClusterError::Status {
            what: "learner's status".into(),
            status,
        })?
        .into_inner();
    let total: usize = passes.iter().flatten().map(Vec::len).sum();
    if status.shards_accepted as usize != total {
        return Err(measure(format!(
            "the learner counted {} accepted shards of {total}",
            status.shards_accepted
        )));
    }
    let _ = stop.send(());
    server
        .await
        .map_err(|e| measure(format!("the learner's task: {e}")))??;
    drop(run);
    Ok(seconds)
}

/// Seconds for the bare tonic sink to ack every shard of each pass.
async fn through_sink(passes: &[Vec<Vec<Shard>>; 2]) -> Result<[f64; 2]> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(io("a loopback port"))?;
    let remote = neonav_proto::Remote::new(
        format!(
            "http://{}",
            listener.local_addr().map_err(io("its address"))?
        ),
        None,
    );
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
    let mut seconds = [0.0; 2];
    for (pass, streams) in passes.iter().enumerate() {
        seconds[pass] = push_all(&remote, streams).await?;
    }
    let _ = stop.send(());
    sink.await
        .map_err(|e| measure(format!("the sink's task: {e}")))?
        .map_err(|e| measure(format!("the sink: {e}")))?;
    Ok(seconds)
}

/// Seconds to move the same bytes over bare loopback TCP, length-prefixed, read and
/// discarded, for each pass.
async fn through_raw_tcp(passes: &[Vec<Vec<Shard>>; 2], bytes: usize) -> Result<[f64; 2]> {
    Ok([
        raw_pass(&passes[0], bytes).await?,
        raw_pass(&passes[1], bytes).await?,
    ])
}

async fn raw_pass(streams: &[Vec<Shard>], bytes: usize) -> Result<f64> {
    let raw = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(io("a loopback port"))?;
    let addr = raw.local_addr().map_err(io("its address"))?;
    let count = streams.len();
    let sink = tokio::spawn(async move {
        let mut readers = Vec::new();
        for _ in 0..count {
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
            total += r.await.map_err(std::io::Error::other)??;
        }
        std::io::Result::Ok(total)
    });
    let started = Instant::now();
    let mut senders = Vec::new();
    for shards in streams.iter().cloned() {
        senders.push(tokio::spawn(async move {
            let mut sock = tokio::net::TcpStream::connect(addr).await?;
            sock.set_nodelay(true)?;
            for s in shards {
                let encoded = s.encode_to_vec();
                sock.write_all(&(encoded.len() as u32).to_le_bytes())
                    .await?;
                sock.write_all(&encoded).await?;
            }
            sock.shutdown().await
        }));
    }
    for s in senders {
        s.await
            .map_err(|e| measure(format!("a raw sender: {e}")))?
            .map_err(io("a raw sender"))?;
    }
    let received = sink
        .await
        .map_err(|e| measure(format!("the raw reader: {e}")))?
        .map_err(io("the raw reader"))?;
    let seconds = started.elapsed().as_secs_f64();
    if received < bytes {
        return Err(measure(format!(
            "raw TCP moved {received} of {bytes} bytes"
        )));
    }
    Ok(seconds)
}

/// Pushes every stream concurrently (one connection each) and waits for all acks; seconds.
async fn push_all(remote: &neonav_proto::Remote, streams: &[Vec<Shard>]) -> Result<f64> {
    let started = Instant::now();
    let mut tasks = Vec::new();
    for shards in streams.iter().cloned() {
        let remote = remote.clone();
        tasks.push(tokio::spawn(async move {
            let mut client = remote.learner().await?;
            let n = shards.len();
            let mut acks = client
                .push_shards(tokio_stream::iter(shards))
                .await
                .map_err(|status| ClusterError::Status {
                    what: "shard stream".into(),
                    status,
                })?
                .into_inner();
            let mut accepted = 0;
            while let Some(ack) = acks.next().await {
                let ack = ack.map_err(|status| ClusterError::Status {
                    what: "shard stream".into(),
                    status,
                })?;
                if ack.status == AckStatus::Accepted as i32 {
                    accepted += 1;
                }
                if accepted == n {
                    break;
                }
            }
            if accepted != n {
                return Err(measure(format!("only {accepted} of {n} shards accepted")));
            }
            Ok(())
        }));
    }
    for t in tasks {
        t.await
            .map_err(|e| measure(format!("a shard stream's task: {e}")))??;
    }
    Ok(started.elapsed().as_secs_f64())
}
