//! Probes of what a network has learned, for when the success rate says nothing yet:
//! whether CNN features depend on the image at all, whether the target checker separates
//! views inside the success region from the rest, and how often the controller's most likely
//! action is one of the expert's optimal actions.

use neonav_env::Action;
use neonav_env::expert::SceneExperts;
use neonav_env::scene::Scene;
use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
use crate::policy::Agent;

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    pub views: usize,
    /// Mean |φ| over the sampled views and features.
    pub feature_mean_abs: f64,
    /// Mean over features of the standard deviation across views: near 0 means φ ignores
    /// its input.
    pub feature_std_across_views: f64,
    /// Share of φ entries above zero (ReLU output).
    pub feature_active_share: f64,
    /// Target checker's p(stop) inside and outside the success region.
    pub stop_probability_inside: f64,
    pub stop_probability_outside: f64,
    /// Share of (view, target) pairs outside the region where the controller's most likely
    /// move is an optimal one.
    pub controller_optimal_share: f64,
    pub pairs_inside: usize,
    pub pairs_outside: usize,
}

/// Probes `agent`'s network on every `stride`-th view of each scene, against every target.
pub fn diagnose(
    agent: &mut Agent<'_>,
    scenes: &[(&Scene, &SceneExperts)],
    stride: usize,
) -> Result<Diagnosis> {
    let stride = stride.max(1);
    let mut d = Diagnosis::default();
    let mut feats: Vec<Vec<f32>> = Vec::new();
    let (mut p_in, mut p_out, mut optimal) = (0.0, 0.0, 0usize);
    for (scene, experts) in scenes {
        let views: Vec<u32> = (0..scene.num_views() as u32).step_by(stride).collect();
        agent.cache_views(scene, &views)?;
        feats.extend(agent.features(scene, &views));
        for (t, expert) in experts.experts.iter().enumerate() {
            let target_view = scene.target(t as u32).view;
            for &v in &views {
                let panorama = scene
                    .panorama(v)
                    .ok_or_else(|| ModelError::Data(format!("view {v} has no panorama")))?;
                let (logits, stop) = agent.evaluate(scene, panorama, target_view, None)?;
                let p = stop.unwrap_or(0.0) as f64;
                if expert.in_success_region(v) {
                    p_in += p;
                    d.pairs_inside += 1;
                } else {
                    p_out += p;
                    d.pairs_outside += 1;
                    let best = (0..Action::MOVES.len())
                        .max_by(|&a, &b| logits[a].total_cmp(&logits[b]))
                        .unwrap_or(0);
                    if Action::from_id(best).is_some_and(|a| expert.optimal_actions(v).contains(a))
                    {
                        optimal += 1;
                    }
                }
            }
        }
    }
    d.views = feats.len();
    if let Some(first) = feats.first() {
        let (n, f) = (feats.len() as f64, first.len());
        let all = feats.iter().flatten();
        d.feature_mean_abs = all.clone().map(|x| x.abs() as f64).sum::<f64>() / (n * f as f64);
        d.feature_active_share = all.filter(|x| **x > 0.0).count() as f64 / (n * f as f64);
        d.feature_std_across_views = (0..f)
            .map(|j| {
                let mean = feats.iter().map(|r| r[j] as f64).sum::<f64>() / n;
                (feats
                    .iter()
                    .map(|r| (r[j] as f64 - mean).powi(2))
                    .sum::<f64>()
                    / n)
                    .sqrt()
            })
            .sum::<f64>()
            / f as f64;
    }
    d.stop_probability_inside = p_in / d.pairs_inside.max(1) as f64;
    d.stop_probability_outside = p_out / d.pairs_outside.max(1) as f64;
    d.controller_optimal_share = optimal as f64 / d.pairs_outside.max(1) as f64;
    Ok(d)
}
