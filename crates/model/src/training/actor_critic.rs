//! The actor-critic term of the loss: IMPALA's V-trace-corrected policy gradient, value
//! regression and entropy bonus, over a batch read as segments (`Batch::in_segments`).
//!
//! Each segment of L steps trains its first L − 1: the last one's value is the bootstrap
//! (its own reward would need the state after it, which the segment does not hold). A
//! segment of one step (a sampled state) adds nothing. The policy is the controller's
//! softmax over the six moves; a step whose executed action was a stop, or whose
//! behaviour probability is unknown, still has a value target (with weight 1) but no
//! policy gradient.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Int, Tensor, TensorData};
use neonav_env::NUM_MOVES;

use crate::config::ActorCriticConfig;
use crate::error::{ModelError, Result};
use crate::training::batch::SegmentLayout;
use crate::training::loss::scalar;
use crate::training::vtrace::{Trajectory, Truncation, vtrace};

/// A behaviour probability is never below this in the importance weight's denominator.
const MIN_BEHAVIOUR: f32 = 1e-6;

/// The term's parts: its weighted total (differentiable) and each part's value.
pub struct ActorCriticLoss {
    pub total: Tensor<1>,
    pub policy_gradient: f64,
    pub value: f64,
    pub entropy: f64,
    /// Mean V-trace target over the trained rows, a reading of how well the policy does.
    pub mean_target: f64,
}

/// The per-row constants V-trace gives a batch: value targets and advantages with the
/// rows they apply to.
#[derive(Debug, Clone, PartialEq)]
pub struct RowTargets {
    pub values: Vec<f32>,
    pub advantages: Vec<f32>,
    /// Rows with a value target.
    pub value_rows: Vec<bool>,
    /// Rows with a policy gradient.
    pub policy_rows: Vec<bool>,
}

/// V-trace over each segment of `layout`, from the network's values (one per row) and the
/// current policy's probability of each row's executed move (`None` for a stop).
pub fn row_targets(
    config: &ActorCriticConfig,
    layout: &SegmentLayout,
    values: &[f32],
    policy: &[Option<f32>],
) -> Result<RowTargets> {
    let rows = layout.outcomes.len();
    if values.len() != rows || policy.len() != rows {
        return Err(ModelError::Data(format!(
            "{} values and {} policy probabilities for {rows} rows",
            values.len(),
            policy.len()
        )));
    }
    let mut out = RowTargets {
        values: vec![0.0; rows],
        advantages: vec![0.0; rows],
        value_rows: vec![false; rows],
        policy_rows: vec![false; rows],
    };
    let truncation = Truncation {
        rho: config.rho_bar,
        c: config.c_bar,
    };
    let mut first = 0;
    for &len in &layout.lengths {
        let trained = first..first + len.saturating_sub(1);
        if trained.is_empty() {
            first += len;
            continue;
        }
        let rewards: Vec<f32> = trained
            .clone()
            .map(|r| config.reward.reward(layout.outcomes[r]))
            .collect();
        let discounts: Vec<f32> = trained
            .clone()
            .map(|r| {
                if layout.continues[r] {
                    config.discount
                } else {
                    0.0
                }
            })
            .collect();
        let ratios: Vec<f32> = trained
            .clone()
            .map(|r| match (policy[r], layout.behaviour[r]) {
                (Some(pi), Some(mu)) => pi / mu.max(MIN_BEHAVIOUR),
                _ => 1.0,
            })
            .collect();
        let targets = vtrace(
            Trajectory {
                values: &values[first..first + len],
                rewards: &rewards,
                discounts: &discounts,
                ratios: &ratios,
            },
            truncation,
        )?;
        for (i, r) in trained.enumerate() {
            out.values[r] = targets.values[i];
            out.advantages[r] = targets.advantages[i];
            out.value_rows[r] = true;
            out.policy_rows[r] = policy[r].is_some() && layout.behaviour[r].is_some();
        }
        first += len;
    }
    Ok(out)
}

fn read(t: Tensor<1>) -> Result<Vec<f32>> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| ModelError::Data(format!("reading a tensor: {e:?}")))
}

fn mask_mean(values: Tensor<1>, mask: &[bool]) -> Tensor<1> {
    let device = values.device();
    let weights: Vec<f32> = mask.iter().map(|&m| m as u8 as f32).collect();
    let count = weights.iter().sum::<f32>().max(1.0);
    let weights = Tensor::<1>::from_data(TensorData::new(weights, [mask.len()]), &device);
    (values * weights).sum() / count
}

/// The term for controller `logits` [B, 7] and `value` [B, 1] of a batch laid out as
/// `layout`.
pub fn actor_critic_loss(
    config: &ActorCriticConfig,
    layout: &SegmentLayout,
    logits: Tensor<2>,
    value: Tensor<2>,
) -> Result<ActorCriticLoss> {
    let [b, _] = logits.dims();
    let device = logits.device();
    let moves = logits.narrow(1, 0, NUM_MOVES);
    let log_pi = log_softmax(moves, 1);
    let pi = log_pi.clone().exp();
    // Stops index move 0; their rows have no policy gradient.
    let executed: Vec<i64> = layout
        .executed
        .iter()
        .map(|&a| if a < NUM_MOVES { a as i64 } else { 0 })
        .collect();
    let executed = Tensor::<1, Int>::from_data(TensorData::new(executed, [b]), &device);
    let log_pi_executed = log_pi
        .clone()
        .gather(1, executed.reshape([b, 1]))
        .reshape([b]);
    let pi_executed = read(log_pi_executed.clone().detach().exp())?;
    let policy: Vec<Option<f32>> = layout
        .executed
        .iter()
        .zip(&pi_executed)
        .map(|(&a, &p)| (a < NUM_MOVES).then_some(p))
        .collect();
    let value = value.reshape([b]);
    let values = read(value.clone().detach())?;
    let targets = row_targets(config, layout, &values, &policy)?;
    let constant = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [b]), &device);
    let mean_target = {
        let n = targets.value_rows.iter().filter(|&&m| m).count().max(1);
        targets
            .values
            .iter()
            .zip(&targets.value_rows)
            .filter(|(_, m)| **m)
            .map(|(v, _)| *v as f64)
            .sum::<f64>()
            / n as f64
    };
    let policy_gradient = mask_mean(
        (log_pi_executed * constant(targets.advantages)).neg(),
        &targets.policy_rows,
    );
    let value_loss = mask_mean(
        (constant(targets.values) - value).powf_scalar(2.0) * 0.5,
        &targets.value_rows,
    );
    let entropy = mask_mean(
        (pi * log_pi).sum_dim(1).reshape([b]).neg(),
        &targets.policy_rows,
    );
    let (pg, v, h) = (
        scalar(&policy_gradient),
        scalar(&value_loss),
        scalar(&entropy),
    );
    let total =
        policy_gradient * config.policy + value_loss * config.value - entropy * config.entropy;
    Ok(ActorCriticLoss {
        total,
        policy_gradient: pg,
        value: v,
        entropy: h,
        mean_target,
    })
}
