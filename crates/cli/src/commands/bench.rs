//! `neonav bench …`: figures, never pass/fail.

use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use neonav_env::generator::{GeneratorConfig, generate_scene};
use neonav_env::render::{Frame, World};
use rayon::prelude::*;
use serde_json::json;

use burn::tensor::{Distribution, Tensor};
use neonav_model::batch::random_batch;
use neonav_model::decision::FeatureHeads;
use neonav_model::policy::Agent;
use neonav_model::train::{OptimConfig, Trainer};
use neonav_model::{LossConfig, NetworkConfig};

use crate::commands::device::{DeviceKind, device};

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn bench_train(
    preset: &str,
    b: usize,
    iters: usize,
    kind: DeviceKind,
    as_json: bool,
) -> Result<()> {
    if b == 0 || iters == 0 {
        anyhow::bail!("--batch and --iters must be positive");
    }
    let cfg = NetworkConfig::preset(preset)?;
    let dev = device(kind)?.autodiff();
    let mut trainer = Trainer::new(
        cfg.clone(),
        LossConfig::reference(),
        OptimConfig::default(),
        &dev,
    )?;
    let batch = random_batch(&cfg, b, &dev);
    trainer.update(&batch); // warm-up
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        // The step reads its loss terms back, so it has finished when it returns.
        trainer.update(&batch);
        times.push(t.elapsed().as_secs_f64());
    }
    let sps = b as f64 / median(times.clone());
    if !as_json {
        println!(
            "preset {preset}, batch {b}, {:?}: median step {:.3} s",
            kind,
            median(times)
        );
    }
    println!(
        "{}",
        json!({"impl": "neonav", "preset": preset, "batch": b, "device": format!("{kind:?}").to_lowercase(), "threads": rayon::current_num_threads(), "train_samples_per_s": (sps * 100.0).round() / 100.0})
    );
    Ok(())
}

/// Decisions timed from cached features.
const DECISIONS: usize = 200;

/// Median wall time of `runs` calls of `f` in milliseconds, after one untimed warm-up call.
fn median_ms(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    Ok(median(times))
}

fn bench_act(preset: &str, iters: usize, kind: DeviceKind, as_json: bool) -> Result<()> {
    if iters == 0 {
        anyhow::bail!("--iters must be positive");
    }
    let cfg = NetworkConfig::preset(preset)?;
    let dev = device(kind)?;
    let model = cfg.init(&dev)?;
    let f = cfg.feature;
    let s = cfg.image_size;
    let read = |t: Tensor<2>| t.into_data();
    let previous = || Tensor::zeros([1, 7], &dev);
    let noise = || Tensor::random([1, f], Distribution::Normal(0.0, 1.0), &dev);
    // From cached features a decision is what the agent runs: fc1 of the fusion as the sum
    // of the cached halves of each view and of the target, then controller and target
    // checker (the reference's `act_cached` likewise skips the collision head).
    let decide = |current: Tensor<2>, view_parts: Tensor<2>, target_part: Tensor<2>| {
        let first_layer = (view_parts + target_part).reshape([1, 4, f]);
        let (logits, target_check) =
            model.act_from_parts(current, first_layer, previous(), noise());
        let _ = read(logits);
        let _ = target_check.map(read);
    };
    // The full decision runs every head, like the reference's forward; as there, the
    // inputs exist before the clock starts (drawing 40,000 random pixels costs burn's
    // sampler several milliseconds, which is no part of a decision).
    let images = Tensor::<4>::random([5, cfg.in_channels(), s, s], Distribution::Default, &dev);
    let full_tensor_ms = median_ms(iters.max(20), || {
        let feats = model.phi.forward(images.clone());
        let views = feats.clone().narrow(0, 0, 4).reshape([1, 4, f]);
        let target = feats.narrow(0, 4, 1);
        let out = model.heads(views, target, previous(), noise(), None);
        let _ = read(out.logits);
        let _ = out.target_check.map(read);
        let _ = out.collision.map(read);
        Ok(())
    })?;
    // What an agent's cache holds for 4 views and a target.
    let views = Tensor::<2>::random([4, f], Distribution::Default, &dev);
    let current = views.clone().narrow(0, 0, 1);
    let view_parts = model.fuse_view_part(views);
    let target_part = model.fuse_target_part(Tensor::random([1, f], Distribution::Default, &dev));
    let cached_tensor_ms = median_ms(DECISIONS, || {
        decide(current.clone(), view_parts.clone(), target_part.clone());
        Ok(())
    })?;
    // What an agent on the CPU runs: the same decision through its packed plan, the noise
    // drawn as the agent draws it.
    let vector = |t: Tensor<2>| -> Result<Vec<f32>> {
        t.into_data()
            .try_into_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("reading features: {e:?}"))
    };
    let plan = Agent::plan_for(&model, &dev)?;
    let plan_ms = match &plan {
        Some(plan) => {
            let first_layer =
                vector((view_parts.clone() + target_part.clone()).reshape([1, 4 * f]))?;
            let controller_part = model
                .controller_view_part(current.clone())
                .map(vector)
                .transpose()?
                .unwrap_or_default();
            let mut rng = neonav_env::rng::Rng::new(0);
            Some(median_ms(DECISIONS, || {
                let eps: Vec<f32> = (0..f).map(|_| rng.normal() as f32).collect();
                plan.decide(&first_layer, &controller_part, None, &eps)?;
                Ok(())
            })?)
        }
        None => None,
    };
    // The full decision as a CPU agent without a cache would make it: the CNN through burn,
    // then every head (the collision head too, as above) through the plan.
    let full_plan_ms = match &plan {
        Some(plan) => {
            let heads = FeatureHeads::new(&model)?;
            let mut rng = neonav_env::rng::Rng::new(0);
            Some(median_ms(iters.max(20), || {
                let feats = vector(model.phi.forward(images.clone()))?;
                let eps: Vec<f32> = (0..f).map(|_| rng.normal() as f32).collect();
                heads.decide(plan, &feats[..4 * f], &feats[4 * f..], None, &eps)?;
                Ok(())
            })?)
        }
        None => None,
    };
    let cached_ms = plan_ms.unwrap_or(cached_tensor_ms);
    let full_ms = full_plan_ms.unwrap_or(full_tensor_ms);
    if !as_json {
        println!(
            "preset {preset}, {:?}: full decision {full_ms:.3} ms (through the tensor \
             operations {full_tensor_ms:.3} ms), cached {cached_ms:.4} ms (through the tensor \
             operations {cached_tensor_ms:.4} ms)",
            kind
        );
    }
    let round = |ms: f64| (ms * 10000.0).round() / 10000.0;
    println!(
        "{}",
        json!({"impl": "neonav", "preset": preset, "device": format!("{kind:?}").to_lowercase(), "threads": rayon::current_num_threads(), "decision_ms": round(full_ms), "decision_tensor_ms": round(full_tensor_ms), "decision_cached_ms": round(cached_ms), "decision_cached_tensor_ms": round(cached_tensor_ms)})
    );
    Ok(())
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Shard ingest of a learner on loopback (validated, de-duplicated, in the replay)
    /// against the same bytes over a bare loopback TCP socket; JSON keys
    /// `ingest_mb_per_s`, `raw_tcp_mb_per_s`.
    Ingest(crate::commands::ingest_bench::IngestArgs),
    /// Training speed: samples/s of forward + backward + RMSprop over a batch of random
    /// inputs (each sample: 4 views, a target and a next view), as the PyTorch reference.
    Train {
        #[arg(long, default_value = "paper")]
        preset: String,
        #[arg(long, default_value_t = 60)]
        batch: usize,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
        device: DeviceKind,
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
        BenchCommand::Train {
            preset,
            batch,
            iters,
            device,
            json,
        } => bench_train(&preset, batch, iters, device, json),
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

fn bench_render(resolution: u32, seconds: f64, seed: u64, as_json: bool) -> Result<()> {
    if !(seconds > 0.0 && seconds <= 600.0) {
        anyhow::bail!("--seconds must be in (0, 600]");
    }
    let mut cfg = GeneratorConfig {
        resolution: 16,
        ..GeneratorConfig::default()
    };
    let scene = generate_scene(&cfg, "bench", seed)?;
    cfg.resolution = resolution;
    cfg.validate()?;
    let world = World::from_meta(&scene.meta)?;
    let res = neonav_env::scene::Resolution::square(resolution);
    let views = &scene.meta.views;
    let n = res.pixels();

    // One thread: the per-core figure.
    let mut scratch = world.scratch();
    let mut depth = vec![0u16; n];
    let start = Instant::now();
    let mut rendered = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        for v in views.iter().take(256) {
            world.render(
                res,
                v.position,
                v.yaw_deg,
                None,
                &mut scratch,
                Frame {
                    depth: &mut depth,
                    rgb: None,
                    class: None,
                    instance: None,
                },
            );
        }
        rendered += views.len().min(256);
    }
    let single = rendered as f64 / start.elapsed().as_secs_f64();

    // All threads.
    let threads = rayon::current_num_threads();
    let start = Instant::now();
    let mut rendered_all = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        rendered_all += views
            .par_iter()
            .map_init(
                || (world.scratch(), vec![0u16; n]),
                |(scratch, depth), v| {
                    world.render(
                        res,
                        v.position,
                        v.yaw_deg,
                        None,
                        scratch,
                        Frame {
                            depth,
                            rgb: None,
                            class: None,
                            instance: None,
                        },
                    );
                    1usize
                },
            )
            .sum::<usize>();
    }
    let parallel = rendered_all as f64 / start.elapsed().as_secs_f64();
    if !as_json {
        println!(
            "scene: {} views, resolution {resolution}x{resolution}",
            views.len()
        );
        println!(
            "1 thread:   {single:>10.0} depth views/s  ({:.1} Mpixel/s)",
            single * n as f64 / 1e6
        );
        println!(
            "{threads} threads: {parallel:>10.0} depth views/s  ({:.0} per core)",
            parallel / threads as f64
        );
    }
    println!(
        "{}",
        json!({
            "resolution": resolution,
            "views_per_s_per_core": single.round(),
            "pixels_per_s_per_core": (single * n as f64).round(),
            "threads": threads,
            "views_per_s_all_threads": parallel.round(),
            "parallel_efficiency": (parallel / threads as f64 / single * 1000.0).round() / 1000.0,
        })
    );
    Ok(())
}
