//! `neonav bench ingest`: the learner's shard intake against a bare tonic stream and raw
//! loopback TCP in the same run (`neonav_cluster::intake`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use neonav_cluster::intake::{IntakeSpec, measure_intake};

use crate::commands::plumbing::runtime;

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
    /// Warm passes through each path, interleaved; each path's figure is its median. One
    /// round's ratio swings by ±0.1 on the 2-core development machine.
    #[arg(long, default_value_t = 15)]
    rounds: usize,
    #[arg(long)]
    json: bool,
}

pub fn bench_ingest(args: IngestArgs) -> Result<()> {
    let spec = IntakeSpec {
        data: args.data,
        streams: args.workers,
        shards_per_stream: args.shards,
        preset: args.preset,
        rounds: args.rounds,
    };
    let r = runtime()?.block_on(measure_intake(&spec))?;
    if !args.json {
        println!(
            "{} streams × {} shards, {:.1} MB ({:.0} KB per shard)",
            r.workers,
            args.shards,
            r.bytes as f64 / 1e6,
            r.bytes as f64 / r.shards as f64 / 1e3
        );
        println!(
            "learner ingest: {:.0} shards/s, {:.0} MB/s; bare tonic stream: {:.0} MB/s; raw loopback TCP: {:.0} MB/s",
            r.ingest_shards_per_s, r.ingest_mb_per_s, r.bare_tonic_mb_per_s, r.raw_tcp_mb_per_s
        );
        println!(
            "ingest / raw TCP {:.2}, ingest / bare tonic {:.2}; into an empty replay {:.0} MB/s, {:.2} of bare tonic",
            r.ratio, r.ratio_to_bare_tonic, r.cold_ingest_mb_per_s, r.cold_ratio_to_bare_tonic
        );
        let per_round: Vec<String> = r
            .ratio_to_bare_tonic_per_round
            .iter()
            .map(|x| format!("{x:.2}"))
            .collect();
        println!(
            "medians of {} rounds; ingest / bare tonic round by round: {}",
            r.rounds,
            per_round.join(", ")
        );
    }
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
