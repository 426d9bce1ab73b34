//! The reward of one step, in the shape of habitat's image-goal reward: geodesic progress
//! toward the goal, a bonus for stopping inside the success region, and a small cost for
//! every step and every blocked move.
//!
//! Distances here are counted in actions (the expert's shortest paths), not metres, so
//! progress is the number of actions a step took off the way to the goal: +1 for an
//! optimal move, −1 for one that leads away, 0 for a blocked move or a stop. A policy that
//! wanders then pays for every step of it, and the success bonus is worth more than the
//! longest path's progress, so that reaching the goal and saying so is what pays most.

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};

/// The weights of the reward's terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Reward per action of progress toward the success region.
    pub progress: f32,
    /// Reward for a stop inside the success region.
    pub success: f32,
    /// Cost of every step (habitat's slack reward, negated).
    pub slack: f32,
    /// Cost of a move that was blocked.
    pub collision: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            progress: 0.1,
            success: 2.5,
            slack: 0.01,
            collision: 0.05,
        }
    }
}

/// What happened at one step, as far as the reward is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepOutcome {
    /// Actions to the success region before the step minus after it (0 for a stop).
    pub progress: i32,
    /// The step was a stop inside the success region.
    pub succeeded: bool,
    /// The step was a move that the scene blocks.
    pub collided: bool,
}

impl RewardConfig {
    /// Refuses a weight that is not a finite number, naming it.
    pub fn check(&self) -> Result<()> {
        for (name, value) in [
            ("progress", self.progress),
            ("success", self.success),
            ("slack", self.slack),
            ("collision", self.collision),
        ] {
            if !value.is_finite() {
                return Err(EnvError::Config {
                    what: format!("reward.{name}"),
                    reason: format!("must be a finite number, got {value}"),
                });
            }
        }
        Ok(())
    }

    pub fn reward(&self, outcome: StepOutcome) -> f32 {
        let mut r = self.progress * outcome.progress as f32 - self.slack;
        if outcome.succeeded {
            r += self.success;
        }
        if outcome.collided {
            r -= self.collision;
        }
        r
    }
}
