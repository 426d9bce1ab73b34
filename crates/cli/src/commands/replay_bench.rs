//! `neonav bench replay`: how long a clean stop takes to write a full replay beside its
//! final checkpoint, and a start to read it back (`neonav_learner::saved_replay`), on
//! shards of the size workers send. The write has to fit the learner pod's termination
//! grace period (deploy/base/learner.yaml).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use neonav_env::Modality;
use neonav_env::rng::Rng;
use neonav_learner::saved_replay::{self, Restore};
use neonav_learner::validate::{Limits, ValidShard, validate};
use neonav_proto::v1::{Observation, ShardData, ShardStep};
use prost::Message;

#[derive(Args)]
pub struct ReplayBenchArgs {
    /// Replay size to write, MiB (the learner's default `--replay-mb` is 512).
    #[arg(long, default_value_t = 512)]
    mb: usize,
    /// Image side (the pooled presets' RGB-D views are 64×64).
    #[arg(long, default_value_t = 64)]
    image: u32,
    /// Steps per shard, each with four views of its own (a panorama) besides the shard's
    /// target.
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Directory to write in (a temporary directory inside it, removed after).
    #[arg(long, default_value = ".")]
    dir: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct ReplayBench {
    shards: usize,
    mb: f64,
    save_s: f64,
    save_mb_per_s: f64,
    restore_s: f64,
    restore_mb_per_s: f64,
}

/// A shard of `steps` steps of random RGB-D images, as ingest would have kept it.
fn random_shard(
    rng: &mut Rng,
    sequence: u64,
    image: u32,
    steps: usize,
    limits: &Limits,
) -> Result<ValidShard> {
    let pixels = (image * image) as usize;
    let mut bytes = |n: usize| -> Vec<u8> { (0..n).map(|_| rng.next_u64() as u8).collect() };
    let views = 4 * steps + 1;
    let observations = (0..views)
        .map(|_| Observation {
            depth_mm: bytes(2 * pixels).into(),
            rgb: bytes(3 * pixels).into(),
        })
        .collect();
    let steps = (0..steps)
        .map(|i| {
            let first = 4 * i as u32;
            ShardStep {
                panorama: (first..first + 4).collect(),
                target: views as u32 - 1,
                next: first + 4,
                distance: 5,
                progress: 1,
                ..Default::default()
            }
        })
        .collect();
    let payload = ShardData {
        policy_version: sequence,
        scene: "bench".into(),
        height: image,
        width: image,
        max_depth_m: 10.0,
        observations,
        steps,
    }
    .encode_to_vec();
    let wire = neonav_proto::seal("bench", 1, sequence, payload.into());
    validate(&wire, limits).map_err(|r| anyhow::anyhow!("the bench's own shard: {r}"))
}

pub fn bench_replay(args: ReplayBenchArgs) -> Result<()> {
    if args.mb == 0 || args.image == 0 || args.steps == 0 {
        bail!("--mb, --image and --steps must be positive");
    }
    let limits = Limits {
        image_size: args.image,
        modality: Modality::RgbD,
        max_payload_bytes: usize::MAX,
        max_steps: args.steps,
        max_observations: 4 * args.steps + 1,
        memory_width: 0,
    };
    let mut rng = Rng::new(0);
    let mut shards = Vec::new();
    let (mut held, want) = (0usize, args.mb << 20);
    while held < want {
        let shard = random_shard(
            &mut rng,
            shards.len() as u64 + 1,
            args.image,
            args.steps,
            &limits,
        )?;
        held += shard.bytes;
        shards.push(Arc::new(shard));
    }
    let dir = tempfile::tempdir_in(&args.dir)
        .with_context(|| format!("cannot make a directory in {}", args.dir.display()))?;
    let saved = saved_replay::save(
        dir.path(),
        "step-0000000001",
        "bench",
        Default::default(),
        &shards,
    )?;
    let restore = saved_replay::load(dir.path(), "step-0000000001", "bench", &limits)?;
    let Restore::Found {
        shards: back,
        lost,
        seconds,
        ..
    } = restore
    else {
        bail!("the replay just written did not read back");
    };
    if lost > 0 || back.len() != shards.len() {
        bail!("{lost} of {} shards did not read back", shards.len());
    }
    let mb = saved.bytes as f64 / 1048576.0;
    let r = ReplayBench {
        shards: saved.shards,
        mb,
        save_s: saved.seconds,
        save_mb_per_s: mb / saved.seconds.max(1e-9),
        restore_s: seconds,
        restore_mb_per_s: mb / seconds.max(1e-9),
    };
    if !args.json {
        println!(
            "{} shards, {:.0} MiB: saved in {:.2} s ({:.0} MiB/s, synced), restored and validated in {:.2} s ({:.0} MiB/s)",
            r.shards, r.mb, r.save_s, r.save_mb_per_s, r.restore_s, r.restore_mb_per_s
        );
    }
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
