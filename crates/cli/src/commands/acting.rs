//! How a checkpoint's agent acts when `eval` or `navigate` runs it. A checkpoint records
//! its settings (the recipe's stop threshold; an export's revisit penalty and greedy
//! choice, chosen on validation homes), so the model is evaluated as it was chosen; a flag
//! overrides one for one call, as when sweeping it on validation homes.

use anyhow::{Context, Result};
use clap::Args;
use neonav_model::acting::agent::{check_revisit_penalty, check_stop_threshold};
use neonav_model::acting::evaluate::Acting;
use neonav_model::checkpoint::{ActingRecord, CheckpointMeta};

#[derive(Args, Debug, Clone)]
pub struct ActingArgs {
    /// Take the most likely move instead of sampling (default: what the checkpoint records;
    /// else sample).
    #[arg(long, conflicts_with = "sample")]
    greedy: bool,
    /// Sample moves from the controller's softmax, also where the checkpoint records greedy
    /// acting.
    #[arg(long)]
    sample: bool,
    /// Stop when the target checker's probability of the goal being reached exceeds this
    /// (default: the threshold the checkpoint records, from its recipe or its export; else
    /// 0.5).
    #[arg(long)]
    stop_threshold: Option<f32>,
    /// Lower a move's logit by this for every time the agent took it before from the
    /// panorama in view, this episode (0: off; default: what the checkpoint records; else
    /// 0).
    #[arg(long)]
    revisit_penalty: Option<f32>,
}

impl ActingArgs {
    /// The flags over what `meta` records, each checked; `seed` seeds the sampling.
    pub fn resolve(&self, seed: u64, meta: &CheckpointMeta) -> Result<Acting> {
        let greedy = match (self.greedy, self.sample) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        };
        let flags = ActingRecord {
            stop_threshold: self.stop_threshold,
            revisit_penalty: self.revisit_penalty,
            greedy,
        };
        if let Some(threshold) = flags.stop_threshold {
            check_stop_threshold(threshold).context("--stop-threshold")?;
        }
        if let Some(penalty) = flags.revisit_penalty {
            check_revisit_penalty(penalty).context("--revisit-penalty")?;
        }
        let recorded = meta.recorded_acting();
        recorded
            .check()
            .context("the checkpoint's meta.json records how its agent acts")?;
        Ok(recorded.overridden_by(flags).acting(seed))
    }
}

/// The settings as a report names them: "stop threshold 0.85, revisit penalty 1, greedy".
pub fn describe(acting: &Acting) -> String {
    let mut out = format!("stop threshold {}", acting.stop_threshold);
    if acting.revisit_penalty > 0.0 {
        out.push_str(&format!(", revisit penalty {}", acting.revisit_penalty));
    }
    if acting.greedy {
        out.push_str(", greedy");
    }
    out
}
