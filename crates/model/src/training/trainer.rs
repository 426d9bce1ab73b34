//! The training step, written out plainly: one power iteration in every spectrally
//! normalised layer, the forward pass over the batch's distinct images, the loss, the
//! backward pass, a global gradient-norm clip, and an RMSprop update.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Distribution, Tensor};
use serde::{Deserialize, Serialize};

use crate::config::{LossConfig, NetworkConfig};
use crate::error::{ModelError, Result};
use crate::network::{NeoNav, Outputs};
use crate::training::batch::Batch;
use crate::training::loss::{LossTerms, loss};
use crate::training::rmsprop::FusedRmsProp;

/// Optimiser settings (the paper's by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimConfig {
    pub learning_rate: f64,
    pub alpha: f64,
    pub epsilon: f64,
    /// Global gradient-norm clip (the paper's 0.5); `None` leaves gradients as they are.
    /// Clipping scales every gradient down by the same factor, and RMSprop's ε then weighs
    /// more against the parameters whose gradients were small already.
    pub max_grad_norm: Option<f64>,
    /// The learning rate falls linearly from `learning_rate` at update 0 to nothing at
    /// this update (absent: constant), as IMPALA anneals it: late updates then move the
    /// weights less, so neighbouring checkpoints differ by less than their evaluations'
    /// noise.
    pub decay_steps: Option<u64>,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-4,
            alpha: 0.99,
            epsilon: 1e-5,
            max_grad_norm: Some(0.5),
            decay_steps: None,
        }
    }
}

impl OptimConfig {
    /// The learning rate of the update made at `step` (0 for the first).
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        match self.decay_steps {
            Some(n) if n > 0 => self.learning_rate * (1.0 - step as f64 / n as f64).max(0.0),
            _ => self.learning_rate,
        }
    }

    /// Refuses settings RMSprop cannot run with, naming the field.
    pub fn check(&self) -> Result<()> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ModelError::Config(format!(
                    "{name} must be a positive number, got {v}"
                )))
            }
        };
        positive("learning_rate", self.learning_rate)?;
        positive("epsilon", self.epsilon)?;
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return Err(ModelError::Config(format!(
                "alpha must lie in (0, 1), got {}",
                self.alpha
            )));
        }
        if let Some(m) = self.max_grad_norm {
            positive("max_grad_norm", m)?;
        }
        if self.decay_steps == Some(0) {
            return Err(ModelError::Config(
                "decay_steps must be at least 1 (leave it out for a constant learning rate)".into(),
            ));
        }
        Ok(())
    }
}

/// A resumed run keeps the optimiser settings its state was built with; says so when the
/// command line asked for others.
pub fn warn_unless_kept(kept: &OptimConfig, asked: &OptimConfig) {
    if kept != asked {
        tracing::warn!(
            checkpoint = ?kept,
            asked = ?asked,
            "resuming with the checkpoint's optimiser settings, not the ones asked for"
        );
    }
}

/// PyTorch's RMSprop (no momentum unless asked, where burn's default has 0.9), in one pass
/// per parameter (`training::rmsprop`).
pub fn rmsprop(cfg: &OptimConfig) -> ModuleOptimizer {
    ModuleOptimizer::from(FusedRmsProp {
        alpha: cfg.alpha as f32,
        epsilon: cfg.epsilon as f32,
    })
}

/// Forward pass of a training batch; returns the outputs and, for a generative variant,
/// φ(x_{t+1}). A batch read as segments unrolls a recurrent state through them.
pub fn forward_batch(model: &NeoNav, batch: &Batch) -> (Outputs, Option<Tensor<2>>) {
    let device = batch.images.device();
    let noise = if model.variant.generative() {
        LatentNoise::draw(batch.size, model.feature, &device)
    } else {
        // Nothing samples a latent: zeros cost a fill where draws cost a generator.
        LatentNoise::zeros(batch.size, model.feature, &device)
    };
    forward_batch_with(model, batch, noise)
}

/// The standard normal draws of one forward pass: for the posterior's latent and for the
/// prior's given the label action, [B, F] each.
#[derive(Debug, Clone)]
pub struct LatentNoise {
    pub posterior: Tensor<2>,
    pub prior: Tensor<2>,
}

impl LatentNoise {
    pub fn draw(b: usize, f: usize, device: &Device) -> Self {
        Self {
            posterior: Tensor::random([b, f], Distribution::Normal(0.0, 1.0), device),
            prior: Tensor::random([b, f], Distribution::Normal(0.0, 1.0), device),
        }
    }

    /// No noise, for a variant without a generative module (which reads none).
    pub fn zeros(b: usize, f: usize, device: &Device) -> Self {
        Self {
            posterior: Tensor::zeros([b, f], device),
            prior: Tensor::zeros([b, f], device),
        }
    }

    pub fn to_device(&self, device: &Device) -> Self {
        Self {
            posterior: self.posterior.clone().to_device(device),
            prior: self.prior.clone().to_device(device),
        }
    }
}

/// `forward_batch` with the latent noise given: the same pass on two devices from one
/// draw (each device's generator draws its own numbers).
pub fn forward_batch_with(
    model: &NeoNav,
    batch: &Batch,
    noise: LatentNoise,
) -> (Outputs, Option<Tensor<2>>) {
    let generative = model.variant.generative();
    let images = if generative {
        batch.images.clone()
    } else {
        batch.images.clone().narrow(0, 0, batch.next_only_from)
    };
    let feats = model.phi.forward(images);
    let f = model.feature;
    let b = batch.size;
    let views = feats
        .clone()
        .select(0, batch.views.clone())
        .reshape([b, 4, f]);
    let target = feats.clone().select(0, batch.target.clone());
    let next = generative.then(|| feats.select(0, batch.next.clone()));
    let eps = noise.posterior;
    let label = Some((batch.label_onehot.clone(), noise.prior));
    // `Batch::in_segments` made the sequences for exactly this batch's rows.
    let out = model.heads_with_state(
        views,
        target,
        batch.previous.clone(),
        eps,
        label,
        batch.sequences(),
    );
    (out, next)
}

/// Sum of squared gradient entries over every parameter.
struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.powf_scalar(2.0).sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

/// Multiplies every gradient by a factor.
struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g * self.factor);
        }
    }
}

/// Scales all gradients so that their global L2 norm is at most `max_norm` (as PyTorch's
/// `clip_grad_norm_`); returns the norm before clipping.
pub fn clip_global_norm(model: &NeoNav, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut sq = SquaredNorm { grads, total: None };
    model.visit(&mut sq);
    let norm = sq
        .total
        .map(|t| (t.into_scalar::<f32>() as f64).sqrt())
        .unwrap_or(0.0);
    if norm > max_norm && norm.is_finite() {
        let mut scale = Scale {
            grads,
            factor: max_norm / (norm + 1e-6),
        };
        model.visit(&mut scale);
    }
    norm
}

/// A model being trained: weights, optimiser state and the update counter.
pub struct Trainer {
    pub model: NeoNav,
    pub optim: ModuleOptimizer,
    pub step: u64,
    pub network: NetworkConfig,
    pub loss: LossConfig,
    pub optim_config: OptimConfig,
    pub device: Device,
    /// How the recipe's agent acts, recorded in every checkpoint.
    pub acting: crate::checkpoint::ActingRecord,
}

/// What one update did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub loss: LossTerms,
    pub grad_norm: f64,
}

impl Trainer {
    /// A fresh model on `device`, which must have autodiff enabled.
    pub fn new(
        network: NetworkConfig,
        loss: LossConfig,
        optim_config: OptimConfig,
        device: &Device,
    ) -> Result<Self> {
        optim_config.check()?;
        let model = network.init(device)?;
        Ok(Self {
            model,
            optim: rmsprop(&optim_config),
            step: 0,
            network,
            loss,
            optim_config,
            device: device.clone(),
            acting: Default::default(),
        })
    }

    /// A fresh trainer whose initial weights and spectral-norm vectors are drawn after
    /// seeding the device's generator from `seed`: the same seed starts the same run.
    pub fn seeded(
        network: NetworkConfig,
        loss: LossConfig,
        optim_config: OptimConfig,
        device: &Device,
        seed: u64,
    ) -> Result<Self> {
        // A stream of its own, apart from the per-step seeds a run draws its noise from.
        device.seed(neonav_env::rng::mix_seed(&[seed, u64::MAX]));
        Self::new(network, loss, optim_config, device)
    }

    /// One update on `batch`; fails only where the loss cannot be formed from it (an
    /// actor-critic term over a batch not read as segments).
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats> {
        // On one of rayon's threads, each parallel product or pass of the update shares its
        // work with the other threads from there; called from outside the pool, every one of
        // them would hand the work over and put the calling thread to sleep until it is
        // done, a wake-up and a sleep per operation (the recurrent recipe's update ran about
        // 6% faster on a pool thread, median of five rounds on two cores).
        rayon::scope(|_| self.update_on_pool_thread(batch))
    }

    fn update_on_pool_thread(&mut self, batch: &Batch) -> Result<UpdateStats> {
        if self.step == 0 && self.model.phi.set_input_mean(&batch.images) {
            tracing::info!(
                images = batch.images.dims()[0],
                "input mean image set from the first batch"
            );
        }
        self.model.power_iteration();
        let (out, next) = forward_batch(&self.model, batch);
        let next = if self.loss.detach_neo_target {
            next.map(Tensor::detach)
        } else {
            next
        };
        let (total, terms) = loss(&self.loss, &out, next, &batch.labels, batch.layout())?;
        let grads = total.backward();
        let mut grads = GradientsParams::from_grads(grads, &self.model);
        let max_norm = self.optim_config.max_grad_norm.unwrap_or(f64::INFINITY);
        let grad_norm = clip_global_norm(&self.model, &mut grads, max_norm);
        self.model = self.optim.step(
            self.optim_config.learning_rate_at(self.step),
            self.model.clone(),
            grads,
        );
        self.step += 1;
        Ok(UpdateStats {
            loss: terms,
            grad_norm,
        })
    }
}
