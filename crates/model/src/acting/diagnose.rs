//! Probes of what a network has learned, for when the success rate says nothing yet:
//! whether CNN features depend on the image at all, whether the target checker separates
//! views inside the success region from the rest, how often the controller's most likely
//! action is one of the expert's optimal actions, and whether that comes from the goal at all
//! (the same view judged against every target of its scene).

use neonav_env::episode::MAX_ACTIONS;
use neonav_env::expert::{Expert, SceneExperts};
use neonav_env::rng::{Rng, mix_seed};
use neonav_env::scene::Scene;
use neonav_env::tasks::Task;
use neonav_env::{Action, NUM_MOVES};
use serde::{Deserialize, Serialize};

use crate::acting::agent::{Agent, sample_softmax};
use crate::acting::evaluate::find;
use crate::error::{ModelError, Result};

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
    /// The same share for a goal-blind controller: at each view, the most likely move of
    /// the controller's distribution averaged over all the scene's targets. A controller that
    /// has learnt to head for the goal scores above it; one that has only learnt which moves
    /// are good anywhere (open space ahead, no wall) scores the same.
    pub goal_blind_optimal_share: f64,
    /// Mean total-variation distance between the controller's move distribution for a
    /// (view, target) pair and that view's average over targets: 0 when the controller
    /// ignores the goal, 1 at most.
    pub goal_sensitivity: f64,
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
    // Each (view, target) pair is probed as an episode's first step.
    agent.reset_memory();
    let mut d = Diagnosis::default();
    let mut feats: Vec<Vec<f32>> = Vec::new();
    let (mut p_in, mut p_out, mut optimal, mut blind_optimal) = (0.0, 0.0, 0usize, 0usize);
    let (mut distance_sum, mut pairs) = (0.0, 0usize);
    for (scene, experts) in scenes {
        let views: Vec<u32> = (0..scene.num_views() as u32).step_by(stride).collect();
        agent.cache_views(scene, &views)?;
        feats.extend(agent.features(scene, &views));
        for &v in &views {
            let panorama = scene
                .panorama(v)
                .ok_or_else(|| ModelError::Data(format!("view {v} has no panorama")))?;
            let mut per_target = Vec::with_capacity(experts.experts.len());
            for (t, expert) in experts.experts.iter().enumerate() {
                let target_view = scene.target(t as u32).view;
                let (logits, stop) = agent.evaluate(scene, panorama, target_view, None)?;
                let moves = softmax(&logits[..NUM_MOVES]);
                let p = stop.unwrap_or(0.0) as f64;
                if expert.in_success_region(v) {
                    p_in += p;
                    d.pairs_inside += 1;
                } else {
                    p_out += p;
                    d.pairs_outside += 1;
                    if is_optimal(expert, v, argmax(&moves)) {
                        optimal += 1;
                    }
                }
                per_target.push(moves);
            }
            let mut mean = [0.0; NUM_MOVES];
            for moves in &per_target {
                for (m, p) in mean.iter_mut().zip(moves) {
                    *m += p / per_target.len() as f64;
                }
            }
            let blind_best = argmax(&mean);
            for (moves, expert) in per_target.iter().zip(&experts.experts) {
                distance_sum += 0.5
                    * moves
                        .iter()
                        .zip(&mean)
                        .map(|(p, m)| (p - m).abs())
                        .sum::<f64>();
                pairs += 1;
                if !expert.in_success_region(v) && is_optimal(expert, v, blind_best) {
                    blind_optimal += 1;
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
    d.goal_blind_optimal_share = blind_optimal as f64 / d.pairs_outside.max(1) as f64;
    d.goal_sensitivity = distance_sum / pairs.max(1) as f64;
    Ok(d)
}

fn softmax(logits: &[f32]) -> [f64; NUM_MOVES] {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut p = [0.0; NUM_MOVES];
    for (p, &l) in p.iter_mut().zip(logits) {
        *p = ((l - max) as f64).exp();
    }
    let total: f64 = p.iter().sum();
    p.map(|x| x / total)
}

fn argmax(p: &[f64]) -> usize {
    (0..p.len())
        .max_by(|&a, &b| p[a].total_cmp(&p[b]))
        .unwrap_or(0)
}

fn is_optimal(expert: &Expert, view: u32, move_index: usize) -> bool {
    expert
        .optimal_actions(view)
        .contains(Action::MOVES[move_index])
}

/// What the controller achieves on its own: walks of `MAX_ACTIONS` moves that never stop,
/// from the tasks' starts. Splits a low success rate into its two causes: a controller that
/// does not find the goal (reach rate no better than a random walk's) and a target checker
/// that does not recognise it (AUC near 0.5, or a p(stop) that never crosses 0.5 there).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RolloutProbe {
    pub episodes: usize,
    /// Share of walks that enter the success region: the success rate a perfect target
    /// checker would give this controller.
    pub reach_rate: f64,
    /// The same for a uniform random walk over the six moves from the same starts.
    pub random_walk_reach_rate: f64,
    /// Mean number of moves before the first entry, over the walks that enter.
    pub mean_moves_to_reach: f64,
    /// Target checker on the controller's visited steps: the probability that a step inside
    /// the region scores a higher p(stop) than one outside (0.5 is chance). None without a
    /// target checker (no steps are scored) or without steps of both kinds.
    pub stop_auc: Option<f64>,
    pub steps_inside: usize,
    pub steps_outside: usize,
}

/// Runs the probe on `tasks`; the controller samples from its softmax with `seed` (or takes
/// the argmax when the agent is greedy).
pub fn probe_rollouts(
    agent: &mut Agent<'_>,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    seed: u64,
) -> Result<RolloutProbe> {
    let mut probe = RolloutProbe {
        episodes: tasks.len(),
        ..RolloutProbe::default()
    };
    let (mut reached, mut random_reached, mut moves_to_reach) = (0usize, 0usize, 0usize);
    let (mut inside, mut outside): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    for task in tasks {
        let (scene, experts) = find(scenes, task)?;
        let expert = experts.target(task.target);
        let target_view = scene.target(task.target).view;
        // Per-task seeds (for the latent noise too), as in evaluation.
        agent.reseed(mix_seed(&[seed, task.id as u64]));
        agent.reset_memory();
        let mut rng = Rng::new(mix_seed(&[seed, task.id as u64, 2]));
        // The walk goes on past its first entry, so that the target checker is scored on
        // steps inside the region too. Returns the number of moves before the first entry.
        let walk = |choose: &mut dyn FnMut(u32, Option<Action>) -> Result<Action>| {
            let (mut view, mut previous, mut first_entry) = (task.start, None, None);
            for moves in 0..MAX_ACTIONS {
                if first_entry.is_none() && expert.in_success_region(view) {
                    first_entry = Some(moves);
                }
                let action = choose(view, previous)?;
                if let Some(next) = scene.next(view, action) {
                    view = next;
                }
                previous = Some(action);
            }
            Ok::<_, ModelError>(first_entry)
        };
        let mut stop_scores = Vec::new();
        let entry = walk(&mut |view, previous| {
            let panorama = scene
                .panorama(view)
                .ok_or_else(|| ModelError::Data(format!("view {view} has no panorama")))?;
            let (logits, stop) = agent.observe(scene, panorama, target_view, previous)?;
            if let Some(p) = stop {
                stop_scores.push((expert.in_success_region(view), p));
            }
            let moves = &logits[..NUM_MOVES];
            let pick = if agent.greedy {
                (0..NUM_MOVES)
                    .max_by(|&a, &b| moves[a].total_cmp(&moves[b]))
                    .unwrap_or(0)
            } else {
                sample_softmax(moves, &mut rng)
            };
            Ok(Action::MOVES[pick])
        })?;
        if let Some(m) = entry {
            reached += 1;
            moves_to_reach += m;
        }
        for (is_inside, p) in stop_scores {
            if is_inside {
                inside.push(p);
            } else {
                outside.push(p);
            }
        }
        let mut random = Rng::new(mix_seed(&[seed, task.id as u64, 1]));
        if walk(&mut |_, _| Ok(Action::MOVES[random.below(NUM_MOVES)]))?.is_some() {
            random_reached += 1;
        }
    }
    let n = tasks.len().max(1) as f64;
    probe.reach_rate = reached as f64 / n;
    probe.random_walk_reach_rate = random_reached as f64 / n;
    probe.mean_moves_to_reach = moves_to_reach as f64 / reached.max(1) as f64;
    probe.steps_inside = inside.len();
    probe.steps_outside = outside.len();
    probe.stop_auc = (!inside.is_empty() && !outside.is_empty()).then(|| auc(&inside, &outside));
    Ok(probe)
}

/// P(a > b) + P(a = b) / 2 for a drawn from `positive` and b from `negative`.
fn auc(positive: &[f32], negative: &[f32]) -> f64 {
    let mut sorted = negative.to_vec();
    sorted.sort_by(f32::total_cmp);
    let total: f64 = positive
        .iter()
        .map(|p| {
            let below = sorted.partition_point(|n| n < p);
            let not_above = sorted.partition_point(|n| n <= p);
            below as f64 + (not_above - below) as f64 / 2.0
        })
        .sum();
    total / (positive.len() as f64 * sorted.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::auc;

    #[test]
    fn auc_is_one_for_separated_scores_and_half_for_ties() {
        assert_eq!(auc(&[0.9, 0.8], &[0.1, 0.2, 0.3]), 1.0);
        assert_eq!(auc(&[0.1], &[0.9]), 0.0);
        assert_eq!(auc(&[0.5, 0.5], &[0.5]), 0.5);
        assert!((auc(&[0.4, 0.6], &[0.5]) - 0.5).abs() < 1e-12);
    }
}
