//! Speed figures of the model: training samples per second and the latency of one
//! decision, measured as the PyTorch reference (`reference/torch_reference.py`) measures
//! them, so that `neonav bench train|act` and the reference print comparable numbers.

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};
use serde::Serialize;

use crate::acting::agent::Agent;
use crate::acting::decision::FeatureHeads;
use crate::error::{ModelError, Result};
use crate::training::batch::{Batch, random_batch, random_batch_of_images};
use crate::training::trainer::{OptimConfig, Trainer};
use crate::{LossConfig, NetworkConfig};

/// Decisions timed from cached features.
const DECISIONS: usize = 200;

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Median wall time of `runs` calls of `f` in milliseconds, after one untimed warm-up call.
fn median_ms(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    Ok(median(times))
}

/// Training speed over a batch of random inputs.
#[derive(Debug, Clone, Serialize)]
pub struct TrainingSpeed {
    pub batch: usize,
    pub median_step_s: f64,
    pub train_samples_per_s: f64,
}

/// One update of `recipe` as `neonav train` makes it, timed like `training_speed`: its
/// network, loss weights and optimiser, a batch of as many samples as an update of it
/// holds, and for a pooled encoder each image as its cached input (the pooled grid, and the
/// backbone's features where the recipe has one), which is what a training batch carries.
/// With memory, the batch is read as the update's segments (`segments` of `segment_len`
/// steps, then each sampled state a segment of one) and the state unrolled through them
/// from zeros. Recipes without an actor-critic term only.
pub fn recipe_training_speed(
    recipe: &crate::Recipe,
    iters: usize,
    device: &Device,
) -> Result<TrainingSpeed> {
    if recipe.actor_critic.is_some() {
        return Err(ModelError::Config(
            "bench train --recipe times recipes without an actor-critic term".into(),
        ));
    }
    if iters == 0 {
        return Err(ModelError::Config("the iterations must be positive".into()));
    }
    let network = recipe.network();
    let r = &recipe.rollout;
    let batch = r.segments * r.segment_len + r.sampled_states;
    if batch == 0 {
        return Err(ModelError::Config(
            "the recipe's update holds no sample".into(),
        ));
    }
    let mut trainer = Trainer::new(network.clone(), recipe.loss_config()?, recipe.optim, device)?;
    let mut samples = match network.pooled() {
        Some(_) => random_batch_of_images(trainer.model.phi.frozen_width(), 1, batch, device),
        None => random_batch(&network, batch, device),
    };
    if let Some(width) = network.memory_width() {
        let lengths: Vec<usize> = std::iter::repeat_n(r.segment_len, r.segments)
            .chain(std::iter::repeat_n(1, r.sampled_states))
            .collect();
        samples = samples.in_fresh_segments(&lengths, width, device)?;
    }
    timed_updates(&mut trainer, &samples, iters)
}

/// Forward, backward and RMSprop over `batch` random samples (each: 4 views, a target and
/// a next view), `iters` timed updates after one warm-up; `device` must be an autodiff one.
pub fn training_speed(
    cfg: &NetworkConfig,
    batch: usize,
    iters: usize,
    device: &Device,
) -> Result<TrainingSpeed> {
    if batch == 0 || iters == 0 {
        return Err(ModelError::Config(
            "the batch and the iterations must be positive".into(),
        ));
    }
    let mut trainer = Trainer::new(
        cfg.clone(),
        LossConfig::reference(),
        OptimConfig::default(),
        device,
    )?;
    let samples = random_batch(cfg, batch, device);
    timed_updates(&mut trainer, &samples, iters)
}

/// `iters` timed updates on `samples` after one warm-up, and their median.
fn timed_updates(trainer: &mut Trainer, samples: &Batch, iters: usize) -> Result<TrainingSpeed> {
    trainer.update(samples)?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        // The step reads its loss terms back, so it has finished when it returns.
        trainer.update(samples)?;
        times.push(t.elapsed().as_secs_f64());
    }
    let step = median(times);
    Ok(TrainingSpeed {
        batch: samples.size,
        median_step_s: step,
        train_samples_per_s: samples.size as f64 / step,
    })
}

/// Medians of one decision at batch 1, in milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct DecisionLatency {
    /// Five images through the CNN, then every head, the way an agent on this device
    /// makes it (through the packed plan on the CPU).
    pub decision_ms: f64,
    /// The same through burn's tensor operations.
    pub decision_tensor_ms: f64,
    /// From cached CNN features: what an agent runs at each step.
    pub decision_cached_ms: f64,
    pub decision_cached_tensor_ms: f64,
}

fn vector(t: Tensor<2>) -> Result<Vec<f32>> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| ModelError::Data(format!("reading features: {e:?}")))
}

/// Times a full decision `iters` times (at least 20) and a cached one 200 times.
pub fn decision_latency(
    cfg: &NetworkConfig,
    iters: usize,
    device: &Device,
) -> Result<DecisionLatency> {
    if iters == 0 {
        return Err(ModelError::Config("the iterations must be positive".into()));
    }
    let model = cfg.init(device)?;
    let f = cfg.feature;
    let s = cfg.image_size;
    let read = |t: Tensor<2>| t.into_data();
    let previous = || Tensor::zeros([1, 7], device);
    let noise = || Tensor::random([1, f], Distribution::Normal(0.0, 1.0), device);
    // From cached features a decision is what the agent runs: fc1 of the fusion as the sum
    // of the cached halves of each view and of the target, then controller and target
    // checker (the reference's `act_cached` likewise skips the collision head).
    let decide = |current: Tensor<2>, view_parts: Tensor<2>, target_part: Tensor<2>| {
        let first_layer = (view_parts + target_part).reshape([1, 4, f]);
        let (logits, target_check) =
            model.act_from_parts(current, first_layer, previous(), noise());
        let _ = read(logits);
        let _ = target_check.map(read);
    };
    // The full decision runs every head, like the reference's forward; as there, the
    // inputs exist before the clock starts (drawing 40,000 random pixels costs burn's
    // sampler several milliseconds, which is no part of a decision).
    let images = Tensor::<4>::random([5, cfg.in_channels(), s, s], Distribution::Default, device);
    let full_tensor_ms = median_ms(iters.max(20), || {
        let feats = model.phi.forward(images.clone());
        let views = feats.clone().narrow(0, 0, 4).reshape([1, 4, f]);
        let target = feats.narrow(0, 4, 1);
        let out = model.heads(views, target, previous(), noise(), None);
        let _ = read(out.logits);
        let _ = out.target_check.map(read);
        let _ = out.collision.map(read);
        Ok(())
    })?;
    // What an agent's cache holds for 4 views and a target.
    let views = Tensor::<2>::random([4, f], Distribution::Default, device);
    let current = views.clone().narrow(0, 0, 1);
    let view_parts = model.fuse_view_part(views);
    let target_part = model.fuse_target_part(Tensor::random([1, f], Distribution::Default, device));
    let cached_tensor_ms = median_ms(DECISIONS, || {
        decide(current.clone(), view_parts.clone(), target_part.clone());
        Ok(())
    })?;
    let (mut plan_ms, mut full_plan_ms) = (None, None);
    // What an agent on the CPU runs: the same decisions through its packed plan, the noise
    // drawn as the agent draws it.
    if let Some(plan) = Agent::plan_for(&model, device)? {
        let first_layer = vector((view_parts.clone() + target_part.clone()).reshape([1, 4 * f]))?;
        let controller_part = model
            .controller_view_part(current.clone())
            .map(vector)
            .transpose()?
            .unwrap_or_default();
        let mut rng = neonav_env::rng::Rng::new(0);
        plan_ms = Some(median_ms(DECISIONS, || {
            let eps: Vec<f32> = (0..f).map(|_| rng.normal() as f32).collect();
            plan.decide(&first_layer, &controller_part, None, &eps)?;
            Ok(())
        })?);
        // The full decision as a CPU agent without a cache would make it: the CNN through
        // burn, then every head (the collision head too, as above) through the plan.
        let heads = FeatureHeads::new(&model)?;
        full_plan_ms = Some(median_ms(iters.max(20), || {
            let feats = vector(model.phi.forward(images.clone()))?;
            let eps: Vec<f32> = (0..f).map(|_| rng.normal() as f32).collect();
            heads.decide(&plan, &feats[..4 * f], &feats[4 * f..], None, &eps)?;
            Ok(())
        })?);
    }
    Ok(DecisionLatency {
        decision_ms: full_plan_ms.unwrap_or(full_tensor_ms),
        decision_tensor_ms: full_tensor_ms,
        decision_cached_ms: plan_ms.unwrap_or(cached_tensor_ms),
        decision_cached_tensor_ms: cached_tensor_ms,
    })
}
