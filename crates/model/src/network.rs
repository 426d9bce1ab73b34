//! The Enhanced NeoNav network: CNN φ, per-view fusion with the target, the conditional
//! VAE (posterior q(z|x,g), prior p(z|x,a), shared decoder) that imagines the next view's
//! feature, the controller, the collision head (CPM) and the target checker (TCM).
//! Shapes for the `paper` preset are docs/design.md's; other presets scale F and the CNN width.

use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::{relu, softplus};
use burn::tensor::{Device, Tensor};
use neonav_env::NUM_ACTIONS;

use crate::config::{Fusion, LatentStd, NetworkConfig, Variant};
use crate::error::Result;
use crate::layers::encoder::{Encoder, EncoderConfig};
use crate::layers::gru::{GruCell, gru_cell};
use crate::memory::{Sequences, unroll};

/// Linear layers with ReLU between them (and after the last one when `relu_last`).
#[derive(Config, Debug)]
pub struct MlpConfig {
    pub dims: Vec<usize>,
    #[config(default = false)]
    pub relu_last: bool,
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    #[module(skip)]
    relu_last: bool,
}

impl MlpConfig {
    pub fn init(&self, device: &Device) -> Mlp {
        let layers = self
            .dims
            .windows(2)
            .map(|w| crate::layers::init::linear(w[0], w[1], device))
            .collect();
        Mlp {
            layers,
            relu_last: self.relu_last,
        }
    }
}

impl Mlp {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i + 1 < n || self.relu_last {
                x = relu(x);
            }
        }
        x
    }
}

/// A diagonal Gaussian head: body, then μ and s = softplus(·).
#[derive(Module, Debug)]
pub struct GaussianHead {
    pub body: Mlp,
    pub mu: Linear,
    pub s: Linear,
}

impl GaussianHead {
    fn new(dims: Vec<usize>, device: &Device) -> Self {
        let f = *dims.last().expect("dims");
        GaussianHead {
            body: MlpConfig::new(dims).with_relu_last(true).init(device),
            mu: crate::layers::init::linear(f, f, device),
            s: crate::layers::init::linear(f, f, device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = self.body.forward(x);
        (self.mu.forward(h.clone()), softplus(self.s.forward(h), 1.0))
    }
}

/// The value head: an MLP whose last layer starts at zero, so that V(x) = 0 everywhere
/// until the returns teach it otherwise (a critic added to a trained policy then starts
/// with no opinion, instead of a random one that bootstrapping would spread).
fn value_head(input: usize, f: usize, device: &Device) -> Mlp {
    let mut mlp = MlpConfig::new(vec![input, f, 1]).init(device);
    if let Some(last) = mlp.layers.last_mut() {
        last.weight = last.weight.clone().map(|w| w.zeros_like());
    }
    mlp
}

/// Reparameterised sample z = μ + σ·ε, with σ from s as `latent_std` says.
fn sample(latent_std: LatentStd, mu: Tensor<2>, s: Tensor<2>, eps: Tensor<2>) -> Tensor<2> {
    let std = match latent_std {
        LatentStd::ExpHalf => (s / 2.0).exp(),
        LatentStd::Softplus => s,
    };
    mu + std * eps
}

#[derive(Module, Debug)]
pub struct NeoNav {
    pub phi: Encoder,
    pub fuse1: Linear,
    pub fuse2: Linear,
    pub posterior: Option<GaussianHead>,
    pub prior: Option<GaussianHead>,
    pub action_embedding: Option<Linear>,
    pub decoder: Option<Mlp>,
    /// Projects the fused feature for the controller of `no-vg`.
    pub fused_projection: Option<Linear>,
    pub previous_embedding: Option<Linear>,
    pub controller: Mlp,
    pub collision: Option<Mlp>,
    pub target_check: Option<Mlp>,
    /// The recurrent state's cell over [xx, one-hot previous action] (`Memory::Gru`); the
    /// controller reads its state after its other inputs.
    pub memory: Option<GruCell>,
    /// V(x) from what the controller reads, for an actor-critic term. It reads a detached
    /// copy: the critic learns on the policy's features without reshaping them, so that its
    /// early errors (a fresh critic on a trained policy) cannot undo what imitation taught.
    pub value: Option<Mlp>,
    #[module(skip)]
    pub variant: Variant,
    #[module(skip)]
    pub feature: usize,
    #[module(skip)]
    pub latent_std: LatentStd,
    #[module(skip)]
    pub fusion: Fusion,
}

/// Everything the heads produce for a batch.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// Controller logits over the 7 actions, [B, 7].
    pub logits: Tensor<2>,
    /// Collision-head logits per action, [B, 7].
    pub collision: Option<Tensor<2>>,
    /// Target-checker logits for [not reached, reached], [B, 2].
    pub target_check: Option<Tensor<2>>,
    /// The imagined next feature from the posterior, [B, F].
    pub neo: Option<Tensor<2>>,
    pub mu_q: Option<Tensor<2>>,
    pub s_q: Option<Tensor<2>>,
    /// From the prior given the label action (training only).
    pub neo_prior: Option<Tensor<2>>,
    pub mu_p: Option<Tensor<2>>,
    pub s_p: Option<Tensor<2>>,
    /// The recurrent state after this step, [B, F], for a network with memory.
    pub memory: Option<Tensor<2>>,
    /// V(x), [B, 1], for a network with a value head.
    pub value: Option<Tensor<2>>,
}

impl Outputs {
    /// The controller's logits and no other head: what a network fills in from.
    pub fn of_logits(logits: Tensor<2>) -> Self {
        Self {
            logits,
            collision: None,
            target_check: None,
            neo: None,
            mu_q: None,
            s_q: None,
            neo_prior: None,
            mu_p: None,
            s_p: None,
            memory: None,
            value: None,
        }
    }
}

/// What the heads read for a batch (see `NeoNav::forward_heads`).
struct HeadInputs {
    /// φ of the current view, [B, F].
    current: Tensor<2>,
    /// The fused feature, [B, 4F].
    xx: Tensor<2>,
    /// φ of the four views side by side, [B, 4F], when the collision head is to run.
    all_views: Option<Tensor<2>>,
    /// One-hot previous action, [B, 7].
    previous: Tensor<2>,
    /// The posterior's noise, [B, F].
    eps: Tensor<2>,
    /// One-hot label action and the prior's noise, when the prior branch is to run.
    label: Option<(Tensor<2>, Tensor<2>)>,
    /// The recurrent state after each row's step, [B, F], for a network with memory.
    memory: Option<Tensor<2>>,
}

impl NetworkConfig {
    pub fn init(&self, device: &Device) -> Result<NeoNav> {
        self.validate()?;
        let f = self.feature;
        let v = self.variant;
        let generative = v.generative();
        let recurrent = self.memory().is_recurrent();
        let controller_in = match v {
            Variant::TdA3cIl => 4 * f,
            _ => 3 * f,
        } + if recurrent { f } else { 0 };
        Ok(NeoNav {
            phi: EncoderConfig::new(self.in_channels(), self.downsamplings()?, self.cnn_width, f)
                .with_image_size(self.image_size)
                .with_center_input(self.centers_input())
                .with_pooled_grid(self.pooled())
                .with_backbone(self.backbone())
                .init(device),
            fuse1: crate::layers::init::linear(self.fusion().width() * f, f, device),
            fuse2: crate::layers::init::linear(f, f, device),
            posterior: generative.then(|| GaussianHead::new(vec![4 * f, 2 * f, f], device)),
            prior: generative.then(|| GaussianHead::new(vec![2 * f, f, f], device)),
            action_embedding: generative
                .then(|| crate::layers::init::linear(NUM_ACTIONS, f, device)),
            decoder: generative.then(|| {
                MlpConfig::new(vec![f, f, f])
                    .with_relu_last(true)
                    .init(device)
            }),
            fused_projection: (v == Variant::NoVg)
                .then(|| crate::layers::init::linear(4 * f, f, device)),
            previous_embedding: (v != Variant::TdA3cIl)
                .then(|| crate::layers::init::linear(NUM_ACTIONS, f, device)),
            controller: MlpConfig::new(vec![controller_in, 2 * f, f, (f / 2).max(1), NUM_ACTIONS])
                .init(device),
            collision: v
                .collision_head()
                .then(|| MlpConfig::new(vec![4 * f, 2 * f, f, NUM_ACTIONS]).init(device)),
            target_check: v
                .target_checker()
                .then(|| MlpConfig::new(vec![4 * f, 2 * f, f, 2]).init(device)),
            memory: recurrent.then(|| gru_cell(4 * f + NUM_ACTIONS, f, device)),
            value: self
                .has_value_head()
                .then(|| value_head(controller_in, f, device)),
            variant: v,
            feature: f,
            latent_std: self.latent_std.unwrap_or_default(),
            fusion: self.fusion(),
        })
    }
}

impl NeoNav {
    /// Per-view fusion with the target: [B, 4, F] views (0°, 90°, 180°, 270°) and [B, F]
    /// target → xx = [h_90, h_180, h_270, h_0], [B, 4F].
    pub fn fuse(&self, views: Tensor<3>, target: Tensor<2>) -> Tensor<2> {
        self.fuse_after_first_layer(self.fuse_first_layer(views, target))
    }

    /// fc1's output per view (before its ReLU): [B, 4, F] views and [B, F] target → [B, 4, F].
    ///
    /// fc1 reads [view, target, …] per view; the target's rows of its weight are applied once
    /// per sample, not once per view, which spares a sixteenth of the compare fusion's
    /// products (and a quarter of the concatenation's) and their gradients.
    pub fn fuse_first_layer(&self, views: Tensor<3>, target: Tensor<2>) -> Tensor<3> {
        let [b, n, f] = views.dims();
        let target_part = self
            .fuse_target_part(target.clone())
            .reshape([b, 1, f])
            .expand([b, n, f]);
        let view_part = match self.fusion {
            Fusion::Concat => self.fuse_view_part(views.reshape([b * n, f])),
            Fusion::Compare => {
                let target = target.reshape([b, 1, f]).expand([b, n, f]);
                let difference = (views.clone() - target.clone()).abs();
                let product = views.clone() * target;
                let x = Tensor::cat(vec![views, difference, product], 2).reshape([b * n, 3 * f]);
                // fc1's rows for the view, the difference and the product: all but the goal's.
                let weight = self.fuse1.weight.val();
                let rows = Tensor::cat(
                    vec![
                        weight.clone().narrow(0, 0, f),
                        weight.narrow(0, 2 * f, 2 * f),
                    ],
                    0,
                );
                self.with_fuse1_bias(x.matmul(rows))
            }
        };
        view_part.reshape([b, n, f]) + target_part
    }

    /// fc1 of the fusion split in its view and target halves: fc1([v, g]) = view_part(v) +
    /// target_part(g). An agent caches both per view, so fc1 costs an addition at a decision.
    /// Only the concatenation splits so (`Fusion::Compare` mixes view and target).
    pub fn fuse_view_part(&self, views: Tensor<2>) -> Tensor<2> {
        let f = self.feature;
        let weight = self.fuse1.weight.val().narrow(0, 0, f);
        self.with_fuse1_bias(views.matmul(weight))
    }

    /// `out` [N, F] plus fc1's bias, where it has one.
    fn with_fuse1_bias(&self, out: Tensor<2>) -> Tensor<2> {
        match &self.fuse1.bias {
            Some(bias) => out + bias.val().unsqueeze(),
            None => out,
        }
    }

    pub fn fuse_target_part(&self, targets: Tensor<2>) -> Tensor<2> {
        let f = self.feature;
        targets.matmul(self.fuse1.weight.val().narrow(0, f, f))
    }

    /// The current view's part of the controller's first layer (no bias), for the variants
    /// whose controller takes [φ(current), …, previous]: an agent caches it per view.
    pub fn controller_view_part(&self, views: Tensor<2>) -> Option<Tensor<2>> {
        if self.variant == Variant::TdA3cIl {
            return None;
        }
        let first = self.controller.layers.first()?;
        Some(views.matmul(first.weight.val().narrow(0, 0, self.feature)))
    }

    /// The rest of the fusion from fc1's output [B, 4, F] (before its ReLU).
    fn fuse_after_first_layer(&self, first: Tensor<3>) -> Tensor<2> {
        let [b, n, f] = first.dims();
        let h = relu(self.fuse2.forward(relu(first.reshape([b * n, f])))).reshape([b, n, f]);
        let rotated = Tensor::cat(vec![h.clone().narrow(1, 1, n - 1), h.narrow(1, 0, 1)], 1);
        rotated.reshape([b, n * f])
    }

    /// The heads from CNN features: `views` [B, 4, F], `target` [B, F], `previous` one-hot
    /// [B, 7] (zeros at the first step), `eps` [B, F] noise for the posterior sample.
    /// With `label` (one-hot [B, 7]) and `eps_prior`, the prior branch runs too (training).
    pub fn heads(
        &self,
        views: Tensor<3>,
        target: Tensor<2>,
        previous: Tensor<2>,
        eps: Tensor<2>,
        label: Option<(Tensor<2>, Tensor<2>)>,
    ) -> Outputs {
        self.heads_with_state(views, target, previous, eps, label, None)
    }

    /// The heads; with memory, its state unrolled through `sequences` or, without them,
    /// one step from zeros for every row (each an episode's first step). `sequences` must
    /// cover the batch's rows.
    pub(crate) fn heads_with_state(
        &self,
        views: Tensor<3>,
        target: Tensor<2>,
        previous: Tensor<2>,
        eps: Tensor<2>,
        label: Option<(Tensor<2>, Tensor<2>)>,
        sequences: Option<&Sequences>,
    ) -> Outputs {
        let [b, n, f] = views.dims();
        let xx = self.fuse(views.clone(), target);
        let current = views.clone().narrow(1, 0, 1).reshape([b, f]);
        let all_views = views.reshape([b, n * f]);
        let memory = self.memory.as_ref().map(|cell| {
            let inputs = Tensor::cat(vec![xx.clone(), previous.clone()], 1);
            match sequences {
                Some(sequences) => unroll(cell, inputs, sequences),
                None => cell.forward(inputs, Tensor::zeros([b, cell.size], &xx.device())),
            }
        });
        self.forward_heads(HeadInputs {
            current,
            xx,
            all_views: Some(all_views),
            previous,
            eps,
            label,
            memory,
        })
    }

    /// What a decision needs, from an agent's cached parts: controller logits and the
    /// target checker's logits. Inputs are φ of the current view [B, F] and fc1's output per
    /// view [B, 4, F] (`fuse_view_part` of each view plus `fuse_target_part` of the target).
    /// The collision head only shapes training, so acting skips it (as the reference's
    /// evaluator does).
    pub fn act_from_parts(
        &self,
        current: Tensor<2>,
        fuse_first_layer: Tensor<3>,
        previous: Tensor<2>,
        eps: Tensor<2>,
    ) -> (Tensor<2>, Option<Tensor<2>>) {
        let out = self.step_from_parts(current, fuse_first_layer, previous, eps, None);
        (out.logits, out.target_check)
    }

    /// `act_from_parts` for one step of an episode: with memory, the cell steps from
    /// `state` [B, F] (`None`: an episode's first step, zeros) and `Outputs::memory` holds
    /// the state after it.
    pub fn step_from_parts(
        &self,
        current: Tensor<2>,
        fuse_first_layer: Tensor<3>,
        previous: Tensor<2>,
        eps: Tensor<2>,
        state: Option<Tensor<2>>,
    ) -> Outputs {
        let xx = self.fuse_after_first_layer(fuse_first_layer);
        let memory = self.memory.as_ref().map(|cell| {
            let [b, _] = current.dims();
            let state = state.unwrap_or_else(|| Tensor::zeros([b, cell.size], &current.device()));
            cell.forward(Tensor::cat(vec![xx.clone(), previous.clone()], 1), state)
        });
        self.forward_heads(HeadInputs {
            current,
            xx,
            all_views: None,
            previous,
            eps,
            label: None,
            memory,
        })
    }

    /// The heads from the current view's φ, the fused feature xx and, when the collision
    /// head is to run, the four views' φ side by side.
    fn forward_heads(&self, inputs: HeadInputs) -> Outputs {
        let HeadInputs {
            current,
            xx,
            all_views,
            previous,
            eps,
            label,
            memory,
        } = inputs;
        let b = current.dims()[0];
        let mut out = Outputs {
            collision: self
                .collision
                .as_ref()
                .zip(all_views)
                .map(|(m, v)| m.forward(v)),
            target_check: self.target_check.as_ref().map(|m| m.forward(xx.clone())),
            ..Outputs::of_logits(Tensor::zeros([b, NUM_ACTIONS], &xx.device()))
        };
        let previous = self
            .previous_embedding
            .as_ref()
            .map(|e| relu(e.forward(previous)));
        let controller_input = match (&self.posterior, &self.decoder, &self.fused_projection) {
            (Some(posterior), Some(decoder), _) => {
                let (mu_q, s_q) = posterior.forward(xx);
                let neo = decoder.forward(sample(self.latent_std, mu_q.clone(), s_q.clone(), eps));
                if let (Some(prior), Some(embed), Some((label, eps_prior))) =
                    (&self.prior, &self.action_embedding, label)
                {
                    let p_in = Tensor::cat(vec![current.clone(), relu(embed.forward(label))], 1);
                    let (mu_p, s_p) = prior.forward(p_in);
                    out.neo_prior = Some(decoder.forward(sample(
                        self.latent_std,
                        mu_p.clone(),
                        s_p.clone(),
                        eps_prior,
                    )));
                    out.mu_p = Some(mu_p);
                    out.s_p = Some(s_p);
                }
                out.mu_q = Some(mu_q);
                out.s_q = Some(s_q);
                out.neo = Some(neo.clone());
                Tensor::cat(
                    vec![
                        current,
                        neo,
                        previous.expect("generative variants embed the previous action"),
                    ],
                    1,
                )
            }
            (_, _, Some(projection)) => Tensor::cat(
                vec![
                    current,
                    relu(projection.forward(xx)),
                    previous.expect("no-vg embeds the previous action"),
                ],
                1,
            ),
            _ => xx,
        };
        let controller_input = match memory {
            Some(state) => {
                out.memory = Some(state.clone());
                Tensor::cat(vec![controller_input, state], 1)
            }
            None => controller_input,
        };
        out.value = self
            .value
            .as_ref()
            .map(|v| v.forward(controller_input.clone().detach()));
        out.logits = self.controller.forward(controller_input);
        out
    }

    /// One power-iteration step in every spectrally normalised layer (before a training
    /// forward).
    pub fn power_iteration(&mut self) {
        self.phi.power_iteration();
    }
}
