//! Evaluation of a trained network on fixed task files, keyed by (scene, task id) like
//! habitat-lab. Action sampling is reseeded per episode from (seed, task id), so a result
//! does not depend on the order in which episodes run.

use burn::tensor::Device;
use neonav_env::episode::{EpisodeResult, MAX_ACTIONS, RandomPolicy, run_episode};
use neonav_env::expert::SceneExperts;
use neonav_env::rng::mix_seed;
use neonav_env::scene::Scene;
use neonav_env::tasks::Task;

use crate::error::{ModelError, Result};
use crate::network::NeoNav;
use crate::policy::Agent;

/// How episodes pick actions: the sampling seed, and argmax instead of sampling.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Acting {
    pub seed: u64,
    pub greedy: bool,
}

/// Runs every task with the network (an inference copy on `device`).
pub fn evaluate_model(
    model: &NeoNav,
    device: &Device,
    modality: neonav_env::Modality,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    acting: Acting,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<EpisodeResult>> {
    let Acting { seed, greedy } = acting;
    let mut agent = Agent::new(model, device, modality, seed, greedy);
    let mut results = Vec::with_capacity(tasks.len());
    for (i, task) in tasks.iter().enumerate() {
        let (scene, experts) = find(scenes, task)?;
        agent.reseed(mix_seed(&[seed, task.id as u64]));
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
    let parts: Vec<Result<Vec<EpisodeResult>>> = tasks
        .par_chunks(PARALLEL_CHUNK)
        .map(|part| {
            let results = evaluate_model(model, device, modality, scenes, part, acting, |_, _| {})?;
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
