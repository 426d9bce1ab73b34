//! The training loss, term by term as the reference code weighs them:
//! CE(controller, label) + 0.4·BCE(CPM, collision labels) + 0.4·BCE(TCM, [not-stop, stop])
//! + 0.1·(MSE(φ(x_{t+1}), x̂) + MSE(φ(x_{t+1}), x̂_p)) + 1e-4·KL(prior ∥ posterior).
//!
//! With `LossConfig::actor_critic`, IMPALA's actor-critic term is added (see
//! `actor_critic`).
//!
//! The KL term is the reference code's formula, which treats s as a standard deviation
//! while the sample z = μ + exp(s/2)·ε treats it as a log-variance; both are kept as the
//! reference has them so that results compare.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Int, Tensor};

use crate::config::LossConfig;
use crate::error::{ModelError, Result};
use crate::network::Outputs;
use crate::training::actor_critic::actor_critic_loss;
use crate::training::batch::SegmentLayout;

/// Scalar values of every term, for logs and metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LossTerms {
    pub total: f64,
    pub action: f64,
    pub collision: f64,
    pub target_check: f64,
    pub reconstruction: f64,
    pub kl: f64,
    /// The actor-critic term's parts (0 without one): the policy gradient, the value
    /// regression, the moves' entropy and the mean V-trace target.
    pub policy_gradient: f64,
    pub value: f64,
    pub entropy: f64,
    pub value_target: f64,
}

impl LossTerms {
    /// Every term with its name, for status reports and metrics.
    pub fn named(&self) -> [(&'static str, f64); 10] {
        [
            ("total", self.total),
            ("action", self.action),
            ("collision", self.collision),
            ("target_check", self.target_check),
            ("reconstruction", self.reconstruction),
            ("kl", self.kl),
            ("policy_gradient", self.policy_gradient),
            ("value", self.value),
            ("entropy", self.entropy),
            ("value_target", self.value_target),
        ]
    }
}

/// Labels of a batch.
#[derive(Debug, Clone)]
pub struct Labels {
    /// Action ids, [B].
    pub action: Tensor<1, Int>,
    /// 1 where that action is blocked (stop never is), [B, 7].
    pub collision: Tensor<2>,
    /// 1 where the step is inside the success region, [B].
    pub stop: Tensor<1>,
    /// Each row's weight in the action, collision and target-check terms, [B] (`None`: 1
    /// for every row): 0 for a burn-in step (`RolloutConfig::burn_in`).
    pub row_weights: Option<Tensor<1>>,
}

/// Cross-entropy of logits [B, C] against class ids [B], rows weighted by `row_weights`
/// [B] and normalised by their sum (0 when every weight is 0).
pub fn weighted_cross_entropy(
    logits: Tensor<2>,
    labels: Tensor<1, Int>,
    row_weights: Tensor<1>,
) -> Tensor<1> {
    let [b, _] = logits.dims();
    let picked = log_softmax(logits, 1)
        .gather(1, labels.reshape([b, 1]))
        .reshape([b]);
    (picked * row_weights.clone()).sum().neg() / row_weights.sum().clamp_min(1e-6)
}

/// Mean cross-entropy of logits [B, C] against class ids [B].
pub fn cross_entropy(logits: Tensor<2>, labels: Tensor<1, Int>) -> Tensor<1> {
    let [b, _] = logits.dims();
    let picked = log_softmax(logits, 1).gather(1, labels.reshape([b, 1]));
    picked.mean().neg()
}

/// Mean binary cross-entropy of sigmoid(logits) against targets, in the stable
/// max(x, 0) − x·y + log(1 + e^{−|x|}) form.
pub fn bce_with_logits<const D: usize>(logits: Tensor<D>, targets: Tensor<D>) -> Tensor<1> {
    let pos = logits.clone().clamp_min(0.0);
    let softplus_neg_abs = (logits.clone().abs().neg().exp() + 1.0).log();
    (pos - logits * targets + softplus_neg_abs).mean()
}

/// Binary cross-entropy per row (mean over columns), rows weighted by `row_weights` [B]
/// and normalised by their sum: a class-balanced BCE when rare rows weigh more.
pub fn weighted_bce_with_logits(
    logits: Tensor<2>,
    targets: Tensor<2>,
    row_weights: Tensor<1>,
) -> Tensor<1> {
    let [b, _] = logits.dims();
    let pos = logits.clone().clamp_min(0.0);
    let softplus_neg_abs = (logits.clone().abs().neg().exp() + 1.0).log();
    let per_row = (pos - logits * targets + softplus_neg_abs)
        .mean_dim(1)
        .reshape([b]);
    (per_row * row_weights.clone()).sum() / row_weights.sum().clamp_min(1e-6)
}

pub fn mse(a: Tensor<2>, b: Tensor<2>) -> Tensor<1> {
    (a - b).powf_scalar(2.0).mean()
}

/// The reference code's KL(prior ∥ posterior) with s as standard deviations.
pub fn kl_prior_posterior(
    mu_p: Tensor<2>,
    s_p: Tensor<2>,
    mu_q: Tensor<2>,
    s_q: Tensor<2>,
) -> Tensor<1> {
    let num = (mu_p - mu_q).powf_scalar(2.0) + s_p.clone().powf_scalar(2.0)
        - s_q.clone().powf_scalar(2.0);
    let den = s_q.clone().powf_scalar(2.0) * 2.0 + 1e-8;
    (num / den + (s_q + 1e-8).log() - (s_p + 1e-8).log()).mean()
}

pub(crate) fn scalar(t: &Tensor<1>) -> f64 {
    t.clone().into_scalar::<f32>() as f64
}

/// The weighted total (differentiable) and each term's value. `next_feature` is
/// φ(x_{t+1}), the feature the generative module should imagine; `layout`, the batch's
/// segments, which an actor-critic term needs.
pub fn loss(
    weights: &LossConfig,
    out: &Outputs,
    next_feature: Option<Tensor<2>>,
    labels: &Labels,
    layout: Option<&SegmentLayout>,
) -> Result<(Tensor<1>, LossTerms)> {
    let mut terms = LossTerms::default();
    let action = match &labels.row_weights {
        None => cross_entropy(out.logits.clone(), labels.action.clone()),
        Some(w) => weighted_cross_entropy(out.logits.clone(), labels.action.clone(), w.clone()),
    };
    terms.action = scalar(&action);
    let imitation = weights.actor_critic.as_ref().map_or(1.0, |c| c.imitation);
    let mut total = action * (weights.action * imitation);
    if let Some(c) = &out.collision {
        let l = match &labels.row_weights {
            None => bce_with_logits(c.clone(), labels.collision.clone()),
            Some(w) => weighted_bce_with_logits(c.clone(), labels.collision.clone(), w.clone()),
        };
        terms.collision = scalar(&l);
        total = total + l * weights.collision;
    }
    if let Some(t) = &out.target_check {
        let [b] = labels.stop.dims();
        let stop = labels.stop.clone().reshape([b, 1]);
        let target = Tensor::cat(vec![stop.clone().neg() + 1.0, stop], 1);
        let l = match (&labels.row_weights, weights.stop_weight == 1.0) {
            (None, true) => bce_with_logits(t.clone(), target),
            (row_weights, _) => {
                let mut rows = labels.stop.clone() * (weights.stop_weight - 1.0) + 1.0;
                if let Some(w) = row_weights {
                    rows = rows * w.clone();
                }
                weighted_bce_with_logits(t.clone(), target, rows)
            }
        };
        terms.target_check = scalar(&l);
        total = total + l * weights.target_check;
    }
    if let (Some(neo), Some(neo_p), Some(next)) = (&out.neo, &out.neo_prior, next_feature) {
        let l = mse(next.clone(), neo.clone()) + mse(next, neo_p.clone());
        terms.reconstruction = scalar(&l);
        total = total + l * weights.reconstruction;
    }
    if let (Some(mu_p), Some(s_p), Some(mu_q), Some(s_q)) =
        (&out.mu_p, &out.s_p, &out.mu_q, &out.s_q)
    {
        let l = kl_prior_posterior(mu_p.clone(), s_p.clone(), mu_q.clone(), s_q.clone());
        terms.kl = scalar(&l);
        total = total + l * weights.kl;
    }
    if let Some(config) = &weights.actor_critic {
        let (Some(layout), Some(value)) = (layout, &out.value) else {
            return Err(ModelError::Config(
                "an actor-critic term needs a network with a value head and a batch read as segments".into(),
            ));
        };
        let ac = actor_critic_loss(config, layout, out.logits.clone(), value.clone())?;
        terms.policy_gradient = ac.policy_gradient;
        terms.value = ac.value;
        terms.entropy = ac.entropy;
        terms.value_target = ac.mean_target;
        total = total + ac.total;
    }
    terms.total = scalar(&total);
    Ok((total, terms))
}
