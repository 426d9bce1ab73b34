//! `neonav bench …`: figures, never pass/fail. Each measurement lives in the crate it
//! measures (`neonav_model::bench`, `neonav_env::bench`, `neonav_cluster::intake`); this
//! file parses, calls and prints.

use anyhow::{Context, Result};
use clap::Subcommand;
use serde_json::json;

use neonav_model::NetworkConfig;

use crate::commands::device::{DeviceKind, device};

/// For wgpu, the adapter the figure was measured on (and, on stderr, that a software
/// device's figure says nothing about GPUs); `null` for the CPU.
fn adapter_of(kind: DeviceKind) -> Result<serde_json::Value> {
    if kind != DeviceKind::Wgpu {
        return Ok(serde_json::Value::Null);
    }
    let adapter = neonav_model::device::wgpu_adapter()?;
    if adapter.software {
        eprintln!(
            "wgpu adapter {} ({}) is a software device on the CPU: this figure measures the code \
             path, nothing about GPUs",
            adapter.name, adapter.api
        );
    }
    Ok(json!({"name": adapter.name, "api": adapter.api, "software": adapter.software}))
}

/// Minor page faults of the whole process so far: what memory handed back and mapped
/// again each step costs shows here.
fn minor_faults() -> u64 {
    // SAFETY: getrusage writes into the struct it is given and reads nothing else.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0 {
        usage.ru_minflt as u64
    } else {
        0
    }
}

fn bench_train(
    preset: &str,
    batch: usize,
    iters: usize,
    kind: DeviceKind,
    on_thread: bool,
    as_json: bool,
) -> Result<()> {
    let cfg = NetworkConfig::preset(preset)?;
    let dev = device(kind)?.autodiff();
    let faults_before = minor_faults();
    let speed = if on_thread {
        std::thread::Builder::new()
            .name("trainer".into())
            .spawn(move || neonav_model::bench::training_speed(&cfg, batch, iters, &dev))
            .context("cannot start the bench's thread")?
            .join()
            .map_err(|_| anyhow::anyhow!("the bench's thread panicked"))??
    } else {
        neonav_model::bench::training_speed(&cfg, batch, iters, &dev)?
    };
    let faults = minor_faults().saturating_sub(faults_before);
    let adapter = adapter_of(kind)?;
    if !as_json {
        println!(
            "preset {preset}, batch {batch}, {kind:?}: median step {:.3} s",
            speed.median_step_s
        );
    }
    let round = |x: f64| (x * 100.0).round() / 100.0;
    println!(
        "{}",
        json!({"impl": "neonav", "preset": preset, "batch": batch, "device": kind.name(),
               "threads": rayon::current_num_threads(), "on_thread": on_thread,
               "minor_faults": faults, "adapter": adapter,
               "train_samples_per_s": round(speed.train_samples_per_s)})
    );
    Ok(())
}

fn bench_train_recipe(
    path: &std::path::Path,
    iters: usize,
    kind: DeviceKind,
    as_json: bool,
) -> Result<()> {
    let recipe =
        neonav_model::Recipe::load(path).with_context(|| format!("reading {}", path.display()))?;
    let speed =
        neonav_model::bench::recipe_training_speed(&recipe, iters, &device(kind)?.autodiff())?;
    let adapter = adapter_of(kind)?;
    if !as_json {
        println!(
            "recipe {}, batch {}, {kind:?}: median step {:.4} s",
            path.display(),
            speed.batch,
            speed.median_step_s
        );
    }
    println!(
        "{}",
        json!({"impl": "neonav", "recipe": path.display().to_string(), "batch": speed.batch,
               "device": kind.name(), "threads": rayon::current_num_threads(),
               "adapter": adapter,
               "train_samples_per_s": (speed.train_samples_per_s * 100.0).round() / 100.0})
    );
    Ok(())
}

fn bench_act(preset: &str, iters: usize, kind: DeviceKind, as_json: bool) -> Result<()> {
    let cfg = NetworkConfig::preset(preset)?;
    let l = neonav_model::bench::decision_latency(&cfg, iters, &device(kind)?)?;
    if !as_json {
        println!(
            "preset {preset}, {kind:?}: full decision {:.3} ms (through the tensor \
             operations {:.3} ms), cached {:.4} ms (through the tensor operations {:.4} ms)",
            l.decision_ms, l.decision_tensor_ms, l.decision_cached_ms, l.decision_cached_tensor_ms
        );
    }
    let round = |ms: f64| (ms * 10000.0).round() / 10000.0;
    println!(
        "{}",
        json!({"impl": "neonav", "preset": preset, "device": kind.name(),
               "threads": rayon::current_num_threads(),
               "decision_ms": round(l.decision_ms), "decision_tensor_ms": round(l.decision_tensor_ms),
               "decision_cached_ms": round(l.decision_cached_ms),
               "decision_cached_tensor_ms": round(l.decision_cached_tensor_ms)})
    );
    Ok(())
}

fn bench_render(resolution: u32, seconds: f64, seed: u64, as_json: bool) -> Result<()> {
    let r = neonav_env::bench::render_speed(resolution, seconds, seed)?;
    if !as_json {
        println!(
            "scene: {} views, resolution {resolution}x{resolution}",
            r.views
        );
        println!(
            "1 thread:   {:>10.0} depth views/s  ({:.1} Mpixel/s)",
            r.views_per_s_per_core,
            r.pixels_per_s_per_core / 1e6
        );
        println!(
            "{} threads: {:>10.0} depth views/s  ({:.0} per core)",
            r.threads,
            r.views_per_s_all_threads,
            r.views_per_s_all_threads / r.threads as f64
        );
    }
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Shard ingest of a learner on loopback (validated, de-duplicated, in the replay)
    /// against the same bytes over a bare loopback TCP socket; JSON keys
    /// `ingest_mb_per_s`, `raw_tcp_mb_per_s`.
    Ingest(crate::commands::ingest_bench::IngestArgs),
    /// A full replay written at a clean stop and read back at start (validated); JSON keys
    /// `save_s`, `restore_s`.
    Replay(crate::commands::replay_bench::ReplayBenchArgs),
    /// Training speed: samples/s of forward + backward + RMSprop over a batch of random
    /// inputs (each sample: 4 views, a target and a next view), as the PyTorch reference.
    Train {
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Time one update of this recipe file instead (its network, loss, optimiser and
        /// batch, images as their cached inputs), as `reference/torch_recipe.py` does;
        /// --preset and --batch are then the recipe's.
        #[arg(long, conflicts_with_all = ["preset", "batch"])]
        recipe: Option<std::path::PathBuf>,
        #[arg(long, default_value_t = 60)]
        batch: usize,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
        device: DeviceKind,
        /// Run the updates on a thread of their own, as the learner's trainer does, rather
        /// than on the main thread (glibc serves them from another arena there).
        #[arg(long)]
        on_thread: bool,
        #[arg(long)]
        json: bool,
    },
    /// Decision latency: a full decision (5 images through the CNN, then the heads) and
    /// one from cached CNN features (heads only), batch 1, medians.
    Act {
        #[arg(long, default_value = "paper")]
        preset: String,
        #[arg(long, default_value_t = 50)]
        iters: usize,
        #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
        device: DeviceKind,
        #[arg(long)]
        json: bool,
    },
    /// Depth rendering speed: views/s and pixels/s per core, one thread and all threads.
    Render {
        #[arg(long, default_value_t = 64)]
        resolution: u32,
        /// Seconds to run each measurement for.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print only the JSON line.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ingest(args) => crate::commands::ingest_bench::bench_ingest(args),
        BenchCommand::Replay(args) => crate::commands::replay_bench::bench_replay(args),
        BenchCommand::Train {
            recipe: Some(path),
            iters,
            device,
            json,
            ..
        } => bench_train_recipe(&path, iters, device, json),
        BenchCommand::Train {
            preset,
            batch,
            iters,
            device,
            on_thread,
            json,
            recipe: None,
        } => bench_train(&preset, batch, iters, device, on_thread, json),
        BenchCommand::Act {
            preset,
            iters,
            device,
            json,
        } => bench_act(&preset, iters, device, json),
        BenchCommand::Render {
            resolution,
            seconds,
            seed,
            json,
        } => bench_render(resolution, seconds, seed, json),
    }
}
