//! The model crate's training and acting on the tiny preset: relabelling on hand-made graphs,
//! checkpoints, deterministic evaluation and resumed runs. The helpers are here; the tests
//! are grouped by subject in the modules below, all one test binary.

use std::path::Path;

use burn::tensor::Device;
use neonav_env::Action;
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::metrics::Summary;
use neonav_env::tasks::{SamplerConfig, TaskSampler};
use neonav_env::testing::corridor_with_images;
use neonav_model::acting::evaluate::{Acting, evaluate_model};
use neonav_model::checkpoint::{self, OPTIMIZER, WEIGHTS};
use neonav_model::config::{LatentStd, LossConfig, NetworkConfig};
use neonav_model::training::rollouts::relabel;
use neonav_model::training::run::{TrainOptions, checkpoints_dir, train};
use neonav_model::training::trainer::{OptimConfig, Trainer};

#[path = "../common/mod.rs"]
mod common;
use common::Perturb;

mod acting;
mod actor_critic;
mod backbone;
mod checkpoints;
mod memory;
mod rmsprop;
mod rollouts;
mod runs;

fn view(p: u32, h: u32) -> u32 {
    p * 4 + h
}

fn tiny_trainer(device: &Device) -> Trainer {
    Trainer::new(
        NetworkConfig::preset("tiny").unwrap(),
        LossConfig::reference(),
        OptimConfig::default(),
        device,
    )
    .unwrap()
}

/// A corridor scene with images, its experts and `n` sampled test tasks.
fn corridor_tasks(
    n: usize,
) -> (
    neonav_env::scene::Scene,
    SceneExperts,
    Vec<neonav_env::tasks::Task>,
) {
    let scene = corridor_with_images(6, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let sampler = TaskSampler::new(vec![(&scene, &experts)], SamplerConfig::default()).unwrap();
    let tasks = sampler.task_file("test", n, 1).tasks;
    (scene, experts, tasks)
}

/// A tiny generated dataset with `tasks` tasks, an empty run directory and tiny-preset
/// options for them (the directories live as long as the guards).
fn tiny_run(tasks: usize) -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), tasks).unwrap();
    let run = tempfile::tempdir().unwrap();
    let mut o = TrainOptions::new(data.path().to_path_buf(), run.path().to_path_buf());
    o.recipe.preset = "tiny".parse().unwrap();
    (data, run, o)
}

/// `tiny_run` options for one update of one short segment, checkpointed, not evaluated.
fn one_update_run() -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let (data, run, mut o) = tiny_run(10);
    o.steps = 1;
    o.checkpoint_every = 1;
    o.eval_every = 0;
    o.recipe.rollout.segments = 1;
    o.recipe.rollout.segment_len = 2;
    (data, run, o)
}

/// `evaluate_model` on depth input, without progress reports.
fn evaluate_depth(
    model: &neonav_model::NeoNav,
    dev: &Device,
    pairs: &[(&neonav_env::Scene, &SceneExperts)],
    tasks: &[neonav_env::tasks::Task],
    acting: Acting,
) -> neonav_model::Result<Vec<neonav_env::episode::EpisodeResult>> {
    evaluate_model(
        model,
        dev,
        neonav_env::Modality::Depth,
        pairs,
        tasks,
        acting,
        |_, _| {},
    )
}

/// A collector of `config` on one scene with the default sampler.
fn collector_on<'a>(
    scene: &'a neonav_env::scene::Scene,
    experts: &'a SceneExperts,
    config: neonav_model::training::rollouts::RolloutConfig,
    seed: u64,
) -> neonav_model::training::rollouts::Collector<'a> {
    neonav_model::training::rollouts::Collector::new(
        vec![(scene, experts)],
        SamplerConfig::default(),
        config,
        seed,
    )
    .unwrap()
}

/// Always moves forward.
struct Forward;

impl neonav_env::episode::Policy for Forward {
    fn act(&mut self, _: &neonav_env::episode::StepInput<'_>) -> Action {
        Action::Forward
    }
}
