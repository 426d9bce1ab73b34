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
