//! Evaluation of a trained network on fixed task files, keyed by (scene, task id) like
//! habitat-lab. Action sampling is reseeded per episode from (seed, task id), so a result
//! does not depend on the order in which episodes run.

use burn::tensor::Device;
use neonav_env::episode::{EpisodeResult, MAX_ACTIONS, RandomPolicy, run_episode};
use neonav_env::expert::SceneExperts;
use neonav_env::rng::mix_seed;
use neonav_env::scene::Scene;
use neonav_env::tasks::Task;

use crate::acting::agent::{Agent, DEFAULT_REVISIT_PENALTY, DEFAULT_STOP_THRESHOLD};
use crate::error::{ModelError, Result};
use crate::network::NeoNav;

/// How episodes pick actions: the sampling seed, argmax instead of sampling, the
/// target checker's probability above which the agent stops, and the logit a move loses
/// per earlier time it was taken from the same panorama (see `Agent`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Acting {
    pub seed: u64,
    pub greedy: bool,
    pub stop_threshold: f32,
    pub revisit_penalty: f32,
}

impl Acting {
    pub fn new(seed: u64, greedy: bool) -> Self {
        Self {
            seed,
            greedy,
            stop_threshold: DEFAULT_STOP_THRESHOLD,
            revisit_penalty: DEFAULT_REVISIT_PENALTY,
        }
    }

    pub fn with_stop_threshold(self, stop_threshold: f32) -> Self {
        Self {
            stop_threshold,
            ..self
        }
    }

    pub fn with_revisit_penalty(self, revisit_penalty: f32) -> Self {
        Self {
            revisit_penalty,
            ..self
        }
    }
}

impl Default for Acting {
    fn default() -> Self {
        Self::new(0, false)
    }
}

/// Runs every task with the network (an inference copy on `device`).
pub fn evaluate_model(
    model: &NeoNav,
    device: &Device,
    modality: neonav_env::Modality,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    acting: Acting,
    progress: impl FnMut(usize, usize),
) -> Result<Vec<EpisodeResult>> {
    let plan = Agent::plan_for(model, device)?;
    let agent = Agent::with_plan(model, device, modality, acting.seed, acting.greedy, plan);
    run_tasks(agent, scenes, tasks, acting, progress)
}

fn run_tasks(
    mut agent: Agent<'_>,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    acting: Acting,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<EpisodeResult>> {
    agent.set_acting(&acting)?;
    let mut results = Vec::with_capacity(tasks.len());
    for (i, task) in tasks.iter().enumerate() {
        let (scene, experts) = find(scenes, task)?;
        agent.reseed(mix_seed(&[acting.seed, task.id as u64]));
        let expert = experts.target(task.target);
        results.push(run_episode(scene, expert, task, &mut agent, MAX_ACTIONS));
        progress(i + 1, tasks.len());
    }
    Ok(results)
}

/// Episodes per parallel chunk: the unit of work and of progress reports.
pub const PARALLEL_CHUNK: usize = 8;

/// `evaluate_model` with the tasks split into chunks that run in parallel on rayon (one
/// agent each). Per-episode seeding makes the results those of the sequential run.
/// `on_chunk` hears each finished chunk (to store it, or to count progress); an error from
/// it stops the evaluation.
pub fn evaluate_model_parallel(
    model: &NeoNav,
    device: &Device,
    modality: neonav_env::Modality,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    acting: Acting,
    on_chunk: impl Fn(&[EpisodeResult]) -> Result<()> + Sync,
) -> Result<Vec<EpisodeResult>> {
    use rayon::prelude::*;
    let plan = Agent::plan_for(model, device)?;
    let parts: Vec<Result<Vec<EpisodeResult>>> = tasks
        .par_chunks(PARALLEL_CHUNK)
        .map(|part| {
            let agent = Agent::with_plan(
                model,
                device,
                modality,
                acting.seed,
                acting.greedy,
                plan.clone(),
            );
            let results = run_tasks(agent, scenes, part, acting, |_, _| {})?;
            on_chunk(&results)?;
            Ok(results)
        })
        .collect();
    let mut all = Vec::with_capacity(tasks.len());
    for part in parts {
        all.extend(part?);
    }
    Ok(all)
}

/// The `random` baseline on the same tasks.
pub fn evaluate_random(
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    seed: u64,
) -> Result<Vec<EpisodeResult>> {
    tasks
        .iter()
        .map(|task| {
            let (scene, experts) = find(scenes, task)?;
            let mut policy = RandomPolicy::new(mix_seed(&[seed, task.id as u64]));
            Ok(run_episode(
                scene,
                experts.target(task.target),
                task,
                &mut policy,
                MAX_ACTIONS,
            ))
        })
        .collect()
}

pub(crate) fn find<'a>(
    scenes: &'a [(&'a Scene, &'a SceneExperts)],
    task: &Task,
) -> Result<(&'a Scene, &'a SceneExperts)> {
    let (scene, experts) = scenes
        .iter()
        .find(|(s, _)| s.name() == task.scene)
        .ok_or_else(|| {
            ModelError::Data(format!(
                "task {} names scene {} which is not loaded",
                task.id, task.scene
            ))
        })?;
    if task.target as usize >= experts.experts.len() {
        return Err(ModelError::Data(format!(
            "task {} names target {} out of range",
            task.id, task.target
        )));
    }
    Ok((*scene, *experts))
}
