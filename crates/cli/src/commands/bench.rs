//! `neonav bench …`: figures, never pass/fail.

use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use neonav_env::generator::{GeneratorConfig, generate_scene};
use neonav_env::render::{Frame, World};
use rayon::prelude::*;
use serde_json::json;

#[derive(Subcommand)]
pub enum BenchCommand {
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
