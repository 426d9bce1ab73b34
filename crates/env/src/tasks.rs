//! Navigation tasks: (scene, target, start view).
//!
//! The training sampler follows the reference code: with probability 1/7 the start lies
//! within 2 actions of the goal's success region (so that stopping is learned as often as
//! any one move), otherwise at least 3 actions away. Evaluation uses fixed task files drawn
//! by the same sampler from a recorded seed, with the paper's difficulty figure P: the share
//! of tasks whose geodesic / euclidean distance ratio lies in [1, 1.1] (tasks that start at
//! the target's position count as straight).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};
use crate::expert::SceneExperts;
use crate::geometry::distance;
use crate::rng::Rng;
use crate::scene::Scene;

pub const TASKS_FORMAT: &str = "neonav-tasks";
pub const TASKS_VERSION: u32 = 1;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplerConfig {
    /// Probability of a start near the goal.
    pub near_probability: f64,
    /// Near starts are 1..=near_max_actions actions from the success region.
    pub near_max_actions: u32,
    /// Other starts are at least this many actions away.
    pub far_min_actions: u32,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            near_probability: 1.0 / 7.0,
            near_max_actions: 2,
            far_min_actions: 3,
        }
    }
}

/// One navigation task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    pub id: u32,
    pub scene: String,
    pub target: u32,
    pub start: u32,
    /// Fewest moves from the start into the success region (stop not counted).
    pub shortest_moves: u32,
    /// Shortest travelled distance from the start's position to the target's position.
    pub geodesic_m: f64,
    pub euclidean_m: f64,
    /// Where a task read from a task list came from: its start and goal image names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<TaskSource>,
}

/// A listed task's start and goal, by the source images' names.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSource {
    pub start_image: String,
    pub goal_image: String,
}

impl Task {
    /// A task with its distances: `geodesic` is [`geodesic_metres`] to the target's view.
    pub fn measured(
        id: u32,
        scene: &Scene,
        target: u32,
        start: u32,
        shortest_moves: u32,
        geodesic: &[f64],
    ) -> Task {
        let round = |x: f64| (x * 1e4).round() / 1e4;
        let target_view = scene.target(target).view;
        Task {
            id,
            scene: scene.name().to_string(),
            target,
            start,
            shortest_moves,
            geodesic_m: round(geodesic[start as usize]),
            euclidean_m: round(distance(
                scene.view(start).position,
                scene.view(target_view).position,
            )),
            source: None,
        }
    }

    /// The paper's SPL path length l: the shortest moves plus the final stop.
    pub fn shortest_actions(&self) -> u32 {
        self.shortest_moves + 1
    }

    fn is_straight(&self) -> bool {
        if self.euclidean_m <= 1e-9 {
            return true;
        }
        let ratio = self.geodesic_m / self.euclidean_m;
        (1.0 - 1e-9..=1.1).contains(&ratio)
    }
}

/// A fixed evaluation task set, as stored in `tasks/<split>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    pub format: String,
    pub version: u32,
    pub split: String,
    pub seed: u64,
    pub sampler: SamplerConfig,
    /// Share of tasks whose geodesic / euclidean ratio is in [1, 1.1].
    pub difficulty_p: f64,
    pub mean_shortest_moves: f64,
    pub tasks: Vec<Task>,
}

impl TaskFile {
    /// A task file of `tasks`, with their difficulty figures.
    pub fn new(split: &str, seed: u64, sampler: SamplerConfig, tasks: Vec<Task>) -> TaskFile {
        let mean =
            tasks.iter().map(|t| t.shortest_moves as f64).sum::<f64>() / tasks.len().max(1) as f64;
        TaskFile {
            format: TASKS_FORMAT.into(),
            version: TASKS_VERSION,
            split: split.into(),
            seed,
            sampler,
            difficulty_p: (difficulty_p(&tasks) * 1e4).round() / 1e4,
            mean_shortest_moves: (mean * 1e3).round() / 1e3,
            tasks,
        }
    }
}

/// Share of straight tasks (the paper's P).
pub fn difficulty_p(tasks: &[Task]) -> f64 {
    if tasks.is_empty() {
        return 0.0;
    }
    tasks.iter().filter(|t| t.is_straight()).count() as f64 / tasks.len() as f64
}

/// Travelled metres from every view to the target's position (rotations are free), by
/// Dijkstra over reversed transitions.
pub fn geodesic_metres(scene: &Scene, target_view: u32) -> Vec<f64> {
    #[derive(PartialEq)]
    struct Item(f64, u32);
    impl Eq for Item {}
    impl PartialOrd for Item {
        fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
            Some(self.cmp(other))
        }
    }
    impl Ord for Item {
        fn cmp(&self, other: &Self) -> Ordering {
            other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
        }
    }
    let n = scene.num_views();
    let mut pred: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    for v in &scene.meta.views {
        for w in v.transitions.to_array().into_iter().flatten() {
            let len = distance(v.position, scene.view(w).position);
            pred[w as usize].push((v.id, len));
        }
    }
    let goal = scene.view(target_view).position;
    let mut dist = vec![f64::INFINITY; n];
    let mut heap = BinaryHeap::new();
    for v in &scene.meta.views {
        if distance(v.position, goal) < 1e-9 {
            dist[v.id as usize] = 0.0;
            heap.push(Item(0.0, v.id));
        }
    }
    while let Some(Item(d, v)) = heap.pop() {
        if d > dist[v as usize] {
            continue;
        }
        for &(u, len) in &pred[v as usize] {
            let nd = d + len;
            if nd < dist[u as usize] - 1e-12 {
                dist[u as usize] = nd;
                heap.push(Item(nd, u));
            }
        }
    }
    dist
}

/// Start views grouped by distance class for one (scene, target).
struct StartPools {
    near: Vec<u32>,
    far: Vec<u32>,
}

/// Draws tasks from a set of scenes.
pub struct TaskSampler<'a> {
    scenes: Vec<(&'a Scene, &'a SceneExperts)>,
    config: SamplerConfig,
    /// pools[scene][target]
    pools: Vec<Vec<StartPools>>,
}

impl<'a> TaskSampler<'a> {
    pub fn new(scenes: Vec<(&'a Scene, &'a SceneExperts)>, config: SamplerConfig) -> Result<Self> {
        if scenes.is_empty() {
            return Err(EnvError::config("task sampler", "no scenes"));
        }
        if !(0.0..=1.0).contains(&config.near_probability) || config.near_max_actions == 0 {
            return Err(EnvError::config(
                "task sampler",
                "near_probability must be in [0, 1] and near_max_actions at least 1",
            ));
        }
        let pools = scenes
            .iter()
            .map(|(_, experts)| {
                experts
                    .experts
                    .iter()
                    .map(|e| {
                        let mut near = Vec::new();
                        let mut far = Vec::new();
                        for (v, &d) in e.distance.iter().enumerate() {
                            let d = d as u32;
                            if d == crate::graph::UNREACHABLE as u32 || d == 0 {
                                continue;
                            }
                            if d <= config.near_max_actions {
                                near.push(v as u32);
                            }
                            if d >= config.far_min_actions {
                                far.push(v as u32);
                            }
                        }
                        StartPools { near, far }
                    })
                    .collect()
            })
            .collect::<Vec<Vec<StartPools>>>();
        if pools
            .iter()
            .all(|p| p.iter().all(|t| t.near.is_empty() && t.far.is_empty()))
        {
            return Err(EnvError::config(
                "task sampler",
                "no scene has a target with a valid start",
            ));
        }
        Ok(Self {
            scenes,
            config,
            pools,
        })
    }

    /// (scene index, target, start view, shortest moves).
    pub fn sample(&self, rng: &mut Rng) -> (usize, u32, u32, u32) {
        loop {
            let s = rng.below(self.scenes.len());
            let (_, experts) = self.scenes[s];
            if experts.experts.is_empty() {
                continue;
            }
            let t = rng.below(experts.experts.len());
            let pools = &self.pools[s][t];
            let near = rng.chance(self.config.near_probability);
            let pool = match (near, pools.near.is_empty(), pools.far.is_empty()) {
                (_, true, true) => continue,
                (true, false, _) | (false, false, true) => &pools.near,
                _ => &pools.far,
            };
            let start = pool[rng.below(pool.len())];
            let d = experts.experts[t].distance[start as usize] as u32;
            return (s, t as u32, start, d);
        }
    }

    /// A fixed task set of `count` tasks.
    pub fn task_file(&self, split: &str, count: usize, seed: u64) -> TaskFile {
        let mut rng = Rng::new(seed);
        let mut geodesic_cache: std::collections::HashMap<(usize, u32), Vec<f64>> =
            Default::default();
        let mut tasks = Vec::with_capacity(count);
        for id in 0..count {
            let (s, target, start, moves) = self.sample(&mut rng);
            let scene = self.scenes[s].0;
            let target_view = scene.target(target).view;
            let geo = geodesic_cache
                .entry((s, target))
                .or_insert_with(|| geodesic_metres(scene, target_view));
            tasks.push(Task::measured(id as u32, scene, target, start, moves, geo));
        }
        TaskFile::new(split, seed, self.config, tasks)
    }
}
