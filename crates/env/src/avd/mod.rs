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

use std::path::Path;

mod fixture;
mod image_graph;
mod images;
mod mat;
mod paint;

pub use fixture::write_fixture;
pub use images::{AVD_IMAGE_SIZE, DEPTH_DIR, ImageSource, RGB_DIR, ViewImages, depth_name};
pub use mat::{ImagePose, read_image_structs};

use crate::error::{EnvError, Result};
use crate::scene::{Camera, NUM_HEADINGS, SCENE_FORMAT, SCENE_VERSION, Scene, SceneMeta};
use image_graph::{SourceGraph, keep_largest_component, median_step_mm, place_views, read_graph};
use paint::{class_table, load_and_paint};

pub const ANNOTATIONS: &str = "annotations.json";
pub const IMAGE_STRUCTS: &str = "image_structs.mat";

/// The default share of the central region an object's box must cover to make a target.
pub const DEFAULT_MIN_COVERAGE: f64 = 0.02;
/// A home with fewer targets than this gets a warning.
pub const FEW_TARGETS: usize = 5;
/// AVD's robot moved about 30 cm between stops: a median step outside this range, in
/// millimetres, means the scale is not what the import takes it for.
const PLAUSIBLE_STEP_MM: std::ops::RangeInclusive<f64> = 200.0..=500.0;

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

/// Refuses an image size or a coverage threshold the import cannot use, before any file is read.
fn check_options(options: &ImportOptions) -> Result<()> {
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
    Ok(())
}

/// What the import leaves the user to judge: images outside the largest component,
/// positions that are not one rotation cycle (`irregular` of `positions`), a step that does
/// not look like AVD's, and too few targets.
fn import_warnings(
    graph: &SourceGraph,
    dropped: usize,
    (irregular, positions): (usize, usize),
    median_step: Option<f64>,
    targets: usize,
    options: &ImportOptions,
) -> Vec<String> {
    let mut warnings = Vec::new();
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
    if let Some(step) = median_step
        && !PLAUSIBLE_STEP_MM.contains(&step)
    {
        warnings.push(format!(
            "the median step between positions is {step:.0} mm with scale {}; AVD's robot \
             moved about 300 mm, so the scale may be wrong",
            graph.scale
        ));
    }
    if targets < FEW_TARGETS {
        warnings.push(format!(
            "only {} targets reach {:.1}% of the central region; lower the minimum coverage \
             or register goals from a task list when building a dataset",
            targets,
            options.min_coverage * 100.0
        ));
    }
    warnings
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

/// Imports the AVD scene folder `src` as scene `name`, calling `progress(images_loaded,
/// images_total)` as images load (from several threads).
pub fn import_with(
    src: &Path,
    name: &str,
    options: &ImportOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Imported> {
    check_options(options)?;
    let graph = read_graph(src)?;
    let kept = keep_largest_component(&graph)?;
    let (views, positions, irregular) = place_views(&graph, &kept);
    let (classes, class_of) = class_table(src, &graph, &kept)?;
    let painted = load_and_paint(src, &graph, &kept, (&classes, &class_of), options, progress)?;

    let dropped = graph.names.len() - kept.source.len();
    let median_step_mm = median_step_mm(&views);
    let warnings = import_warnings(
        &graph,
        dropped,
        (irregular, positions),
        median_step_mm,
        painted.targets.len(),
        options,
    );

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
