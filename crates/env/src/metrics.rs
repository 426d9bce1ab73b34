//! Aggregate metrics over episodes, named as habitat-lab names them: `success` (SR), `spl`,
//! `collisions` (mean blocked actions per episode) and `episodes`, overall and per scene,
//! plus the paper's collision curve: the share of episodes whose action at step t collided,
//! among those still running at t.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::episode::EpisodeResult;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Metrics {
    pub episodes: usize,
    pub success: f64,
    pub spl: f64,
    pub collisions: f64,
}

impl Metrics {
    pub fn of<'a>(results: impl IntoIterator<Item = &'a EpisodeResult>) -> Metrics {
        let mut m = Metrics::default();
        for r in results {
            m.episodes += 1;
            m.success += r.success as u32 as f64;
            m.spl += r.spl;
            m.collisions += r.collisions as f64;
        }
        if m.episodes > 0 {
            let n = m.episodes as f64;
            m.success /= n;
            m.spl /= n;
            m.collisions /= n;
        }
        m
    }

    /// The metrics of the union of disjoint groups of episodes (per-scene metrics pooled
    /// into an overall figure), each group weighted by its episode count.
    pub fn pooled<'a>(groups: impl IntoIterator<Item = &'a Metrics>) -> Metrics {
        let mut m = Metrics::default();
        for g in groups {
            let n = g.episodes as f64;
            m.episodes += g.episodes;
            m.success += g.success * n;
            m.spl += g.spl * n;
            m.collisions += g.collisions * n;
        }
        if m.episodes > 0 {
            let n = m.episodes as f64;
            m.success /= n;
            m.spl /= n;
            m.collisions /= n;
        }
        m
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    #[serde(flatten)]
    pub overall: Metrics,
    pub per_scene: BTreeMap<String, Metrics>,
    /// Index t: collided / running at step t.
    pub collision_rate_per_step: Vec<f64>,
    /// Index t: episodes still running at step t, the denominator above (late steps have
    /// few, and their rates are noise).
    #[serde(default)]
    pub running_per_step: Vec<u32>,
    /// The metrics of tasks grouped by their shortest path (`PATH_GROUPS`), shortest
    /// first; groups without tasks are left out.
    #[serde(default)]
    pub by_shortest_path: Vec<PathGroup>,
    /// How the episodes ended; `None` where their paths are not known (results read back
    /// from a store keep neither the path nor whether a failure stopped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcomes: Option<Outcomes>,
}

/// How episodes ended, which says where a failure is to be mended: a wrong stop is the
/// target checker's, a timeout that passed through the goal is the checker's too (it did
/// not say "reached" there), and a timeout that never came near is the controller's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Outcomes {
    pub successes: usize,
    /// Stopped outside the success region.
    pub wrong_stops: usize,
    /// Ran out of actions without stopping.
    pub timeouts: usize,
    /// Failures (of either kind) that stood in the success region at some step.
    pub failures_through_goal: usize,
    /// Failures whose closest view was 1 to 3 actions from the success region.
    pub failures_near_goal: usize,
}

impl Outcomes {
    /// `None` unless every result knows its closest approach to the goal.
    pub fn of(results: &[EpisodeResult]) -> Option<Outcomes> {
        let mut o = Outcomes::default();
        for r in results {
            let closest = r.closest_actions?;
            match (r.success, r.stopped) {
                (true, _) => o.successes += 1,
                (false, true) => o.wrong_stops += 1,
                (false, false) => o.timeouts += 1,
            }
            if !r.success {
                match closest {
                    0 => o.failures_through_goal += 1,
                    1..=3 => o.failures_near_goal += 1,
                    _ => {}
                }
            }
        }
        Some(o)
    }
}

/// Task groups by the shortest path in actions (the final stop included), with their
/// bounds: near goals that are nearly in view, to far ones that are out of sight.
pub const PATH_GROUPS: [(&str, u32, u32); 4] = [
    ("1-4", 1, 4),
    ("5-9", 5, 9),
    ("10-19", 10, 19),
    ("20+", 20, u32::MAX),
];

/// The metrics of one group of `PATH_GROUPS`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathGroup {
    /// The group's name, such as `20+`.
    pub actions: String,
    #[serde(flatten)]
    pub metrics: Metrics,
}

/// `results` grouped by `PATH_GROUPS` (a path of 0 actions counts in the first group).
pub fn by_shortest_path(results: &[EpisodeResult]) -> Vec<PathGroup> {
    PATH_GROUPS
        .iter()
        .enumerate()
        .filter_map(|(i, &(name, low, high))| {
            let low = if i == 0 { 0 } else { low };
            let group: Vec<&EpisodeResult> = results
                .iter()
                .filter(|r| (low..=high).contains(&r.shortest_actions))
                .collect();
            (!group.is_empty()).then(|| PathGroup {
                actions: name.to_string(),
                metrics: Metrics::of(group),
            })
        })
        .collect()
}

impl Summary {
    pub fn of(results: &[EpisodeResult]) -> Summary {
        let mut by_scene: BTreeMap<String, Vec<&EpisodeResult>> = BTreeMap::new();
        for r in results {
            by_scene.entry(r.scene.clone()).or_default().push(r);
        }
        let per_scene = by_scene
            .into_iter()
            .map(|(k, v)| (k, Metrics::of(v)))
            .collect();
        Summary {
            overall: Metrics::of(results),
            per_scene,
            collision_rate_per_step: collision_curve(results),
            running_per_step: running_per_step(results),
            by_shortest_path: by_shortest_path(results),
            outcomes: Outcomes::of(results),
        }
    }
}

/// Index t: how many of `results` took an action at step t.
pub fn running_per_step(results: &[EpisodeResult]) -> Vec<u32> {
    let len = results.iter().map(|r| r.trace.len()).max().unwrap_or(0);
    (0..len)
        .map(|t| results.iter().filter(|r| r.trace.len() > t).count() as u32)
        .collect()
}

pub fn collision_curve(results: &[EpisodeResult]) -> Vec<f64> {
    let len = results.iter().map(|r| r.trace.len()).max().unwrap_or(0);
    (0..len)
        .map(|t| {
            let running: Vec<_> = results.iter().filter_map(|r| r.trace.get(t)).collect();
            let hit = running.iter().filter(|s| s.collided).count();
            hit as f64 / running.len().max(1) as f64
        })
        .collect()
}
