//! Episodes: a policy acts from the 4-view panorama, the target image and its previous
//! action until it says stop or runs out of actions.
//!
//! A blocked move is a collision: the agent stays where it is and the step still counts.
//! Success needs a stop inside the target's success region; SPL weighs success by
//! l / max(l, p), with l the shortest path in actions and p the actions taken, both
//! counting the final stop. The dataset's rule says whether l leads into the success region
//! (the default) or to where the agent stopped (the paper's code).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::action::{Action, NUM_MOVES};
use crate::expert::{Expert, SceneExperts, SplPath};
use crate::graph;
use crate::rng::{Rng, mix_seed};
use crate::scene::Scene;
use crate::tasks::Task;

/// The paper's episode limit.
pub const MAX_ACTIONS: usize = 100;

/// What a policy sees at one step. Views are given by id: a learned policy reads their
/// pixels from `scene` (and may cache per-view features); it must not use the graph.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    pub scene: &'a Scene,
    /// The current view and the views at +90°, +180°, +270°.
    pub panorama: [u32; 4],
    /// The target view (its image is the goal picture).
    pub target_view: u32,
    /// `None` at the first step.
    pub previous: Option<Action>,
    pub step: usize,
}

/// Anything that picks actions from observations.
///
/// A policy with memory carries a recurrent state through an episode and clears it when
/// `StepInput::step` is 0. Whoever plays several trajectories with one policy in turn (a
/// rollout collector's streams) swaps each trajectory's state in and out through
/// `recurrent_state` and `set_recurrent_state`; a policy without memory has none.
pub trait Policy {
    fn act(&mut self, input: &StepInput<'_>) -> Action;

    /// The state the next `act` continues from (`None`: none, or a fresh episode's).
    fn recurrent_state(&self) -> Option<Vec<f32>> {
        None
    }

    /// Continues from `state` at the next `act` (`None`: a fresh episode's state).
    fn set_recurrent_state(&mut self, _state: Option<Vec<f32>>) {}

    /// Whether the policy carries a recurrent state: then it must see every step of an
    /// episode, also those whose action someone else chose.
    fn has_memory(&self) -> bool {
        false
    }

    /// The distribution over the six moves that the last `act` drew its move from (or
    /// would have, where it stopped), indexed by action id: what an off-policy correction
    /// divides by. `None` for a policy that does not sample its moves.
    fn move_probabilities(&self) -> Option<[f32; NUM_MOVES]> {
        None
    }
}

/// Uniform over all seven actions.
pub struct RandomPolicy {
    rng: Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, _input: &StepInput<'_>) -> Action {
        Action::ALL[self.rng.below(Action::ALL.len())]
    }
}

/// The privileged expert: takes an optimal action at every step (the first in id order,
/// or a seeded random one among all optimal actions).
pub struct OraclePolicy<'a> {
    expert: &'a Expert,
    rng: Option<Rng>,
}

impl<'a> OraclePolicy<'a> {
    pub fn new(expert: &'a Expert) -> Self {
        Self { expert, rng: None }
    }
    pub fn sampling(expert: &'a Expert, seed: u64) -> Self {
        Self {
            expert,
            rng: Some(Rng::new(seed)),
        }
    }
}

impl Policy for OraclePolicy<'_> {
    fn act(&mut self, input: &StepInput<'_>) -> Action {
        let set = self.expert.optimal_actions(input.panorama[0]);
        let choice = match &mut self.rng {
            Some(rng) if set.len() > 1 => set.iter().nth(rng.below(set.len())),
            _ => set.first(),
        };
        choice.unwrap_or(Action::Stop)
    }
}

/// One step of an episode's trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub view: u32,
    pub action: Action,
    pub collided: bool,
}

/// The outcome of one episode, keyed by (scene, task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub scene: String,
    pub task: u32,
    pub success: bool,
    pub spl: f64,
    pub collisions: u32,
    /// Actions taken, the final stop included.
    pub actions: u32,
    /// Shortest path length in actions, the final stop included.
    pub shortest_actions: u32,
    pub stopped: bool,
    pub final_view: u32,
    /// The fewest actions from any view the episode stood on to the success region: 0
    /// when it passed through the goal (and, if it failed, did not stop there). `None`
    /// where the path is not known, as for results read back from a store.
    #[serde(default)]
    pub closest_actions: Option<u32>,
    pub trace: Vec<StepRecord>,
}

/// SPL of one episode: S · l / max(l, p).
pub fn spl(success: bool, shortest: u32, taken: u32) -> f64 {
    if !success || shortest == 0 {
        return 0.0;
    }
    shortest as f64 / shortest.max(taken) as f64
}

/// The fewest moves from view `from` to view `to` (`to` is reachable: the agent got there).
fn moves_between(scene: &Scene, from: u32, to: u32) -> u32 {
    let dist = graph::bfs_distances(&graph::successors(&scene.transition_table()), &[from]);
    dist[to as usize] as u32
}

/// Runs one episode of `policy` on `task`.
pub fn run_episode(
    scene: &Scene,
    expert: &Expert,
    task: &Task,
    policy: &mut dyn Policy,
    max_actions: usize,
) -> EpisodeResult {
    let target_view = scene.target(task.target).view;
    let mut view = task.start;
    let mut previous = None;
    let mut trace = Vec::new();
    let mut collisions = 0;
    let mut stopped = false;
    for step in 0..max_actions {
        let Some(panorama) = scene.panorama(view) else {
            break;
        };
        let action = policy.act(&StepInput {
            scene,
            panorama,
            target_view,
            previous,
            step,
        });
        let mut collided = false;
        if action == Action::Stop {
            trace.push(StepRecord {
                view,
                action,
                collided,
            });
            stopped = true;
            break;
        }
        match scene.next(view, action) {
            Some(next) => view = next,
            None => {
                collided = true;
                collisions += 1;
            }
        }
        trace.push(StepRecord {
            view,
            action,
            collided,
        });
        previous = Some(action);
    }
    let success = stopped && expert.in_success_region(view);
    let actions = trace.len() as u32;
    let closest_actions = std::iter::once(task.start)
        .chain(trace.iter().map(|s| s.view))
        .filter_map(|v| expert.distance(v))
        .min();
    let shortest = match expert.spl {
        SplPath::ToRegion => expert
            .distance(task.start)
            .map(|d| d + 1)
            .unwrap_or(task.shortest_actions()),
        // Only a success scores, so only then is the path to the stop worth a search.
        SplPath::ToStop if success => moves_between(scene, task.start, view) + 1,
        SplPath::ToStop => task.shortest_actions(),
    };
    EpisodeResult {
        scene: scene.name().to_string(),
        task: task.id,
        success,
        spl: spl(success, shortest, actions),
        collisions,
        actions,
        shortest_actions: shortest,
        stopped,
        final_view: view,
        closest_actions,
        trace,
    }
}

/// Evaluates tasks in parallel. `make_policy(task, seed)` builds a fresh policy per
/// episode; seeds derive from `seed` and the task id, so results do not depend on the
/// number of threads.
pub fn evaluate<F>(
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    seed: u64,
    make_policy: F,
) -> Vec<EpisodeResult>
where
    F: for<'e> Fn(&Task, &'e Expert, u64) -> Box<dyn Policy + 'e> + Sync,
{
    tasks
        .par_iter()
        .filter_map(|task| {
            let (scene, experts) = scenes.iter().find(|(s, _)| s.name() == task.scene)?;
            let expert = experts.experts.get(task.target as usize)?;
            let mut policy = make_policy(task, expert, mix_seed(&[seed, task.id as u64]));
            Some(run_episode(
                scene,
                expert,
                task,
                policy.as_mut(),
                MAX_ACTIONS,
            ))
        })
        .collect()
}
