//! Depth rendering speed: views and pixels per second on one thread (the per-core figure)
//! and on every thread of the pool, over the views of one generated home.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{EnvError, Result};
use crate::generator::{GeneratorConfig, generate_scene};
use crate::render::{Frame, World};
use crate::scene::Resolution;

#[derive(Debug, Clone, Serialize)]
pub struct RenderSpeed {
    pub resolution: u32,
    pub views: usize,
    pub views_per_s_per_core: f64,
    pub pixels_per_s_per_core: f64,
    pub threads: usize,
    pub views_per_s_all_threads: f64,
    /// All threads' rate over threads × one thread's.
    pub parallel_efficiency: f64,
}

/// Renders the views of home `seed` at `resolution` for `seconds` on one thread, then as
/// long on all threads.
pub fn render_speed(resolution: u32, seconds: f64, seed: u64) -> Result<RenderSpeed> {
    if !(seconds > 0.0 && seconds <= 600.0) {
        return Err(EnvError::Config {
            what: "--seconds".into(),
            reason: format!("must be in (0, 600], not {seconds}"),
        });
    }
    let mut cfg = GeneratorConfig {
        resolution: 16,
        ..GeneratorConfig::default()
    };
    let scene = generate_scene(&cfg, "bench", seed)?;
    cfg.resolution = resolution;
    cfg.validate()?;
    let world = World::from_meta(&scene.meta)?;
    let res = Resolution::square(resolution);
    let views = &scene.meta.views;
    let n = res.pixels();
    let render = |scratch: &mut _, depth: &mut [u16], v: &crate::scene::View| {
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
    };

    let mut scratch = world.scratch();
    let mut depth = vec![0u16; n];
    let start = Instant::now();
    let mut rendered = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        for v in views.iter().take(256) {
            render(&mut scratch, &mut depth, v);
        }
        rendered += views.len().min(256);
    }
    let single = rendered as f64 / start.elapsed().as_secs_f64();

    let threads = rayon::current_num_threads();
    let start = Instant::now();
    let mut rendered_all = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        rendered_all += views
            .par_iter()
            .map_init(
                || (world.scratch(), vec![0u16; n]),
                |(scratch, depth), v| {
                    render(scratch, depth, v);
                    1usize
                },
            )
            .sum::<usize>();
    }
    let parallel = rendered_all as f64 / start.elapsed().as_secs_f64();
    Ok(RenderSpeed {
        resolution,
        views: views.len(),
        views_per_s_per_core: single.round(),
        pixels_per_s_per_core: (single * n as f64).round(),
        threads,
        views_per_s_all_threads: parallel.round(),
        parallel_efficiency: (parallel / threads as f64 / single * 1000.0).round() / 1000.0,
    })
}
