//! The trained network as a policy. CNN features of every view are computed once per
//! model and cached, so each decision is an MLP call over cached features.
//!
//! Acting: with a target checker, stop when it says the goal is reached (p above the
//! stop threshold, 0.5 unless set), else
//! sample among the six moves from the controller's softmax; without one (`no-tc`,
//! `neonav`), sample among all seven actions. `greedy` takes the argmax instead, with the
//! latent at the posterior mean.
//!
//! With a revisit penalty the agent also remembers, for the episode, which moves it took
//! from each panorama it has seen (`visits`: known by its views' features, so identical
//! images are one), and lowers a move's logit by the penalty for every time it was taken
//! from the panorama in view. A reactive policy that wanders tends to come back
//! to where it was and repeat itself; this pushes it to try what it has not, and a blocked
//! move (the agent stays, so the panorama repeats) is not taken again and again.
//!
//! On the CPU (flex) a decision runs through a `DecisionPlan`, the heads packed for one-row
//! products; elsewhere through the network's tensor operations. Both give the same numbers.

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use neonav_env::episode::{Policy, StepInput};
use neonav_env::rng::Rng;
use neonav_env::scene::{Modality, Scene};
use neonav_env::{Action, NUM_ACTIONS, NUM_MOVES};

use crate::acting::decision::DecisionPlan;
use crate::acting::visits::{PanoramaDigests, VisitMemory};
use crate::config::Fusion;
use crate::error::{ModelError, Result};
use crate::network::NeoNav;
use crate::training::batch::{ImageSource, one_hot};
use crate::training::pooled::PooledImages;

/// The target checker's probability above which an agent stops, unless set otherwise.
pub const DEFAULT_STOP_THRESHOLD: f32 = 0.5;

/// The revisit penalty unless set: none, the policy as trained.
pub const DEFAULT_REVISIT_PENALTY: f32 = 0.0;

/// A revisit penalty lowers logits: finite and not negative.
pub fn check_revisit_penalty(penalty: f32) -> Result<()> {
    if penalty.is_finite() && penalty >= 0.0 {
        Ok(())
    } else {
        Err(ModelError::Config(format!(
            "revisit_penalty must be finite and at least 0, got {penalty}"
        )))
    }
}

/// A stop threshold is a probability the target checker can exceed: in [0, 1).
pub fn check_stop_threshold(threshold: f32) -> Result<()> {
    if (0.0..1.0).contains(&threshold) {
        Ok(())
    } else {
        Err(ModelError::Config(format!(
            "stop_threshold must be in [0, 1), got {threshold}"
        )))
    }
}

/// Images per CNN call when filling the cache.
const FEATURE_BATCH: usize = 128;

/// One view's cached features: φ, its two contributions to the fusion's first layer (as one
/// of the four views, and as the target) and, with a decision plan, its part of the
/// controller's first layer as the current view.
struct CachedView {
    phi: Vec<f32>,
    /// A digest of φ: the view as the visit memory knows it.
    digest: u64,
    view_part: Vec<f32>,
    target_part: Vec<f32>,
    controller_part: Vec<f32>,
}

pub struct Agent<'m> {
    model: &'m NeoNav,
    device: Device,
    modality: Modality,
    /// Per scene name: view → what a decision needs of it.
    cache: HashMap<String, HashMap<u32, CachedView>>,
    rng: Rng,
    pub greedy: bool,
    stop_threshold: f32,
    /// The packed heads, on flex; `None` runs decisions through the tensor operations.
    plan: Option<Arc<DecisionPlan>>,
    /// The recurrent state the next decision continues from (`None`: an episode's first
    /// step), for a network with memory.
    memory: Option<Vec<f32>>,
    /// Per scene name, pooled images to read instead of the scene's own (a pooled
    /// encoder's training homes keep only those).
    pooled: HashMap<String, &'m PooledImages>,
    /// The move logits the last decision sampled from (with a target checker and not
    /// greedy); their softmax is computed only when a collector asks for it.
    move_logits: Option<[f32; NUM_MOVES]>,
    /// Logit lowered per earlier time a move was taken from the panorama in view (0: off).
    revisit_penalty: f32,
    /// The moves this episode took from each panorama seen.
    visits: VisitMemory,
}

impl<'m> Agent<'m> {
    /// `model` should be an inference copy (`Module::valid`) on `device`. On the CPU the
    /// heads are packed into a decision plan here (see `with_plan` to share one).
    pub fn new(
        model: &'m NeoNav,
        device: &Device,
        modality: Modality,
        seed: u64,
        greedy: bool,
    ) -> Result<Self> {
        let plan = Self::plan_for(model, device)?;
        Ok(Self::with_plan(model, device, modality, seed, greedy, plan))
    }

    /// The decision plan an agent on `device` uses: one for flex, none elsewhere (and none
    /// while the model records gradients).
    pub fn plan_for(model: &NeoNav, device: &Device) -> Result<Option<Arc<DecisionPlan>>> {
        // Device equality ignores autodiff, so that is asked separately.
        if *device != Device::flex() || device.is_autodiff() {
            return Ok(None);
        }
        Ok(Some(Arc::new(DecisionPlan::new(model)?)))
    }

    /// An agent with a plan packed from this `model` (by `plan_for`), so that agents of one
    /// model share it.
    pub fn with_plan(
        model: &'m NeoNav,
        device: &Device,
        modality: Modality,
        seed: u64,
        greedy: bool,
        plan: Option<Arc<DecisionPlan>>,
    ) -> Self {
        Self {
            model,
            device: device.clone(),
            modality,
            cache: HashMap::new(),
            rng: Rng::new(seed),
            greedy,
            stop_threshold: DEFAULT_STOP_THRESHOLD,
            plan,
            memory: None,
            pooled: HashMap::new(),
            move_logits: None,
            revisit_penalty: DEFAULT_REVISIT_PENALTY,
            visits: VisitMemory::default(),
        }
    }

    /// Reads each scene's views from its pooled images in `pooled` (matched by name)
    /// instead of the scene's own images: for homes whose images were dropped after
    /// pooling. Only a pooled encoder of the same grid reads them right.
    pub fn with_pooled_images(
        mut self,
        pooled: impl IntoIterator<Item = &'m PooledImages>,
    ) -> Self {
        self.pooled = pooled
            .into_iter()
            .map(|p| (ImageSource::name(p).to_string(), p))
            .collect();
        self
    }

    /// Forgets the episode (the recurrent state and the panoramas seen): the next decision
    /// is an episode's first.
    pub fn reset_memory(&mut self) {
        self.memory = None;
        self.visits.clear();
    }

    /// Acts as `acting` says (greedy or not, stop threshold, revisit penalty); its seed is
    /// left to `reseed`.
    pub fn set_acting(&mut self, acting: &crate::acting::evaluate::Acting) -> Result<()> {
        self.set_stop_threshold(acting.stop_threshold)?;
        self.set_revisit_penalty(acting.revisit_penalty)?;
        self.greedy = acting.greedy;
        Ok(())
    }

    /// The logit a move loses per earlier time it was taken from the panorama in view.
    pub fn set_revisit_penalty(&mut self, penalty: f32) -> Result<()> {
        check_revisit_penalty(penalty)?;
        self.revisit_penalty = penalty;
        Ok(())
    }

    /// The target checker's probability above which the agent stops, in [0, 1).
    pub fn set_stop_threshold(&mut self, threshold: f32) -> Result<()> {
        check_stop_threshold(threshold)?;
        self.stop_threshold = threshold;
        Ok(())
    }

    /// Reseeds the action sampling (per episode, for results independent of order).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
    }

    /// Computes φ for the given views of a scene that are not cached yet.
    pub fn cache_views(&mut self, scene: &Scene, views: &[u32]) -> Result<()> {
        let entry = self.cache.entry(scene.name().to_string()).or_default();
        let mut missing: Vec<u32> = views
            .iter()
            .copied()
            .filter(|v| !entry.contains_key(v))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        let source: &dyn ImageSource = match self.pooled.get(scene.name()) {
            Some(pooled) => *pooled,
            None => scene,
        };
        let side = source.resolution().width as usize;
        let c = source.channels(self.modality);
        for chunk in missing.chunks(FEATURE_BATCH) {
            let mut pixels = Vec::with_capacity(chunk.len() * c * side * side);
            for &v in chunk {
                source
                    .model_input_into(v, self.modality, &mut pixels)
                    .ok_or_else(|| {
                        ModelError::Data(format!(
                            "scene {} lacks images for {:?}",
                            scene.name(),
                            self.modality
                        ))
                    })?;
            }
            let images = Tensor::<4>::from_data(
                TensorData::new(pixels, [chunk.len(), c, side, side]),
                &self.device,
            );
            let feats = self.model.phi.forward(images);
            let f = feats.dims()[1];
            let read = |t: Tensor<2>| {
                t.into_data()
                    .try_into_vec::<f32>()
                    .map_err(|e| ModelError::Data(format!("reading features: {e:?}")))
            };
            // The comparison fusion mixes view and target, so it has no parts to cache.
            let (view_parts, target_parts) = if self.model.fusion == Fusion::Concat {
                (
                    read(self.model.fuse_view_part(feats.clone()))?,
                    read(self.model.fuse_target_part(feats.clone()))?,
                )
            } else {
                (Vec::new(), Vec::new())
            };
            let controller_parts = match self.plan.as_deref() {
                Some(plan) if plan.uses_controller_view_part() => self
                    .model
                    .controller_view_part(feats.clone())
                    .map(read)
                    .transpose()?,
                _ => None,
            };
            let phis = read(feats)?;
            let width = controller_parts
                .as_ref()
                .map_or(0, |parts| parts.len() / chunk.len().max(1));
            for (i, &v) in chunk.iter().enumerate() {
                let row = i * f..(i + 1) * f;
                let phi = phis[row.clone()].to_vec();
                let mut hasher = std::collections::hash_map::DefaultHasher::new();
                phi.iter().for_each(|x| x.to_bits().hash(&mut hasher));
                entry.insert(
                    v,
                    CachedView {
                        digest: hasher.finish(),
                        phi,
                        view_part: view_parts.get(row.clone()).unwrap_or_default().to_vec(),
                        target_part: target_parts.get(row.clone()).unwrap_or_default().to_vec(),
                        controller_part: controller_parts
                            .as_ref()
                            .map(|parts| parts[i * width..(i + 1) * width].to_vec())
                            .unwrap_or_default(),
                    },
                );
            }
        }
        Ok(())
    }

    /// Cached features of views (which must have been cached), one row per view.
    pub fn features(&self, scene: &Scene, views: &[u32]) -> Vec<Vec<f32>> {
        let entry = &self.cache[scene.name()];
        views.iter().map(|v| entry[v].phi.clone()).collect()
    }

    /// Controller logits and the target checker's stop probability for one decision, from
    /// the current recurrent state (which stays as it is: `decide` moves it on).
    pub fn evaluate(
        &mut self,
        scene: &Scene,
        panorama: [u32; 4],
        target_view: u32,
        previous: Option<Action>,
    ) -> Result<(Vec<f32>, Option<f32>)> {
        let out = self.evaluate_step(scene, panorama, target_view, previous)?;
        Ok((out.logits, out.stop))
    }

    /// `evaluate` for a step that is taken: the recurrent state moves on past it (as
    /// `decide` moves it), for a caller that picks the action itself.
    pub fn observe(
        &mut self,
        scene: &Scene,
        panorama: [u32; 4],
        target_view: u32,
        previous: Option<Action>,
    ) -> Result<(Vec<f32>, Option<f32>)> {
        let out = self.evaluate_step(scene, panorama, target_view, previous)?;
        self.memory = out.memory;
        Ok((out.logits, out.stop))
    }

    /// `evaluate`, and the recurrent state after the step.
    fn evaluate_step(
        &mut self,
        scene: &Scene,
        panorama: [u32; 4],
        target_view: u32,
        previous: Option<Action>,
    ) -> Result<StepOutcome> {
        let mut needed = panorama.to_vec();
        needed.push(target_view);
        self.cache_views(scene, &needed)?;
        let f = self.model.feature;
        if let Some(state) = &self.memory
            && state.len() != f
        {
            return Err(ModelError::Data(format!(
                "a recurrent state of {} values for a memory of {f}",
                state.len()
            )));
        }
        let entry = &self.cache[scene.name()];
        let first_layer = self.fuse_first_layer(entry, panorama, target_view)?;
        // Greedy acting uses the posterior mean (ε = 0), so it depends on no seed.
        let eps: Vec<f32> = if self.greedy {
            vec![0.0; f]
        } else {
            (0..f).map(|_| self.rng.normal() as f32).collect()
        };
        if let Some(plan) = &self.plan {
            let current = &entry[&panorama[0]].controller_part;
            let decision = plan.step(
                &first_layer,
                current,
                previous.map(|a| a.id()),
                &eps,
                self.memory.as_deref(),
            )?;
            return Ok(StepOutcome {
                stop: decision.target_check.map(|t| stop_probability(&t)),
                logits: decision.logits,
                memory: decision.memory,
            });
        }
        let first_layer =
            Tensor::<3>::from_data(TensorData::new(first_layer, [1, 4, f]), &self.device);
        let current = Tensor::<2>::from_data(
            TensorData::new(entry[&panorama[0]].phi.clone(), [1, f]),
            &self.device,
        );
        let prev = one_hot(std::iter::once(previous.map(|a| a.id())), &self.device);
        let eps = Tensor::<2>::from_data(TensorData::new(eps, [1, f]), &self.device);
        let state = self.memory.as_ref().map(|state| {
            Tensor::<2>::from_data(TensorData::new(state.clone(), [1, f]), &self.device)
        });
        let out = self
            .model
            .step_from_parts(current, first_layer, prev, eps, state);
        let read = |t: Tensor<2>| {
            t.into_data()
                .try_into_vec::<f32>()
                .map_err(|e| ModelError::Data(format!("{e:?}")))
        };
        let logits = read(out.logits)?;
        let stop = match out.target_check {
            Some(t) => Some(stop_probability(&read(t)?)),
            None => None,
        };
        let memory = out.memory.map(read).transpose()?;
        Ok(StepOutcome {
            logits,
            stop,
            memory,
        })
    }

    /// fc1's output for the four views against the target [4F]: the sum of cached parts
    /// for the concatenation, the whole layer over cached φ for the comparison fusion.
    fn fuse_first_layer(
        &self,
        entry: &HashMap<u32, CachedView>,
        panorama: [u32; 4],
        target_view: u32,
    ) -> Result<Vec<f32>> {
        let f = self.model.feature;
        if self.model.fusion == Fusion::Concat {
            let target_part = &entry[&target_view].target_part;
            let mut first_layer = Vec::with_capacity(4 * f);
            for v in &panorama {
                let view_part = &entry[v].view_part;
                first_layer.extend(view_part.iter().zip(target_part).map(|(a, b)| a + b));
            }
            return Ok(first_layer);
        }
        let views: Vec<f32> = panorama
            .iter()
            .flat_map(|v| entry[v].phi.iter().copied())
            .collect();
        let target = &entry[&target_view].phi;
        if let Some(first_layer) = self
            .plan
            .as_deref()
            .and_then(|plan| plan.compare_first_layer(&views, target))
        {
            return Ok(first_layer);
        }
        let views = Tensor::<3>::from_data(TensorData::new(views, [1, 4, f]), &self.device);
        let target = Tensor::<2>::from_data(TensorData::new(target.clone(), [1, f]), &self.device);
        self.model
            .fuse_first_layer(views, target)
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|e| ModelError::Data(format!("reading the fusion: {e:?}")))
    }

    pub fn decide(
        &mut self,
        scene: &Scene,
        panorama: [u32; 4],
        target_view: u32,
        previous: Option<Action>,
    ) -> Result<Action> {
        self.move_logits = None;
        let (mut logits, stop) = self.observe(scene, panorama, target_view, previous)?;
        let seen = (self.revisit_penalty > 0.0).then(|| self.panorama_digests(scene, panorama));
        if let Some(seen) = seen {
            for (logit, times) in logits.iter_mut().zip(self.visits.counts(seen)) {
                *logit -= self.revisit_penalty * f32::from(times);
            }
        }
        if stop.is_some() && !self.greedy {
            self.move_logits = logits.get(..NUM_MOVES).and_then(|m| m.try_into().ok());
        }
        if let Some(p) = stop
            && p > self.stop_threshold
        {
            return Ok(Action::Stop);
        }
        let n = if stop.is_some() {
            NUM_MOVES
        } else {
            NUM_ACTIONS
        };
        let choice = if self.greedy {
            (0..n)
                .max_by(|&a, &b| logits[a].total_cmp(&logits[b]))
                .unwrap_or(0)
        } else {
            sample_softmax(&logits[..n], &mut self.rng)
        };
        let action = Action::from_id(choice).unwrap_or(Action::Stop);
        if let Some(seen) = seen {
            self.visits.record(seen, action);
        }
        Ok(action)
    }

    /// The digests of the panorama's cached features: what the agent sees, not where it is.
    fn panorama_digests(&self, scene: &Scene, panorama: [u32; 4]) -> PanoramaDigests {
        let entry = &self.cache[scene.name()];
        panorama.map(|view| entry[&view].digest)
    }
}

/// What one step's evaluation gives: controller logits, the target checker's stop
/// probability, and the recurrent state after the step.
struct StepOutcome {
    logits: Vec<f32>,
    stop: Option<f32>,
    memory: Option<Vec<f32>>,
}

/// σ of the target checker's "reached" logit (its second).
fn stop_probability(target_check: &[f32]) -> f32 {
    let reached = target_check.get(1).copied().unwrap_or(f32::NEG_INFINITY);
    1.0 / (1.0 + (-reached).exp())
}

/// The softmax over the moves' logits, as `sample_softmax` draws from them.
fn softmax_moves(moves: &[f32; NUM_MOVES]) -> Option<[f32; NUM_MOVES]> {
    let max = moves.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut out = [0f32; NUM_MOVES];
    for (o, &l) in out.iter_mut().zip(moves) {
        *o = (l - max).exp();
    }
    let total: f32 = out.iter().sum();
    if !(total.is_finite() && total > 0.0) {
        return None;
    }
    out.iter_mut().for_each(|o| *o /= total);
    Some(out)
}

/// An index drawn from the softmax over `logits`.
pub fn sample_softmax(logits: &[f32], rng: &mut Rng) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let weights: Vec<f64> = logits.iter().map(|&l| ((l - max) as f64).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut u = rng.unit() * total;
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    logits.len().saturating_sub(1)
}

impl Policy for Agent<'_> {
    fn act(&mut self, input: &StepInput<'_>) -> Action {
        if input.step == 0 {
            self.reset_memory();
        }
        // A failure here means the scene lost its images mid-run; stopping ends the episode.
        self.decide(
            input.scene,
            input.panorama,
            input.target_view,
            input.previous,
        )
        .unwrap_or(Action::Stop)
    }

    fn recurrent_state(&self) -> Option<Vec<f32>> {
        self.memory.clone()
    }

    fn set_recurrent_state(&mut self, state: Option<Vec<f32>>) {
        self.memory = state;
    }

    fn has_memory(&self) -> bool {
        self.model.memory.is_some()
    }

    fn move_probabilities(&self) -> Option<[f32; NUM_MOVES]> {
        self.move_logits.as_ref().and_then(softmax_moves)
    }
}
