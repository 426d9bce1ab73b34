//! Images, class masks and targets of the kept views: boxes fitted to each image's size,
//! painted as one class per object instance, and a target where an object covers enough of
//! the central region.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use super::ImportOptions;
use super::image_graph::{KeptGraph, SourceGraph};
use super::images::{AVD_IMAGE_SIZE, ViewImages};
use crate::error::{EnvError, Result};
use crate::scene::{Observations, Resolution, Target};

/// How far a box may overshoot its image (as a share of the image's side) before it is
/// taken for a box drawn on images of another size.
const BOX_OVERSHOOT: f64 = 0.05;

/// One class per object instance that a kept image's box names (named from
/// `instance_id_map.txt` when there is one), and each instance's class id.
pub(super) fn class_table(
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
pub(super) struct Painted {
    pub(super) observations: Observations,
    pub(super) targets: Vec<Target>,
}

pub(super) fn load_and_paint(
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
            let view = super::images::load(src, n, res, options.images);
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

/// One object's box, clipped to its image: (x0, y0, x1, y1, instance).
type FittedBox = (f64, f64, f64, f64, u32);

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
