//! Import of real Active Vision Dataset scenes.
//!
//! An AVD scene folder holds `annotations.json` (per image: the six move pointers by image
//! name, "" when blocked, and object bounding boxes), `image_structs.mat` (a MATLAB struct
//! array with each image's `image_name`, `world_pos` and `direction`, plus the
//! reconstruction's `scale`, such that `world_pos · scale` is in millimetres),
//! `jpg_rgb/*.jpg` and 16-bit millimetre depth PNGs in `high_res_depth/` (`…01.jpg` has the
//! depth image `…03.png`). The import writes the same scene format as the generator, with
//! images resized (nearest neighbour) to the chosen resolution, a class mask painted from
//! the bounding boxes (one class per object instance) and targets chosen by the same
//! coverage rule as procedural scenes.
//!
//! AVD's world frame has y pointing down, so the floor plane is (x, z) and a yaw measured
//! from +x towards +z turns counter-clockwise seen from above.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use matrw::{MatFile, MatVariable, MatlabType};
use rayon::prelude::*;
use serde::Deserialize;

use crate::error::{EnvError, Result};
use crate::scene::{
    Camera, NUM_HEADINGS, Observations, ROTATION_DEG, Resolution, SCENE_FORMAT, SCENE_VERSION,
    Scene, SceneMeta, Target, Transitions, View,
};

pub const ANNOTATIONS: &str = "annotations.json";
pub const IMAGE_STRUCTS: &str = "image_structs.mat";
pub const RGB_DIR: &str = "jpg_rgb";
pub const DEPTH_DIR: &str = "high_res_depth";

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

/// One image's pose from `image_structs.mat`.
#[derive(Debug, Clone)]
pub struct ImagePose {
    pub image_name: String,
    pub world_pos: [f64; 3],
    pub direction: [f64; 3],
}

/// The depth image's file name for an RGB image name (`…01.jpg` → `…03.png`).
pub fn depth_name(image_name: &str) -> String {
    let stem = image_name.strip_suffix(".jpg").unwrap_or(image_name);
    match stem.strip_suffix("01") {
        Some(base) => format!("{base}03.png"),
        None => format!("{stem}.png"),
    }
}

fn numbers(v: &MatVariable) -> Option<Vec<f64>> {
    let MatVariable::NumericArray(n) = v else {
        return None;
    };
    Some(match n.numeric_type() {
        MatlabType::F64(x) => x.clone(),
        MatlabType::F32(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::I32(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::U8(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::I16(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::U16(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::I64(x) => x.iter().map(|&v| v as f64).collect(),
        MatlabType::U32(x) => x.iter().map(|&v| v as f64).collect(),
        _ => return None,
    })
}

fn text(v: &MatVariable) -> Option<String> {
    let MatVariable::NumericArray(n) = v else {
        return None;
    };
    match n.numeric_type() {
        MatlabType::UTF8(c) | MatlabType::UTF16(c) => Some(c.iter().collect()),
        _ => None,
    }
}

/// Reads `image_structs.mat`: the poses and the scale.
pub fn read_image_structs(path: &Path) -> Result<(Vec<ImagePose>, f64)> {
    let bad = |reason: String| EnvError::Matlab {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| EnvError::io(path, e))?;
    // The MAT parser is third-party code fed with user files: a panic inside it must
    // become an error, not a crash.
    let parsed = std::panic::catch_unwind(|| matrw::load_matfile_from_u8(&bytes))
        .map_err(|_| bad("the file is malformed (the MAT parser gave up)".into()))?;
    let mat: MatFile = parsed.map_err(|e| bad(format!("cannot parse: {e:?}")))?;
    let scale = numbers(&mat["scale"])
        .and_then(|v| v.first().copied())
        .ok_or_else(|| bad("variable `scale` is missing or not a number".into()))?;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(bad(format!(
            "`scale` is {scale}, expected a positive number"
        )));
    }
    let MatVariable::StructureArray(structs) = &mat["image_structs"] else {
        return Err(bad(
            "variable `image_structs` is missing or not a struct array".into(),
        ));
    };
    let mut poses = Vec::with_capacity(structs.value.len());
    for (i, s) in structs.value.iter().enumerate() {
        let field = |name: &str| -> Result<Vec<f64>> {
            let v = numbers(&s[name]).ok_or_else(|| {
                bad(format!(
                    "image_structs({}).{name} is missing or not numeric",
                    i + 1
                ))
            })?;
            if v.len() < 3 || !v.iter().take(3).all(|x| x.is_finite()) {
                return Err(bad(format!(
                    "image_structs({}).{name} needs 3 finite numbers",
                    i + 1
                )));
            }
            Ok(v)
        };
        let image_name = text(&s["image_name"]).ok_or_else(|| {
            bad(format!(
                "image_structs({}).image_name is missing or not text",
                i + 1
            ))
        })?;
        let p = field("world_pos")?;
        let d = field("direction")?;
        poses.push(ImagePose {
            image_name: image_name.trim().to_string(),
            world_pos: [p[0], p[1], p[2]],
            direction: [d[0], d[1], d[2]],
        });
    }
    Ok((poses, scale))
}

/// Nearest-neighbour resize of a row-major image with `ch` channels.
fn resize_nearest<T: Copy>(
    src: &[T],
    sw: usize,
    sh: usize,
    ch: usize,
    dw: usize,
    dh: usize,
) -> Vec<T> {
    let mut out = Vec::with_capacity(dw * dh * ch);
    for r in 0..dh {
        let sr = ((r as f64 + 0.5) * sh as f64 / dh as f64) as usize;
        for c in 0..dw {
            let sc = ((c as f64 + 0.5) * sw as f64 / dw as f64) as usize;
            let i = (sr.min(sh - 1) * sw + sc.min(sw - 1)) * ch;
            out.extend_from_slice(&src[i..i + ch]);
        }
    }
    out
}

fn image_err(path: &Path, reason: impl std::fmt::Display) -> EnvError {
    EnvError::Image {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// One view's images, resized: depth in millimetres, RGB, and the source image size.
type ViewImages = (Vec<u16>, Vec<u8>, (u32, u32));

fn load_view_images(src: &Path, image_name: &str, res: Resolution) -> Result<ViewImages> {
    let (w, h) = (res.width as usize, res.height as usize);
    let rgb_path = src.join(RGB_DIR).join(image_name);
    let rgb = image::open(&rgb_path)
        .map_err(|e| image_err(&rgb_path, e))?
        .to_rgb8();
    let depth_path = src.join(DEPTH_DIR).join(depth_name(image_name));
    let depth_img = image::open(&depth_path).map_err(|e| image_err(&depth_path, e))?;
    let depth = match depth_img {
        image::DynamicImage::ImageLuma16(d) => d,
        other => {
            return Err(image_err(
                &depth_path,
                format!(
                    "expected a 16-bit grey PNG of millimetres, found {:?}",
                    other.color()
                ),
            ));
        }
    };
    let (sw, sh) = rgb.dimensions();
    if sw == 0 || sh == 0 || depth.width() == 0 || depth.height() == 0 {
        return Err(image_err(&rgb_path, "an image has no pixels"));
    }
    let depth = resize_nearest(
        depth.as_raw(),
        depth.width() as usize,
        depth.height() as usize,
        1,
        w,
        h,
    );
    let rgb_small = resize_nearest(rgb.as_raw(), sw as usize, sh as usize, 3, w, h);
    Ok((depth, rgb_small, (sw, sh)))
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

/// Imports the AVD scene folder `src` as scene `name` at `resolution`×`resolution`.
pub fn import(src: &Path, name: &str, resolution: u32) -> Result<Scene> {
    import_with_progress(src, name, resolution, &|_, _| {})
}

/// As [`import`], calling `progress(images_loaded, images_total)` as images load (from
/// several threads).
pub fn import_with_progress(
    src: &Path,
    name: &str,
    resolution: u32,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Scene> {
    if !(4..=1024).contains(&resolution) {
        return Err(EnvError::config(
            "resolution",
            format!("{resolution} is outside 4..=1024"),
        ));
    }
    let res = Resolution::square(resolution);
    let ann_path = src.join(ANNOTATIONS);
    let annotations: BTreeMap<String, Annotation> = crate::io::read_json(&ann_path)?;
    let (poses, scale) = read_image_structs(&src.join(IMAGE_STRUCTS))?;
    let pose_of: HashMap<&str, &ImagePose> =
        poses.iter().map(|p| (p.image_name.as_str(), p)).collect();

    // Views in image-name order; every annotated image needs a pose.
    let names: Vec<&String> = annotations.keys().collect();
    if names.is_empty() {
        return Err(EnvError::invalid(&ann_path, "*", "no images are annotated"));
    }
    let id_of: HashMap<&str, u32> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i as u32))
        .collect();
    let mut views = Vec::with_capacity(names.len());
    for (i, name_i) in names.iter().enumerate() {
        let a = &annotations[*name_i];
        let pose = pose_of.get(name_i.as_str()).ok_or_else(|| {
            EnvError::invalid(
                src.join(IMAGE_STRUCTS),
                "image_structs.image_name",
                format!("no entry for {name_i}, which annotations.json lists"),
            )
        })?;
        let pointer = |field: &str, target: &str| -> Result<Option<u32>> {
            if target.is_empty() {
                return Ok(None);
            }
            id_of.get(target).copied().map(Some).ok_or_else(|| {
                EnvError::invalid(
                    &ann_path,
                    format!("{name_i}.{field}"),
                    format!("points to {target}, which is not annotated"),
                )
            })
        };
        let transitions = Transitions {
            forward: pointer("forward", &a.forward)?,
            backward: pointer("backward", &a.backward)?,
            left: pointer("left", &a.left)?,
            right: pointer("right", &a.right)?,
            rotate_ccw: pointer("rotate_ccw", &a.rotate_ccw)?,
            rotate_cw: pointer("rotate_cw", &a.rotate_cw)?,
        };
        let yaw = pose.direction[2]
            .atan2(pose.direction[0])
            .to_degrees()
            .rem_euclid(360.0);
        views.push(View {
            id: i as u32,
            position: [
                pose.world_pos[0] * scale / 1000.0,
                pose.world_pos[2] * scale / 1000.0,
            ],
            heading: ((yaw / ROTATION_DEG).round() as usize % NUM_HEADINGS) as u8,
            yaw_deg: (yaw * 1e6).round() / 1e6,
            transitions,
        });
    }

    // Class table: one class per object instance that any box names.
    let inst_names = instance_names(src);
    let mut instances: Vec<u32> = annotations
        .values()
        .flat_map(|a| {
            a.bounding_boxes
                .iter()
                .filter_map(|b| b.get(4).map(|&x| x as u32))
        })
        .collect();
    instances.sort_unstable();
    instances.dedup();
    if instances.len() > 255 {
        return Err(EnvError::invalid(
            &ann_path,
            "bounding_boxes",
            "more than 255 object instances",
        ));
    }
    let mut classes = vec!["none".to_string()];
    classes.extend(instances.iter().map(|id| {
        inst_names
            .get(id)
            .cloned()
            .unwrap_or_else(|| format!("instance_{id}"))
    }));
    let class_of: HashMap<u32, u8> = instances
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i as u8 + 1))
        .collect();

    let loaded_count = AtomicUsize::new(0);
    let loaded: Vec<ViewImages> = names
        .par_iter()
        .map(|n| {
            let images = load_view_images(src, n, res);
            progress(
                loaded_count.fetch_add(1, Ordering::Relaxed) + 1,
                names.len(),
            );
            images
        })
        .collect::<Result<_>>()?;
    let n = res.pixels();
    let mut depth = Vec::with_capacity(n * names.len());
    let mut rgb = Vec::with_capacity(3 * n * names.len());
    let mut class = vec![0u8; n * names.len()];
    let mut targets_by_instance: BTreeMap<u32, (f64, u32)> = BTreeMap::new();
    for (i, (d, c, (sw, sh))) in loaded.into_iter().enumerate() {
        depth.extend(d);
        rgb.extend(c);
        let mask = &mut class[i * n..(i + 1) * n];
        let boxes = &annotations[names[i]].bounding_boxes;
        // Larger boxes first so that smaller objects in front stay visible.
        let mut sorted: Vec<&Vec<f64>> = boxes.iter().filter(|b| b.len() >= 5).collect();
        sorted.sort_by(|a, b| {
            ((b[2] - b[0]) * (b[3] - b[1])).total_cmp(&((a[2] - a[0]) * (a[3] - a[1])))
        });
        for b in sorted {
            let cls = class_of[&(b[4] as u32)];
            let (sx, sy) = (res.width as f64 / sw as f64, res.height as f64 / sh as f64);
            let (c0, c1) = (
                (b[0] * sx).floor().max(0.0) as usize,
                ((b[2] * sx).ceil() as usize).min(res.width as usize),
            );
            let (r0, r1) = (
                (b[1] * sy).floor().max(0.0) as usize,
                ((b[3] * sy).ceil() as usize).min(res.height as usize),
            );
            for r in r0..r1 {
                for c in c0..c1 {
                    mask[r * res.width as usize + c] = cls;
                }
            }
        }
        // Coverage of each instance in the central region decides the targets.
        let (w, h) = (res.width as usize, res.height as usize);
        let mut counts = [0u32; 256];
        for r in h / 4..h - h / 4 {
            for c in w / 4..w - w / 4 {
                counts[mask[r * w + c] as usize] += 1;
            }
        }
        let total = ((h - h / 2) * (w - w / 2)) as f64;
        for (&inst, &cls) in &class_of {
            let cov = counts[cls as usize] as f64 / total;
            if cov >= 0.1 && views[i].transitions.rotate_ccw.is_some() {
                let e = targets_by_instance.entry(inst).or_insert((0.0, i as u32));
                if cov > e.0 {
                    *e = (cov, i as u32);
                }
            }
        }
    }
    let targets = targets_by_instance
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

    let meta = SceneMeta {
        format: SCENE_FORMAT.into(),
        version: SCENE_VERSION,
        name: name.to_string(),
        source: "avd".into(),
        seed: None,
        resolution: res,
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
        targets,
    };
    crate::io::validate_meta(&src.join(ANNOTATIONS), &meta)?;
    Ok(Scene {
        meta,
        observations: Observations {
            resolution: res,
            depth: depth.into_iter().map(|d| d.min(10_000)).collect(),
            rgb: Some(rgb),
            class: Some(class),
        },
    })
}

/// Writes a small scene folder in AVD's layout, for tests and demonstrations: a 3 × 2
/// grid of positions 0.3 m apart with 12 images each, pointers that follow AVD's rules
/// (translations only along the image's axis, blocked at the grid's edge), synthetic 16:9
/// images and a few boxed objects.
pub fn write_fixture(dir: &Path) -> Result<Vec<String>> {
    use matrw::{NumericArray, StructureArray};
    let (gw, gh) = (3i32, 2i32);
    let (img_w, img_h) = (64u32, 36u32);
    let step = 300.0; // millimetres
    let scale = 2.0; // world_pos · scale = mm
    let name = |p: i32, h: i32| format!("0001100{:06}01.jpg", p * 12 + h + 1);
    let pos = |p: i32| [(p % gw) as f64 * step, 0.0, (p / gw) as f64 * step];
    let cell = |x: i32, z: i32| (x >= 0 && z >= 0 && x < gw && z < gh).then_some(z * gw + x);
    std::fs::create_dir_all(dir.join(RGB_DIR)).map_err(|e| EnvError::io(dir, e))?;
    std::fs::create_dir_all(dir.join(DEPTH_DIR)).map_err(|e| EnvError::io(dir, e))?;
    let mut ann = serde_json::Map::new();
    let mut structs = Vec::new();
    let mut written = Vec::new();
    for p in 0..gw * gh {
        let (x, z) = (p % gw, p / gw);
        for h in 0..12 {
            let yaw = (h as f64 * 30.0).to_radians();
            // Translations exist only at headings along the grid's axes.
            let axis_move = |turn: i32| -> String {
                if h % 3 != 0 {
                    return String::new();
                }
                let dir = ((h / 3 + turn) % 4 + 4) % 4;
                let (dx, dz) = [(1, 0), (0, 1), (-1, 0), (0, -1)][dir as usize];
                cell(x + dx, z + dz).map(|q| name(q, h)).unwrap_or_default()
            };
            let boxes: Vec<serde_json::Value> = if h % 4 == 0 {
                vec![serde_json::json!([16, 8, 48, 30, 5 + (p % 2), 1])]
            } else if h % 4 == 1 {
                vec![serde_json::json!([0, 0, 20, 20, 7, 2])]
            } else {
                vec![]
            };
            let n = name(p, h);
            ann.insert(
                n.clone(),
                serde_json::json!({
                    "bounding_boxes": boxes,
                    "forward": axis_move(0),
                    "backward": axis_move(2),
                    "left": axis_move(1),
                    "right": axis_move(3),
                    "rotate_ccw": name(p, (h + 1) % 12),
                    "rotate_cw": name(p, (h + 11) % 12),
                }),
            );
            let wp = pos(p).map(|v| v / scale);
            structs.push(MatVariable::from(n.as_str()));
            structs.push(MatVariable::NumericArray(
                NumericArray::new(vec![3, 1], MatlabType::F64(wp.to_vec()), None)
                    .map_err(|e| EnvError::Generation(format!("{e:?}")))?,
            ));
            structs.push(MatVariable::NumericArray(
                NumericArray::new(
                    vec![3, 1],
                    MatlabType::F64(vec![yaw.cos(), 0.0, yaw.sin()]),
                    None,
                )
                .map_err(|e| EnvError::Generation(format!("{e:?}")))?,
            ));
            let rgb = image::RgbImage::from_fn(img_w, img_h, |c, r| {
                image::Rgb([(p * 40) as u8, (h * 20) as u8, ((c + r) * 3) as u8])
            });
            let rgb_path = dir.join(RGB_DIR).join(&n);
            rgb.save_with_format(&rgb_path, image::ImageFormat::Jpeg)
                .map_err(|e| image_err(&rgb_path, e))?;
            let depth =
                image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(img_w, img_h, |c, r| {
                    // A hole in the corner, as Kinect depth has.
                    if c < 4 && r < 4 {
                        image::Luma([0])
                    } else {
                        image::Luma([1000 + 50 * h as u16 + c as u16 + r as u16])
                    }
                });
            let depth_path = dir.join(DEPTH_DIR).join(depth_name(&n));
            depth
                .save_with_format(&depth_path, image::ImageFormat::Png)
                .map_err(|e| image_err(&depth_path, e))?;
            written.push(n);
        }
    }
    crate::io::write_json(&dir.join(ANNOTATIONS), &serde_json::Value::Object(ann))?;
    let count = structs.len() / 3;
    let array = StructureArray::new(
        vec![1, count],
        vec!["image_name".into(), "world_pos".into(), "direction".into()],
        structs,
    )
    .map_err(|e| EnvError::Generation(format!("{e:?}")))?;
    let mut mat = MatFile::new();
    mat.insert("image_structs", MatVariable::StructureArray(array));
    mat.insert("scale", MatVariable::from(scale));
    let mat_path: PathBuf = dir.join(IMAGE_STRUCTS);
    let mat_str = mat_path
        .to_str()
        .ok_or_else(|| EnvError::config("path", "not UTF-8"))?;
    matrw::save_matfile_v7(mat_str, mat, true).map_err(|e| EnvError::Matlab {
        path: mat_path.clone(),
        reason: format!("{e:?}"),
    })?;
    Ok(written)
}
