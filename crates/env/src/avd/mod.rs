//! Import of real Active Vision Dataset scenes.
//!
//! An AVD scene folder holds `annotations.json` (per image: the six move pointers by image
//! name, "" when blocked, and object bounding boxes), `image_structs.mat` (a MATLAB struct
//! array with each image's `image_name`, `world_pos` and `direction`, plus the
//! reconstruction's `scale`, such that `world_pos · scale` is in millimetres),
//! `jpg_rgb/*.jpg` and 16-bit millimetre depth PNGs in `high_res_depth/` (`…01.jpg` has the
//! depth image `…03.png`). The import writes the same scene format as the generator, with
//! images resized (nearest neighbour) to the chosen resolution and a class mask painted from
//! the bounding boxes (one class per object instance). What it decides, and why:
//!
//! - **Only the largest strongly connected component is kept.** An image outside it is one
//!   an agent can enter and never leave (or never reach); tasks there would be unsolvable.
//!   Pointers into dropped images read as blocked moves.
//! - **A position is a rotation cycle.** AVD's camera sits off the robot's axis, so the 12
//!   images taken at one stop have camera centres a few centimetres apart. The images
//!   joined by rotations form one position, placed at the mean of their centres; each
//!   view still records its own centre (`camera_world`, raw units) for the paper's rule.
//! - **Headings follow the rotation order.** Rounding the real yaws to 30° gives two images
//!   of one cycle the same heading in most homes; along a 12-image cycle the headings are
//!   the consecutive indices whose offset best fits the real yaws. `yaw_deg` keeps the
//!   real yaw, and the success rule reads that.
//! - **Boxes are in the pixels of the images they were drawn on** (AVD's are 1920×1080):
//!   they scale by the RGB image's own size, a depth image of another size is an error, and
//!   so is a box far outside its image (small stand-in images would otherwise silently
//!   yield no targets). Boxes of zero area are skipped; overshoots of a few pixels, which
//!   AVD has, are clipped.
//! - **Targets fit AVD's small objects.** Each object instance becomes a target at the view
//!   where its box covers the most of the central region, if that share reaches
//!   `min_coverage` (2% by default, against 10% for procedural homes: AVD's boxes rarely
//!   cover more). A home with fewer than [`FEW_TARGETS`] targets gets a warning.
//! - **`scale` is metric.** Four homes' `scaled_world_pos / world_pos` disagree with
//!   `scale` by a factor near 1.11; with `scale`, their median step between positions
//!   (304–327 mm) matches the seven homes where both agree (309–344 mm), with the ratio it
//!   would be 335–364 mm. docs/avd.md has the figures.
//!
//! AVD's world frame has y pointing down, so the floor plane is (x, z) and a yaw measured
//! from +x towards +z turns counter-clockwise seen from above.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::Deserialize;

mod fixture;
mod images;
mod mat;

pub use fixture::write_fixture;
pub use images::{AVD_IMAGE_SIZE, DEPTH_DIR, ImageSource, RGB_DIR, ViewImages, depth_name};
pub use mat::{ImagePose, read_image_structs};

use crate::action::NUM_MOVES;
use crate::error::{EnvError, Result};
use crate::geometry::distance;
use crate::graph;
use crate::scene::{
    Camera, NUM_HEADINGS, Observations, ROTATION_DEG, Resolution, SCENE_FORMAT, SCENE_VERSION,
    Scene, SceneMeta, Target, Transitions, View, yaw_difference_deg,
};

pub const ANNOTATIONS: &str = "annotations.json";
pub const IMAGE_STRUCTS: &str = "image_structs.mat";

/// The default share of the central region an object's box must cover to make a target.
pub const DEFAULT_MIN_COVERAGE: f64 = 0.02;
/// A home with fewer targets than this gets a warning.
pub const FEW_TARGETS: usize = 5;
/// AVD's robot moved about 30 cm between stops: a median step outside this range, in
/// millimetres, means the scale is not what the import takes it for.
const PLAUSIBLE_STEP_MM: std::ops::RangeInclusive<f64> = 200.0..=500.0;
/// How far a box may overshoot its image (as a share of the image's side) before it is
/// taken for a box drawn on images of another size.
const BOX_OVERSHOOT: f64 = 0.05;

#[derive(Debug, Deserialize)]
struct Annotation {
    #[serde(default)]
    bounding_boxes: Vec<Vec<f64>>,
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

/// How to import.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImportOptions {
    /// Side of the square images written, in pixels.
    pub resolution: u32,
    /// The share of the image's central region an object's box must cover for its best
    /// view to become a target.
    pub min_coverage: f64,
    pub images: ImageSource,
}

impl Default for ImportOptions {
    fn default() -> Self {
        Self {
            resolution: 64,
            min_coverage: DEFAULT_MIN_COVERAGE,
            images: ImageSource::Files,
        }
    }
}

/// What the import found, beside the scene.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImportReport {
    /// Images annotated in the folder.
    pub images: usize,
    /// Images outside the largest strongly connected component, left out.
    pub dropped_images: usize,
    pub positions: usize,
    /// The median distance between the positions a forward move joins, in millimetres.
    pub median_step_mm: Option<f64>,
    /// Things a user should know (few targets, an implausible scale, irregular cycles).
    pub warnings: Vec<String>,
}

/// An imported scene and its report.
#[derive(Debug, Clone)]
pub struct Imported {
    pub scene: Scene,
    pub report: ImportReport,
}

/// Imports the AVD scene folder `src` as scene `name` at `resolution`×`resolution`, with
/// the default target rule.
pub fn import(src: &Path, name: &str, resolution: u32) -> Result<Scene> {
    let options = ImportOptions {
        resolution,
        ..ImportOptions::default()
    };
    Ok(import_with(src, name, &options, &|_, _| {})?.scene)
}

/// Optional `instance_id_map.txt` (lines `name id`) in the scene folder or its parent.
fn instance_names(src: &Path) -> HashMap<u32, String> {
    let candidates = [
        src.join("instance_id_map.txt"),
        src.join("..").join("instance_id_map.txt"),
    ];
    let mut names = HashMap::new();
    if let Some(text) = candidates
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok())
    {
        for line in text.lines() {
            let mut parts = line.split_whitespace();
            if let (Some(name), Some(id)) = (parts.next(), parts.next())
                && let Ok(id) = id.parse::<u32>()
            {
                names.insert(id, name.to_string());
            }
        }
    }
    names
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
struct SourceGraph {
    ann_path: PathBuf,
    annotations: BTreeMap<String, Annotation>,
    names: Vec<String>,
    poses: Vec<ImagePose>,
    pointers: Vec<[Option<u32>; NUM_MOVES]>,
    scale: f64,
}

/// Reads `annotations.json` and `image_structs.mat`, checking that every annotated image
/// has a pose and every pointer names an annotated image.
fn read_graph(src: &Path) -> Result<SourceGraph> {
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
struct KeptGraph {
    /// Source index of every kept view.
    source: Vec<usize>,
    transitions: Vec<[Option<u32>; NUM_MOVES]>,
}

fn keep_largest_component(graph: &SourceGraph) -> Result<KeptGraph> {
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
fn place_views(graph: &SourceGraph, kept: &KeptGraph) -> (Vec<View>, usize, usize) {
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
fn median_step_mm(views: &[View]) -> Option<f64> {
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

/// One class per object instance that a kept image's box names (named from
/// `instance_id_map.txt` when there is one), and each instance's class id.
fn class_table(
    src: &Path,
    graph: &SourceGraph,
    kept: &KeptGraph,
) -> Result<(Vec<String>, HashMap<u32, u8>)> {
    let mut instances: Vec<u32> = kept
        .source
        .iter()
        .flat_map(|&i| &graph.annotations[&graph.names[i]].bounding_boxes)
        .filter_map(|b| b.get(4).map(|&x| x as u32))
        .collect();
    instances.sort_unstable();
    instances.dedup();
    if instances.len() > 255 {
        return Err(EnvError::invalid(
            &graph.ann_path,
            "bounding_boxes",
            "more than 255 object instances",
        ));
    }
    let inst_names = instance_names(src);
    let mut classes = vec!["none".to_string()];
    classes.extend(instances.iter().map(|id| {
        inst_names
            .get(id)
            .cloned()
            .unwrap_or_else(|| format!("instance_{id}"))
    }));
    let class_of = instances
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i as u8 + 1))
        .collect();
    Ok((classes, class_of))
}

/// The kept views' images, class masks and targets.
struct Painted {
    observations: Observations,
    targets: Vec<Target>,
}

fn load_and_paint(
    src: &Path,
    graph: &SourceGraph,
    kept: &KeptGraph,
    (classes, class_of): (&[String], &HashMap<u32, u8>),
    options: &ImportOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Painted> {
    let res = Resolution::square(options.resolution);
    let names: Vec<&str> = kept
        .source
        .iter()
        .map(|&i| graph.names[i].as_str())
        .collect();
    let loaded_count = AtomicUsize::new(0);
    let loaded: Vec<ViewImages> = names
        .par_iter()
        .map(|n| {
            let view = images::load(src, n, res, options.images);
            progress(
                loaded_count.fetch_add(1, Ordering::Relaxed) + 1,
                names.len(),
            );
            view
        })
        .collect::<Result<_>>()?;
    let n = res.pixels();
    let mut depth = Vec::with_capacity(n * names.len());
    let mut rgb = Vec::with_capacity(3 * n * names.len());
    let mut class = vec![0u8; n * names.len()];
    let mut best_view: BTreeMap<u32, (f64, u32)> = BTreeMap::new();
    for (i, view_images) in loaded.into_iter().enumerate() {
        depth.extend(view_images.depth.into_iter().map(|d| d.min(10_000)));
        rgb.extend(view_images.rgb);
        let mask = &mut class[i * n..(i + 1) * n];
        let boxes = &graph.annotations[names[i]].bounding_boxes;
        let boxes = fitted_boxes(&graph.ann_path, names[i], boxes, view_images.source_size)?;
        paint_boxes(mask, res, &boxes, view_images.source_size, class_of);
        for (&inst, &cls) in class_of {
            let cov = central_coverage(mask, res, cls);
            if cov >= options.min_coverage {
                let e = best_view.entry(inst).or_insert((0.0, i as u32));
                if cov > e.0 {
                    *e = (cov, i as u32);
                }
            }
        }
    }
    let targets = best_view
        .iter()
        .enumerate()
        .map(|(id, (&inst, &(cov, view)))| Target {
            id: id as u32,
            view,
            object: None,
            class: classes[class_of[&inst] as usize].clone(),
            coverage: (cov * 1e4).round() / 1e4,
        })
        .collect();
    Ok(Painted {
        observations: Observations {
            resolution: res,
            depth,
            rgb: Some(rgb),
            class: Some(class),
        },
        targets,
    })
}

/// Imports the AVD scene folder `src` as scene `name`, calling `progress(images_loaded,
/// images_total)` as images load (from several threads).
pub fn import_with(
    src: &Path,
    name: &str,
    options: &ImportOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Imported> {
    if !(4..=1024).contains(&options.resolution) {
        return Err(EnvError::config(
            "resolution",
            format!("{} is outside 4..=1024", options.resolution),
        ));
    }
    if !(options.min_coverage > 0.0 && options.min_coverage <= 1.0) {
        return Err(EnvError::config(
            "min_coverage",
            format!("{} is outside (0, 1]", options.min_coverage),
        ));
    }
    let graph = read_graph(src)?;
    let kept = keep_largest_component(&graph)?;
    let (views, positions, irregular) = place_views(&graph, &kept);
    let (classes, class_of) = class_table(src, &graph, &kept)?;
    let painted = load_and_paint(src, &graph, &kept, (&classes, &class_of), options, progress)?;

    let mut warnings = Vec::new();
    let dropped = graph.names.len() - kept.source.len();
    if dropped > 0 {
        warnings.push(format!(
            "left out {dropped} of {} images outside the largest strongly connected component",
            graph.names.len()
        ));
    }
    if irregular > 0 {
        warnings.push(format!(
            "{irregular} of {positions} positions are not one rotation cycle of \
             {NUM_HEADINGS} images; their headings are the nearest free ones"
        ));
    }
    let median_step_mm = median_step_mm(&views);
    if let Some(step) = median_step_mm
        && !PLAUSIBLE_STEP_MM.contains(&step)
    {
        warnings.push(format!(
            "the median step between positions is {step:.0} mm with scale {}; AVD's robot \
             moved about 300 mm, so the scale may be wrong",
            graph.scale
        ));
    }
    if painted.targets.len() < FEW_TARGETS {
        warnings.push(format!(
            "only {} targets reach {:.1}% of the central region; lower the minimum coverage \
             or register goals from a task list when building a dataset",
            painted.targets.len(),
            options.min_coverage * 100.0
        ));
    }

    let meta = SceneMeta {
        format: SCENE_FORMAT.into(),
        version: SCENE_VERSION,
        name: name.to_string(),
        source: "avd".into(),
        seed: None,
        resolution: painted.observations.resolution,
        camera: Camera {
            height_m: 1.0,
            hfov_deg: 90.0,
            vfov_deg: 90.0,
            max_depth_m: 10.0,
        },
        step_m: 0.3,
        ceiling_m: None,
        classes,
        rooms: Vec::new(),
        objects: Vec::new(),
        views,
        targets: painted.targets,
        placeholder_images: options.images == ImageSource::Placeholder,
    };
    crate::io::validate_meta(&graph.ann_path, &meta)?;
    Ok(Imported {
        scene: Scene {
            meta,
            observations: painted.observations,
        },
        report: ImportReport {
            images: graph.names.len(),
            dropped_images: dropped,
            positions,
            median_step_mm,
            warnings,
        },
    })
}

/// One object's box, clipped to its image: (x0, y0, x1, y1, instance).
type FittedBox = (f64, f64, f64, f64, u32);

/// The boxes of one image that paint anything, clipped to the image; an error for a box
/// far outside it, which means the images are not the size the boxes were drawn on.
fn fitted_boxes(
    ann_path: &Path,
    image: &str,
    boxes: &[Vec<f64>],
    (sw, sh): (u32, u32),
) -> Result<Vec<FittedBox>> {
    let (w, h) = (sw as f64, sh as f64);
    let mut out = Vec::with_capacity(boxes.len());
    for (j, b) in boxes.iter().enumerate() {
        if b.len() < 5 {
            continue;
        }
        let fits = b[..4].iter().all(|x| x.is_finite())
            && b[0] >= -BOX_OVERSHOOT * w
            && b[1] >= -BOX_OVERSHOOT * h
            && b[2] <= (1.0 + BOX_OVERSHOOT) * w
            && b[3] <= (1.0 + BOX_OVERSHOOT) * h;
        if !fits {
            return Err(EnvError::invalid(
                ann_path,
                format!("{image}.bounding_boxes[{j}]"),
                format!(
                    "{:?} does not fit the {sw}×{sh} image: boxes are in the pixels of the \
                     images they were drawn on (AVD's are {}×{}), so the images must have that \
                     size",
                    &b[..4],
                    AVD_IMAGE_SIZE.0,
                    AVD_IMAGE_SIZE.1
                ),
            ));
        }
        let (x0, y0, x1, y1) = (b[0].max(0.0), b[1].max(0.0), b[2].min(w), b[3].min(h));
        if x1 > x0 && y1 > y0 {
            out.push((x0, y0, x1, y1, b[4] as u32));
        }
    }
    Ok(out)
}

/// Paints the class mask of one view from its boxes, larger boxes first so that smaller
/// objects in front stay visible.
fn paint_boxes(
    mask: &mut [u8],
    res: Resolution,
    boxes: &[FittedBox],
    (sw, sh): (u32, u32),
    class_of: &HashMap<u32, u8>,
) {
    let mut sorted: Vec<&FittedBox> = boxes.iter().collect();
    sorted.sort_by(|a, b| ((b.2 - b.0) * (b.3 - b.1)).total_cmp(&((a.2 - a.0) * (a.3 - a.1))));
    let (sx, sy) = (res.width as f64 / sw as f64, res.height as f64 / sh as f64);
    for &&(x0, y0, x1, y1, inst) in &sorted {
        let Some(&cls) = class_of.get(&inst) else {
            continue;
        };
        let (c0, c1) = (
            (x0 * sx).floor() as usize,
            ((x1 * sx).ceil() as usize).min(res.width as usize),
        );
        let (r0, r1) = (
            (y0 * sy).floor() as usize,
            ((y1 * sy).ceil() as usize).min(res.height as usize),
        );
        for r in r0..r1 {
            mask[r * res.width as usize + c0..r * res.width as usize + c1.max(c0)].fill(cls);
        }
    }
}

/// The share of the image's central region (the middle half in each direction) of class
/// `cls`: the same region as procedural targets are judged on.
fn central_coverage(mask: &[u8], res: Resolution, cls: u8) -> f64 {
    let (w, h) = (res.width as usize, res.height as usize);
    let mut count = 0usize;
    for r in h / 4..h - h / 4 {
        count += mask[r * w + w / 4..r * w + w - w / 4]
            .iter()
            .filter(|&&c| c == cls)
            .count();
    }
    count as f64 / ((h - h / 2) * (w - w / 2)) as f64
}
