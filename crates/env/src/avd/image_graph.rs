//! The folder's image graph: reading the pointers and poses, keeping the largest strongly
//! connected component, grouping rotation cycles into positions and giving their images
//! headings, and placing the views.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::mat::{ImagePose, read_image_structs};
use super::{ANNOTATIONS, IMAGE_STRUCTS};
use crate::action::NUM_MOVES;
use crate::error::{EnvError, Result};
use crate::geometry::distance;
use crate::graph;
use crate::scene::{NUM_HEADINGS, ROTATION_DEG, Transitions, View, yaw_difference_deg};

#[derive(Debug, Deserialize)]
pub(super) struct Annotation {
    #[serde(default)]
    pub(super) bounding_boxes: Vec<Vec<f64>>,
    forward: String,
    backward: String,
    left: String,
    right: String,
    rotate_ccw: String,
    rotate_cw: String,
}

impl Annotation {
    /// The pointers in [`Transitions::to_array`]'s order, with their field names.
    fn pointers(&self) -> [(&'static str, &str); NUM_MOVES] {
        [
            ("forward", &self.forward),
            ("backward", &self.backward),
            ("left", &self.left),
            ("right", &self.right),
            ("rotate_ccw", &self.rotate_ccw),
            ("rotate_cw", &self.rotate_cw),
        ]
    }
}

/// Views joined by rotations, as a group id per view and the members of each group.
fn rotation_groups(transitions: &[[Option<u32>; NUM_MOVES]]) -> (Vec<usize>, Vec<Vec<u32>>) {
    let n = transitions.len();
    let mut rotations = vec![Vec::new(); n];
    for (v, t) in transitions.iter().enumerate() {
        for w in [t[4], t[5]].into_iter().flatten() {
            rotations[v].push(w);
            rotations[w as usize].push(v as u32);
        }
    }
    let mut group_of = vec![usize::MAX; n];
    let mut groups: Vec<Vec<u32>> = Vec::new();
    for start in 0..n {
        if group_of[start] != usize::MAX {
            continue;
        }
        let id = groups.len();
        let mut members = vec![start as u32];
        group_of[start] = id;
        let mut next = 0;
        while next < members.len() {
            let v = members[next] as usize;
            next += 1;
            for &w in &rotations[v] {
                if group_of[w as usize] == usize::MAX {
                    group_of[w as usize] = id;
                    members.push(w);
                }
            }
        }
        members.sort_unstable();
        groups.push(members);
    }
    (group_of, groups)
}

/// The members of `group` in rotate_ccw order, when they form exactly one cycle of
/// [`NUM_HEADINGS`] images.
fn full_cycle(transitions: &[[Option<u32>; NUM_MOVES]], group: &[u32]) -> Option<Vec<u32>> {
    if group.len() != NUM_HEADINGS {
        return None;
    }
    let mut order = vec![group[0]];
    let mut v = transitions[group[0] as usize][4]?;
    while v != group[0] {
        if order.len() == NUM_HEADINGS || order.contains(&v) {
            return None;
        }
        order.push(v);
        v = transitions[v as usize][4]?;
    }
    (order.len() == NUM_HEADINGS).then_some(order)
}

/// Heading indices for one position's views: consecutive along a full rotation cycle,
/// with the offset that best fits the real yaws; otherwise each view takes the nearest
/// heading still free (repeating only when the position has more than 12 images).
fn assign_headings(
    transitions: &[[Option<u32>; NUM_MOVES]],
    group: &[u32],
    yaws: &[f64],
    headings: &mut [u8],
) -> bool {
    let heading_deg = |h: usize| h as f64 * ROTATION_DEG;
    if let Some(order) = full_cycle(transitions, group) {
        let misfit = |offset: usize| -> f64 {
            order
                .iter()
                .enumerate()
                .map(|(k, &v)| {
                    yaw_difference_deg(yaws[v as usize], heading_deg((offset + k) % NUM_HEADINGS))
                        .powi(2)
                })
                .sum()
        };
        let offset = (0..NUM_HEADINGS)
            .min_by(|&a, &b| misfit(a).total_cmp(&misfit(b)))
            .unwrap_or(0);
        for (k, &v) in order.iter().enumerate() {
            headings[v as usize] = ((offset + k) % NUM_HEADINGS) as u8;
        }
        return true;
    }
    let mut candidates: Vec<(f64, u32, usize)> = group
        .iter()
        .flat_map(|&v| {
            (0..NUM_HEADINGS)
                .map(move |h| (yaw_difference_deg(yaws[v as usize], heading_deg(h)), v, h))
        })
        .collect();
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut assigned = vec![false; headings.len()];
    let mut taken = [false; NUM_HEADINGS];
    for &(_, v, h) in &candidates {
        if !assigned[v as usize] && !taken[h] {
            assigned[v as usize] = true;
            taken[h] = true;
            headings[v as usize] = h as u8;
        }
    }
    for &v in group {
        if !assigned[v as usize] {
            let nearest = (yaws[v as usize] / ROTATION_DEG).round() as usize % NUM_HEADINGS;
            headings[v as usize] = nearest as u8;
        }
    }
    false
}

/// The folder's image graph: every annotated image (in name order), its pose, its six
/// pointers as indices, and the reconstruction's scale.
pub(super) struct SourceGraph {
    pub(super) ann_path: PathBuf,
    pub(super) annotations: BTreeMap<String, Annotation>,
    pub(super) names: Vec<String>,
    pub(super) poses: Vec<ImagePose>,
    pub(super) pointers: Vec<[Option<u32>; NUM_MOVES]>,
    pub(super) scale: f64,
}

/// Reads `annotations.json` and `image_structs.mat`, checking that every annotated image
/// has a pose and every pointer names an annotated image.
pub(super) fn read_graph(src: &Path) -> Result<SourceGraph> {
    let ann_path = src.join(ANNOTATIONS);
    let annotations: BTreeMap<String, Annotation> = crate::io::read_json(&ann_path)?;
    let (poses, scale) = read_image_structs(&src.join(IMAGE_STRUCTS))?;
    let mut pose_of: HashMap<&str, &ImagePose> =
        poses.iter().map(|p| (p.image_name.as_str(), p)).collect();
    let names: Vec<String> = annotations.keys().cloned().collect();
    if names.is_empty() {
        return Err(EnvError::invalid(&ann_path, "*", "no images are annotated"));
    }
    let index_of: HashMap<&str, u32> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i as u32))
        .collect();
    let mut pointers = Vec::with_capacity(names.len());
    let mut ordered_poses = Vec::with_capacity(names.len());
    for name in &names {
        let pose = pose_of.remove(name.as_str()).ok_or_else(|| {
            EnvError::invalid(
                src.join(IMAGE_STRUCTS),
                "image_structs.image_name",
                format!("no entry for {name}, which annotations.json lists"),
            )
        })?;
        ordered_poses.push(pose.clone());
        let mut row = [None; NUM_MOVES];
        for (slot, (field, target)) in row.iter_mut().zip(annotations[name].pointers()) {
            if target.is_empty() {
                continue;
            }
            *slot = Some(*index_of.get(target).ok_or_else(|| {
                EnvError::invalid(
                    &ann_path,
                    format!("{name}.{field}"),
                    format!("points to {target}, which is not annotated"),
                )
            })?);
        }
        pointers.push(row);
    }
    Ok(SourceGraph {
        ann_path,
        annotations,
        names,
        poses: ordered_poses,
        pointers,
        scale,
    })
}

/// The images of the largest strongly connected component, renumbered, with pointers into
/// dropped images read as blocked.
pub(super) struct KeptGraph {
    /// Source index of every kept view.
    pub(super) source: Vec<usize>,
    pub(super) transitions: Vec<[Option<u32>; NUM_MOVES]>,
}

pub(super) fn keep_largest_component(graph: &SourceGraph) -> Result<KeptGraph> {
    let kept = graph::largest_scc(&graph::successors(&graph.pointers));
    let mut new_id = vec![None; graph.names.len()];
    for (i, &old) in kept.iter().enumerate() {
        new_id[old as usize] = Some(i as u32);
    }
    let transitions: Vec<[Option<u32>; NUM_MOVES]> = kept
        .iter()
        .map(|&old| graph.pointers[old as usize].map(|t| t.and_then(|t| new_id[t as usize])))
        .collect();
    let source: Vec<usize> = kept.iter().map(|&old| old as usize).collect();
    if let Some(v) = transitions.iter().position(|t| t[4].is_none()) {
        return Err(EnvError::invalid(
            &graph.ann_path,
            format!("{}.rotate_ccw", graph.names[source[v]]),
            "is empty, but every image needs it to form the 4-view panorama",
        ));
    }
    Ok(KeptGraph {
        source,
        transitions,
    })
}

/// The kept views placed: positions from rotation cycles, headings along them, real yaws,
/// image names and camera centres. Also returns the number of positions and of positions
/// that are not one full cycle.
pub(super) fn place_views(graph: &SourceGraph, kept: &KeptGraph) -> (Vec<View>, usize, usize) {
    let pose = |v: usize| &graph.poses[kept.source[v]];
    let count = kept.source.len();
    let yaws: Vec<f64> = (0..count)
        .map(|v| {
            let d = pose(v).direction;
            d[2].atan2(d[0]).to_degrees().rem_euclid(360.0)
        })
        .collect();
    let (group_of, groups) = rotation_groups(&kept.transitions);
    let centres: Vec<[f64; 2]> = groups
        .iter()
        .map(|members| {
            let n = members.len() as f64;
            let sum = members.iter().fold([0.0, 0.0], |acc, &v| {
                let p = pose(v as usize).world_pos;
                [acc[0] + p[0], acc[1] + p[2]]
            });
            [sum[0] / n, sum[1] / n]
        })
        .collect();
    let mut headings = vec![0u8; count];
    let irregular = groups
        .iter()
        .filter(|members| !assign_headings(&kept.transitions, members, &yaws, &mut headings))
        .count();
    // Rounded to a micrometre: the mean of the centres is otherwise off by float dust.
    let metres = |p: [f64; 2]| p.map(|x| (x * graph.scale * 1000.0).round() / 1e6);
    let views = (0..count)
        .map(|v| {
            let p = pose(v).world_pos;
            View {
                id: v as u32,
                position: metres(centres[group_of[v]]),
                heading: headings[v],
                yaw_deg: (yaws[v] * 1e6).round() / 1e6,
                transitions: Transitions::from_array(kept.transitions[v]),
                image: Some(graph.names[kept.source[v]].clone()),
                camera_world: Some([p[0], p[2]]),
            }
        })
        .collect();
    (views, groups.len(), irregular)
}

/// The median distance in millimetres between the positions a forward move joins.
pub(super) fn median_step_mm(views: &[View]) -> Option<f64> {
    let mut steps: Vec<f64> = views
        .iter()
        .filter_map(|v| {
            let w = &views[v.transitions.forward? as usize];
            let d = distance(v.position, w.position) * 1000.0;
            (d > 1e-6).then_some(d)
        })
        .collect();
    steps.sort_by(f64::total_cmp);
    steps.get(steps.len() / 2).copied()
}
