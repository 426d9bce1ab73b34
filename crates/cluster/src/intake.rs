//! How fast a learner on loopback takes shards in (validated, de-duplicated, in the
//! replay, acked), against the same shards through a bare tonic stream (`sink::Sink`) and
//! the same bytes through bare loopback TCP, all in one run. The learner does not train
//! (`max_steps = 0`), so the figure is the intake path alone.
//!
//! A first pass fills the learner's empty replay, which holds exactly one pass: every byte
//! it keeps is memory the process has never used, faulted in and zeroed by the kernel
//! (`cold_*`); the same pass warms the sink and the socket. Then come `rounds` rounds of
//! one warm pass through each of the three, back to back: the learner at work, its replay
//! full, each new shard evicting the oldest and reusing its memory. Each path's figure is
//! its median round, and the round-by-round ratios are reported too: measured back to back,
//! they do not drift with what else the machine does, as figures from passes minutes
//! apart do. Every pass comes from other senders, so that none of it is a resend the
//! learner could skip.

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
    /// Warm passes through each path, interleaved.
    pub rounds: usize,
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
    pub rounds: usize,
    /// Learner intake over the bare tonic stream, in each round.
    pub ratio_to_bare_tonic_per_round: Vec<f64>,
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
    if spec.streams == 0 || spec.shards_per_stream == 0 || spec.rounds == 0 {
        return Err(ClusterError::Invalid(
            "--workers, --shards and --rounds must be positive".into(),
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
    let encoded = |pass: &[Vec<Shard>]| pass.iter().flatten().map(|s| s.encoded_len()).sum();
    let fill = sealed("pass0");
    let fill_bytes: usize = encoded(&fill);
    let learner = LearnerUnderTest::start(spec, fill_bytes).await?;
    let sink = SinkUnderTest::start().await?;
    let cold_s = push_all(&learner.remote, &fill).await?;
    push_all(&sink.remote, &fill).await?;
    raw_pass(&fill, fill_bytes).await?;
    drop(fill);

    let mut rounds = Vec::with_capacity(spec.rounds);
    for round in 0..spec.rounds {
        let pass = sealed(&format!("pass{}", round + 1));
        let bytes: usize = encoded(&pass);
        rounds.push(Round {
            mb: bytes as f64 / 1e6,
            learner_s: push_all(&learner.remote, &pass).await?,
            sink_s: push_all(&sink.remote, &pass).await?,
            raw_s: raw_pass(&pass, bytes).await?,
        });
    }
    learner
        .stop(spec.streams * spec.shards_per_stream * (spec.rounds + 1))
        .await?;
    sink.stop().await?;

    let mb_per_s =
        |seconds: fn(&Round) -> f64| median(rounds.iter().map(|r| r.mb / seconds(r)).collect());
    let ingest = mb_per_s(|r| r.learner_s);
    let bare_tonic = mb_per_s(|r| r.sink_s);
    let raw = mb_per_s(|r| r.raw_s);
    let shards = spec.streams * spec.shards_per_stream;
    let cold = fill_bytes as f64 / 1e6 / cold_s;
    Ok(IntakeReport {
        workers: spec.streams,
        shards,
        bytes: fill_bytes,
        ingest_shards_per_s: ingest * 1e6 * shards as f64 / fill_bytes as f64,
        ingest_mb_per_s: ingest,
        cold_ingest_mb_per_s: cold,
        cold_ratio_to_bare_tonic: cold / bare_tonic,
        bare_tonic_mb_per_s: bare_tonic,
        raw_tcp_mb_per_s: raw,
        ratio: ingest / raw,
        ratio_to_bare_tonic: ingest / bare_tonic,
        rounds: spec.rounds,
        ratio_to_bare_tonic_per_round: rounds.iter().map(|r| r.sink_s / r.learner_s).collect(),
    })
}

/// One warm round: the megabytes of its pass and the seconds each path took to move them.
struct Round {
    mb: f64,
    learner_s: f64,
    sink_s: f64,
    raw_s: f64,
}

/// The middle value (the mean of the two middle ones for an even count).
fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n % 2 {
        1 => values[n / 2],
        _ => (values[n / 2 - 1] + values[n / 2]) / 2.0,
    }
}

/// A learner serving from a temporary run directory, its replay holding `replay_bytes`.
struct LearnerUnderTest {
    remote: neonav_proto::Remote,
    client: neonav_proto::auth::Learner,
    server: tokio::task::JoinHandle<neonav_learner::Result<()>>,
    stop: tokio::sync::oneshot::Sender<()>,
    _run: tempfile::TempDir,
}

impl LearnerUnderTest {
    async fn start(spec: &IntakeSpec, replay_bytes: usize) -> Result<Self> {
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
        // Timing starts once the learner is at rest: serving, and done with the checkpoint
        // its trainer writes when it has nothing to train, which would otherwise share the
        // CPU with the first shards and count as intake.
        let client = loop {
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
        Ok(Self {
            remote,
            client,
            server,
            stop,
            _run: run,
        })
    }

    /// Checks that the learner accepted all `total` shards it was sent, then stops it.
    async fn stop(mut self, total: usize) -> Result<()> {
        let status = self
            .client
            .get_status(GetStatusRequest {})
            .await
            .map_err(|status| ClusterError::Status {
                what: "learner's status".into(),
                status,
            })?
            .into_inner();
        if status.shards_accepted as usize != total {
            return Err(measure(format!(
                "the learner counted {} accepted shards of {total}",
                status.shards_accepted
            )));
        }
        let _ = self.stop.send(());
        self.server
            .await
            .map_err(|e| measure(format!("the learner's task: {e}")))??;
        Ok(())
    }
}

/// The bare tonic sink: a server that acks every shard without looking at it.
struct SinkUnderTest {
    remote: neonav_proto::Remote,
    server: tokio::task::JoinHandle<std::result::Result<(), neonav_proto::serving::ServeError>>,
    stop: tokio::sync::oneshot::Sender<()>,
}

impl SinkUnderTest {
    async fn start() -> Result<Self> {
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
        let server = tokio::spawn(neonav_proto::serving::serve(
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
        Ok(Self {
            remote,
            server,
            stop,
        })
    }

    async fn stop(self) -> Result<()> {
        let _ = self.stop.send(());
        self.server
            .await
            .map_err(|e| measure(format!("the sink's task: {e}")))?
            .map_err(|e| measure(format!("the sink: {e}")))
    }
}

/// Seconds to move the same bytes over bare loopback TCP, length-prefixed, read and
/// discarded.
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
