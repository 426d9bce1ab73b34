//! V-trace (Espeholt et al., IMPALA, 2018): value targets and policy-gradient advantages
//! for a trajectory acted by a behaviour policy μ that lags the policy π being trained.
//!
//! With truncated importance weights ρ_s = min(ρ̄, π(a_s)/μ(a_s)) and c_s = min(c̄, π/μ),
//! δ_s = ρ_s (r_s + γ_s V(x_{s+1}) − V(x_s)), the target is
//! v_s = V(x_s) + δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})), computed backwards from
//! v_T = V(x_T) (the bootstrap), and the advantage ρ_s (r_s + γ_s v_{s+1} − V(x_s)).
//! γ_s is 0 where the episode ended at step s, so nothing flows across an episode's end.
//! Plain numbers in, plain numbers out: the loss reads the network's values and
//! probabilities, detached, and feeds the results back as constants.

use crate::error::{ModelError, Result};

/// One trajectory of T steps.
#[derive(Debug, Clone, Copy)]
pub struct Trajectory<'a> {
    /// V(x_0) … V(x_T): one more than there are steps, the last the bootstrap.
    pub values: &'a [f32],
    pub rewards: &'a [f32],
    /// γ at each step (0 where its episode ended).
    pub discounts: &'a [f32],
    /// π(a_s)/μ(a_s) before truncation.
    pub ratios: &'a [f32],
}

/// The truncation levels ρ̄ (of the advantage's and δ's weight) and c̄ (of the trace).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truncation {
    pub rho: f32,
    pub c: f32,
}

impl Default for Truncation {
    /// IMPALA's ρ̄ = c̄ = 1.
    fn default() -> Self {
        Self { rho: 1.0, c: 1.0 }
    }
}

/// What V-trace gives per step.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// v_s, what V(x_s) is regressed to.
    pub values: Vec<f32>,
    /// ρ_s (r_s + γ_s v_{s+1} − V(x_s)), what log π(a_s) is weighted by.
    pub advantages: Vec<f32>,
}

pub fn vtrace(trajectory: Trajectory<'_>, truncation: Truncation) -> Result<Targets> {
    let Trajectory {
        values,
        rewards,
        discounts,
        ratios,
    } = trajectory;
    let t = rewards.len();
    if values.len() != t + 1 || discounts.len() != t || ratios.len() != t {
        return Err(ModelError::Data(format!(
            "V-trace over {t} rewards needs {} values and {t} discounts and ratios, got {}, {} and {}",
            t + 1,
            values.len(),
            discounts.len(),
            ratios.len()
        )));
    }
    let mut targets = vec![0f32; t];
    // v_{s+1} − V(x_{s+1}), zero at the bootstrap.
    let mut correction = 0f32;
    for s in (0..t).rev() {
        let rho = ratios[s].min(truncation.rho);
        let c = ratios[s].min(truncation.c);
        let delta = rho * (rewards[s] + discounts[s] * values[s + 1] - values[s]);
        correction = delta + discounts[s] * c * correction;
        targets[s] = values[s] + correction;
    }
    let advantages = (0..t)
        .map(|s| {
            let next = if s + 1 < t { targets[s + 1] } else { values[t] };
            ratios[s].min(truncation.rho) * (rewards[s] + discounts[s] * next - values[s])
        })
        .collect();
    Ok(Targets {
        values: targets,
        advantages,
    })
}
