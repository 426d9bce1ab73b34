//! `neonav navigate`: one episode of a checkpoint, drawn as its path on the top-down map
//! (green start, red end, orange goal) beside the start, goal and final views.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use neonav_env::dataset::Dataset;
use neonav_env::episode::{MAX_ACTIONS, run_episode};
use neonav_env::expert::SceneExperts;
use neonav_env::picture::{PathOverlay, map_image, side_by_side, stacked, view_image};
use neonav_env::rng::mix_seed;
use neonav_model::acting::agent::Agent;
use neonav_model::checkpoint;

use crate::commands::acting::ActingArgs;
use crate::commands::device::{DeviceKind, device};
use crate::commands::train::resolve_checkpoint;

#[derive(Args)]
pub struct NavigateArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    data: PathBuf,
    #[arg(long)]
    scene: String,
    /// Task id in the split's task file.
    #[arg(long)]
    task: u32,
    #[arg(long, default_value = "test")]
    split: String,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    acting: ActingArgs,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
}

pub fn run_navigate(args: NavigateArgs) -> Result<()> {
    let dataset = Dataset::open(&args.data)?;
    let names = dataset.split(&args.split)?;
    if !names.contains(&args.scene) {
        bail!("scene {:?} is not in split {}", args.scene, args.split);
    }
    let scenes = dataset.load_split(&args.split)?;
    let file = dataset.load_tasks(&args.split, &scenes)?;
    let task = file
        .tasks
        .iter()
        .find(|t| t.id == args.task)
        .with_context(|| format!("task {} is not in the {} task file", args.task, args.split))?;
    if task.scene != args.scene {
        bail!(
            "task {} belongs to scene {}, not {}",
            task.id,
            task.scene,
            args.scene
        );
    }
    let scene = scenes
        .iter()
        .find(|s| s.name() == args.scene)
        .context("scene loaded")?;
    let experts = SceneExperts::new(scene, dataset.meta.success);
    let dir = resolve_checkpoint(&args.checkpoint)?;
    let dev = device(args.device)?;
    let (model, meta) = checkpoint::load_model(&dir, &dev)?;
    let acting = args.acting.resolve(args.seed, &meta)?;
    let mut agent = Agent::new(
        &model,
        &dev,
        meta.network.modality,
        mix_seed(&[args.seed, task.id as u64]),
        acting.greedy,
    )?;
    agent.set_acting(&acting)?;
    let result = run_episode(
        scene,
        experts.target(task.target),
        task,
        &mut agent,
        MAX_ACTIONS,
    );

    let mut points = vec![scene.view(task.start).position];
    points.extend(result.trace.iter().map(|s| scene.view(s.view).position));
    let target_view = scene.target(task.target).view;
    let overlay = PathOverlay {
        points,
        start: Some(scene.view(task.start).position),
        goal: Some(scene.view(target_view).position),
        end: Some(scene.view(result.final_view).position),
    };
    let map = map_image(scene, Some(&overlay));
    let k = (160 / scene.observations.resolution.width).max(1);
    let frames = stacked(
        &[
            view_image(scene, task.start, k),
            view_image(scene, target_view, k),
            view_image(scene, result.final_view, k),
        ],
        6,
    );
    let picture = side_by_side(&[map, frames], 8);
    picture
        .save_with_format(&args.out, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "task {} in {}: {} after {} actions (shortest {}), {} collisions, SPL {:.3}; wrote {} (right: start, goal, final view)",
        task.id,
        task.scene,
        if result.success { "success" } else { "failure" },
        result.actions,
        result.shortest_actions,
        result.collisions,
        result.spl,
        args.out.display()
    );
    Ok(())
}
