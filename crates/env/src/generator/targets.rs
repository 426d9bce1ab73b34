//! Target views: views whose front image shows a piece of furniture, its class covering at
//! least `target_coverage` of the central region (the middle half of each axis).
//! Selection spreads targets over objects first and over positions second, so that the
//! task set covers the home instead of one sofa from twenty angles.

use std::collections::BTreeMap;

use crate::generator::config::GeneratorConfig;
use crate::geometry::distance;
use crate::rng::Rng;
use crate::scene::{CLASS_WALL, Resolution, SceneMeta, Target};

#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    pub view: u32,
    pub class: u8,
    pub object: u32,
    pub coverage: f64,
}

/// Share of the central region per class, the best furniture class, and its main object.
pub fn candidate(
    cfg: &GeneratorConfig,
    res: Resolution,
    view: u32,
    class: &[u8],
    instance: &[u32],
) -> Option<Candidate> {
    let (w, h) = (res.width as usize, res.height as usize);
    let (r0, r1, c0, c1) = (h / 4, h - h / 4, w / 4, w - w / 4);
    let total = ((r1 - r0) * (c1 - c0)) as f64;
    let mut counts = [0u32; 256];
    for r in r0..r1 {
        for c in c0..c1 {
            counts[class[r * w + c] as usize] += 1;
        }
    }
    let (best_class, best_count) = counts
        .iter()
        .enumerate()
        .skip(CLASS_WALL as usize + 1)
        .max_by_key(|&(_, &n)| n)?;
    let coverage = *best_count as f64 / total;
    if coverage < cfg.target_coverage {
        return None;
    }
    let mut per_object: BTreeMap<u32, u32> = BTreeMap::new();
    for r in r0..r1 {
        for c in c0..c1 {
            if class[r * w + c] as usize == best_class {
                *per_object.entry(instance[r * w + c]).or_default() += 1;
            }
        }
    }
    let (&instance_id, _) = per_object
        .iter()
        .max_by_key(|&(&id, &n)| (n, std::cmp::Reverse(id)))?;
    Some(Candidate {
        view,
        class: best_class as u8,
        object: instance_id.checked_sub(1)?,
        coverage,
    })
}

/// Minimum distance between two targets on the same object.
const SAME_OBJECT_SPACING_M: f64 = 1.0;

pub fn select(
    cfg: &GeneratorConfig,
    meta: &SceneMeta,
    candidates: &[Option<Candidate>],
    rng: &mut Rng,
) -> Vec<Target> {
    let mut by_object: BTreeMap<u32, Vec<Candidate>> = BTreeMap::new();
    for c in candidates.iter().flatten() {
        by_object.entry(c.object).or_default().push(*c);
    }
    let mut groups: Vec<Vec<Candidate>> = by_object.into_values().collect();
    for g in &mut groups {
        g.sort_by(|a, b| b.coverage.total_cmp(&a.coverage).then(a.view.cmp(&b.view)));
    }
    rng.shuffle(&mut groups);
    let mut chosen: Vec<Candidate> = Vec::new();
    let position = |c: &Candidate| meta.views[c.view as usize].position;
    // Round-robin over objects: each pass gives every object at most one more target.
    let mut progressed = true;
    while chosen.len() < cfg.targets_max && progressed {
        progressed = false;
        for g in &mut groups {
            if chosen.len() >= cfg.targets_max {
                break;
            }
            let pick = g.iter().position(|c| {
                chosen
                    .iter()
                    .filter(|o| o.object == c.object)
                    .all(|o| distance(position(o), position(c)) >= SAME_OBJECT_SPACING_M)
            });
            if let Some(i) = pick {
                chosen.push(g.remove(i));
                progressed = true;
            }
        }
    }
    chosen.sort_by_key(|c| c.view);
    chosen
        .into_iter()
        .enumerate()
        .map(|(id, c)| Target {
            id: id as u32,
            view: c.view,
            object: Some(c.object),
            class: meta.classes[c.class as usize].clone(),
            coverage: (c.coverage * 1e4).round() / 1e4,
        })
        .collect()
}
