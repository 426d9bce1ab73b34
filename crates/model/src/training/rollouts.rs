//! Training data: on-policy rollouts with expert relabelling, pure expert rollouts, or a
//! β-mixture of the two, cut into segments of consecutive steps; or expert-labelled states
//! sampled around the goals (`RolloutConfig::expert_states`).
//!
//! Sampled states cover every view near a goal, not only those a policy happens to visit,
//! and every sample is a new (home, goal, view): with hundreds of homes that is what lets
//! a model learn to compare views with a goal instead of learning one home's map. Each
//! sample stands alone: its label is a random optimal action, its previous action a random
//! one (or none), so that the controller learns to give the previous action no weight.
//!
//! The worker executes the policy's action; the label is that action when it shortened the
//! geodesic distance, otherwise the expert's first optimal action; inside the success
//! region the label is stop. The NEO target is the front view the label action reaches
//! (the current view for stop). Collision labels are 1 for every blocked move.

use neonav_env::episode::{Policy, StepInput};
use neonav_env::expert::SceneExperts;
use neonav_env::reward::StepOutcome;
use neonav_env::rng::Rng;
use neonav_env::scene::Scene;
use neonav_env::tasks::{SamplerConfig, TaskSampler};
use neonav_env::{Action, NUM_ACTIONS};
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// One labelled step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// Index of the scene in the collector's scene list.
    pub scene: usize,
    pub panorama: [u32; 4],
    pub target_view: u32,
    /// The front view reached by the label action.
    pub next_view: u32,
    pub label: Action,
    pub previous: Option<Action>,
    /// Blocked actions (stop never is).
    pub collision: [bool; NUM_ACTIONS],
    pub stop: bool,
    /// Actions to the success region before this step.
    pub distance: u32,
    /// The action that was executed.
    pub executed: Action,
    /// An episode begins at this step (a recurrent state is zeroed before it).
    #[serde(default)]
    pub episode_start: bool,
    /// The acting policy's recurrent state before this step, when it has one: where a
    /// segment that begins here starts its unroll in training.
    #[serde(default)]
    pub memory: Option<Vec<f32>>,
    /// Actions to the success region before this step minus after it (0 for a stop or a
    /// blocked move): what the reward pays for.
    #[serde(default)]
    pub progress: i32,
    /// The probability with which the acting behaviour (the policy, mixed with the expert
    /// as `expert_mix` says) chose the executed move, for the off-policy correction of an
    /// actor-critic update; `None` where it is not known (a stop, a greedy or expert-only
    /// collector).
    #[serde(default)]
    pub behaviour: Option<f32>,
}

impl Step {
    /// What the reward of this step is computed from.
    pub fn outcome(&self) -> StepOutcome {
        StepOutcome {
            progress: self.progress,
            succeeded: self.executed == Action::Stop && self.stop,
            collided: self.executed.is_move() && self.collision[self.executed.id()],
        }
    }
}

/// Consecutive steps of one trajectory (a new one begins inside it when the first ends
/// early).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub steps: Vec<Step>,
}

/// How actions are chosen during collection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RolloutConfig {
    pub segments: usize,
    pub segment_len: usize,
    /// Probability that a step executes the expert's action instead of the policy's
    /// (0: on-policy, 1: behaviour cloning).
    pub expert_mix: f64,
    /// Where the expert's share ends (absent: it stays `expert_mix`): DAgger's decaying β.
    /// It falls linearly from `expert_mix` to this over `expert_mix_updates` updates, so
    /// that the policy first sees the states of good trajectories and then, more and more,
    /// the states its own choices lead to.
    #[serde(default)]
    pub expert_mix_final: Option<f64>,
    /// Updates over which the expert's share falls to `expert_mix_final`.
    #[serde(default)]
    pub expert_mix_updates: u64,
    pub max_episode_actions: usize,
    /// Share of training starts near the goal, instead of the dataset's own (1/7 by
    /// default). Near starts are where the stop label and the final approach are learnt.
    #[serde(default)]
    pub near_probability: Option<f64>,
    /// Label independent states sampled around the goals instead of rolling out (see the
    /// module doc); `near_probability` is then the share within `NEAR_STATE_ACTIONS` of the
    /// success region, the rest uniform within `MAX_STATE_ACTIONS`.
    #[serde(default)]
    pub expert_states: bool,
    /// Go on with each stream's episode from one update's segment to the next, instead of
    /// starting a fresh task for every segment: a recurrent policy then trains on the
    /// states of long episodes (where it has wandered, and must remember it), each segment
    /// from the state it was acted with.
    #[serde(default)]
    pub continue_episodes: bool,
    /// Beside the rollout segments, this many expert-labelled states sampled around the
    /// goals (as `expert_states` draws them), each a segment of one step that begins an
    /// episode: the breadth of sampled states (every one a new home, goal and view) with the
    /// trajectories a recurrent policy needs.
    #[serde(default)]
    pub sampled_states: usize,
    /// The first this many steps of a segment whose recurrent state was carried in (not
    /// reset at an episode start) refresh that state with the weights being trained and
    /// carry no loss (R2D2's burn-in): the carried state was computed by the policy that
    /// acted, through the service several versions older than the one trained.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub burn_in: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Sampled states lie at most this many actions from the success region (the test tasks'
/// starts lie within 37).
pub const MAX_STATE_ACTIONS: u32 = 40;
/// A near sampled state lies at most this many actions from the success region.
pub const NEAR_STATE_ACTIONS: u32 = 3;
/// The share of near sampled states when `near_probability` is not given.
pub const DEFAULT_NEAR_STATES: f64 = 0.25;

impl Default for RolloutConfig {
    fn default() -> Self {
        Self {
            segments: 6,
            segment_len: 10,
            expert_mix: 0.0,
            max_episode_actions: neonav_env::episode::MAX_ACTIONS,
            near_probability: None,
            expert_states: false,
            continue_episodes: false,
            sampled_states: 0,
            expert_mix_final: None,
            expert_mix_updates: 0,
            burn_in: 0,
        }
    }
}

impl RolloutConfig {
    /// The expert's share of executed actions for data collected at `update`.
    pub fn expert_mix_at(&self, update: u64) -> f64 {
        match self.expert_mix_final {
            Some(last) if self.expert_mix_updates > 0 => {
                let done = (update as f64 / self.expert_mix_updates as f64).min(1.0);
                self.expert_mix + (last - self.expert_mix) * done
            }
            Some(last) => last,
            None => self.expert_mix,
        }
    }

    /// Refuses shares outside [0, 1], naming the field.
    pub fn check(&self) -> Result<()> {
        if self.segments == 0 || self.segment_len == 0 {
            return Err(ModelError::Config(
                "rollout.segments and rollout.segment_len must be at least 1".into(),
            ));
        }
        if self.burn_in > 0 && self.burn_in >= self.segment_len {
            return Err(ModelError::Config(format!(
                "rollout.burn_in {} leaves no step of a segment of rollout.segment_len {} to train on; make it smaller",
                self.burn_in, self.segment_len
            )));
        }
        for (name, value) in [
            ("expert_mix", Some(self.expert_mix)),
            ("expert_mix_final", self.expert_mix_final),
            ("near_probability", self.near_probability),
        ] {
            if let Some(v) = value
                && !(0.0..=1.0).contains(&v)
            {
                return Err(ModelError::Config(format!(
                    "rollout.{name} {v} is outside [0, 1]"
                )));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Stream {
    scene: usize,
    target: u32,
    view: u32,
    previous: Option<Action>,
    actions: usize,
    /// The policy's recurrent state before the stream's next step.
    memory: Option<Vec<f32>>,
}

/// Relabels one executed step (the rule in the module doc).
pub fn relabel(
    scene: &Scene,
    experts: &SceneExperts,
    scene_index: usize,
    target: u32,
    view: u32,
    previous: Option<Action>,
    executed: Action,
) -> Result<Step> {
    let expert = experts.target(target);
    let distance = expert.distance(view).ok_or_else(|| {
        ModelError::Data(format!(
            "view {view} of {} cannot reach target {target}",
            scene.name()
        ))
    })?;
    let panorama = scene.panorama(view).ok_or_else(|| {
        ModelError::Data(format!("view {view} of {} has no panorama", scene.name()))
    })?;
    // Actions to the success region after the executed move (none for a stop or a blocked
    // move): what decides the label and the progress the reward pays for.
    let after = executed
        .is_move()
        .then(|| scene.next(view, executed).and_then(|w| expert.distance(w)))
        .flatten();
    let label = if distance == 0 {
        Action::Stop
    } else {
        let shortened = after.is_some_and(|d| d < distance);
        if shortened {
            executed
        } else {
            expert
                .first_action(view)
                .ok_or_else(|| ModelError::Data(format!("no optimal action at view {view}")))?
        }
    };
    let next_view = if label == Action::Stop {
        view
    } else {
        scene.next(view, label).unwrap_or(view)
    };
    let mut collision = [false; NUM_ACTIONS];
    for a in Action::MOVES {
        collision[a.id()] = scene.next(view, a).is_none();
    }
    let progress = after.map_or(0, |after| distance as i32 - after as i32);
    Ok(Step {
        scene: scene_index,
        panorama,
        target_view: scene.target(target).view,
        next_view,
        label,
        previous,
        collision,
        stop: distance == 0,
        distance,
        executed,
        episode_start: previous.is_none(),
        memory: None,
        progress,
        behaviour: None,
    })
}

/// Rolls out trajectories on a set of scenes.
pub struct Collector<'a> {
    scenes: Vec<(&'a Scene, &'a SceneExperts)>,
    sampler: TaskSampler<'a>,
    streams: Vec<Stream>,
    config: RolloutConfig,
    rng: Rng,
    /// The update the collected data is for: where the expert's share has decayed to.
    update: u64,
    /// Record each executed move's behaviour probability (`Step::behaviour`): then the
    /// policy acts at every step, also where the expert's action is executed.
    record_behaviour: bool,
}

impl<'a> Collector<'a> {
    pub fn new(
        scenes: Vec<(&'a Scene, &'a SceneExperts)>,
        sampler: SamplerConfig,
        config: RolloutConfig,
        seed: u64,
    ) -> Result<Self> {
        config.check()?;
        let mut sampler = sampler;
        if let Some(p) = config.near_probability {
            sampler.near_probability = p;
        }
        let sampler = TaskSampler::new(scenes.clone(), sampler)?;
        let mut rng = Rng::new(seed);
        let streams = (0..config.segments)
            .map(|_| Self::fresh(&sampler, &mut rng))
            .collect();
        Ok(Self {
            scenes,
            sampler,
            streams,
            config,
            rng,
            update: 0,
            record_behaviour: false,
        })
    }

    /// Collects for update `update` from now on (the expert's share decays with it).
    pub fn set_update(&mut self, update: u64) {
        self.update = update;
    }

    /// Records behaviour probabilities from now on (see `Step::behaviour`).
    pub fn record_behaviour(&mut self, record: bool) {
        self.record_behaviour = record;
    }

    /// `segments` segments of `segment_len` independent expert-labelled states: what
    /// `collect` gives with `expert_states`, without a policy.
    pub fn collect_states(&mut self) -> Result<Vec<Segment>> {
        (0..self.config.segments)
            .map(|_| {
                let steps = (0..self.config.segment_len)
                    .map(|_| self.sample_state())
                    .collect::<Result<Vec<Step>>>()?;
                Ok(Segment { steps })
            })
            .collect()
    }

    /// One expert-labelled state (see the module doc).
    fn sample_state(&mut self) -> Result<Step> {
        let near = self
            .rng
            .chance(self.config.near_probability.unwrap_or(DEFAULT_NEAR_STATES));
        let limit = if near {
            NEAR_STATE_ACTIONS
        } else {
            MAX_STATE_ACTIONS
        };
        let scene_index = self.rng.below(self.scenes.len());
        let (scene, experts) = self.scenes[scene_index];
        let target = self.rng.below(experts.experts.len()) as u32;
        let expert = experts.target(target);
        let candidates: Vec<u32> = (0..scene.num_views() as u32)
            .filter(|&v| expert.distance(v).is_some_and(|d| d <= limit))
            .collect();
        let view = *self.rng.choose(&candidates).ok_or_else(|| {
            ModelError::Data(format!(
                "target {target} of {} has no view within {limit} actions",
                scene.name()
            ))
        })?;
        let optimal = expert.optimal_actions(view);
        let executed = optimal
            .iter()
            .nth(self.rng.below(optimal.len().max(1)))
            .unwrap_or(Action::Stop);
        let previous = self
            .rng
            .chance(6.0 / 7.0)
            .then(|| Action::MOVES[self.rng.below(Action::MOVES.len())]);
        let mut step = relabel(
            scene,
            experts,
            scene_index,
            target,
            view,
            previous,
            executed,
        )?;
        // A sampled state stands alone: nothing was remembered before it.
        step.episode_start = true;
        Ok(step)
    }

    fn fresh(sampler: &TaskSampler<'_>, rng: &mut Rng) -> Stream {
        let (scene, target, start, _) = sampler.sample(rng);
        Stream {
            scene,
            target,
            view: start,
            previous: None,
            actions: 0,
            memory: None,
        }
    }

    pub fn scenes(&self) -> &[(&'a Scene, &'a SceneExperts)] {
        &self.scenes
    }

    /// One segment per stream, `segment_len` steps each. Every segment starts a freshly
    /// sampled task, as the reference trains on short trajectories from new starts: so the
    /// sampler's share of near-goal starts (and with it of stop labels) reaches the batches.
    /// With `continue_episodes` each stream goes on where its last segment ended instead.
    ///
    /// A policy with memory acts at every step, also where the expert's action is
    /// executed, so that its state has seen the whole episode; each stream keeps its own
    /// state, and each step records the state it was acted from.
    pub fn collect(&mut self, policy: &mut dyn Policy) -> Result<Vec<Segment>> {
        if self.config.expert_states {
            return self.collect_states();
        }
        let expert_mix = self.config.expert_mix_at(self.update);
        let mut segments = Vec::with_capacity(self.streams.len());
        for s in 0..self.streams.len() {
            if !self.config.continue_episodes {
                self.streams[s] = Self::fresh(&self.sampler, &mut self.rng);
            }
            let mut steps = Vec::with_capacity(self.config.segment_len);
            for _ in 0..self.config.segment_len {
                let st = self.streams[s].clone();
                let (scene, experts) = self.scenes[st.scene];
                let panorama = scene
                    .panorama(st.view)
                    .ok_or_else(|| ModelError::Data(format!("view {} has no panorama", st.view)))?;
                let target_view = scene.target(st.target).view;
                let use_expert = expert_mix > 0.0 && self.rng.chance(expert_mix);
                let acts = !use_expert || policy.has_memory() || self.record_behaviour;
                let policy_action = acts.then(|| {
                    policy.set_recurrent_state(st.memory.clone());
                    policy.act(&StepInput {
                        scene,
                        panorama,
                        target_view,
                        previous: st.previous,
                        step: st.actions,
                    })
                });
                let optimal = experts.target(st.target).optimal_actions(st.view);
                let executed = match policy_action {
                    Some(action) if !use_expert => action,
                    _ => optimal
                        .iter()
                        .nth(self.rng.below(optimal.len().max(1)))
                        .unwrap_or(Action::Stop),
                };
                let behaviour = if self.record_behaviour && executed.is_move() {
                    policy_action.and_then(|chosen| {
                        let probabilities = policy.move_probabilities()?;
                        let from_policy = if chosen == Action::Stop {
                            0.0
                        } else {
                            probabilities[executed.id()]
                        };
                        let from_expert = if optimal.contains(executed) {
                            1.0 / optimal.len() as f32
                        } else {
                            0.0
                        };
                        let mix = expert_mix as f32;
                        let p = (1.0 - mix) * from_policy + mix * from_expert;
                        (p > 0.0).then_some(p.min(1.0))
                    })
                } else {
                    None
                };
                let mut step = relabel(
                    scene,
                    experts,
                    st.scene,
                    st.target,
                    st.view,
                    st.previous,
                    executed,
                )?;
                step.memory = st.memory;
                step.behaviour = behaviour;
                steps.push(step);
                let stream = &mut self.streams[s];
                stream.memory = policy_action.and_then(|_| policy.recurrent_state());
                stream.actions += 1;
                if executed == Action::Stop || stream.actions >= self.config.max_episode_actions {
                    *stream = Self::fresh(&self.sampler, &mut self.rng);
                } else {
                    if let Some(w) = scene.next(stream.view, executed) {
                        stream.view = w;
                    }
                    stream.previous = Some(executed);
                }
            }
            segments.push(Segment { steps });
        }
        for _ in 0..self.config.sampled_states {
            segments.push(Segment {
                steps: vec![self.sample_state()?],
            });
        }
        Ok(segments)
    }
}
