//! Scene directories: `scene.json` plus `observations.safetensors`.
//!
//! Writing is atomic per file (temporary file, fsync, rename), so an interrupted generation
//! never leaves a half-written scene that looks complete. Reading validates every field and
//! tensor against the scene's own declarations and reports the file and field at fault.

use std::fs;
use std::io::Write;
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::action::Action;
use crate::error::{EnvError, Result};
use crate::scene::{Observations, SCENE_FORMAT, SCENE_VERSION, Scene, SceneMeta};

pub const SCENE_JSON: &str = "scene.json";
pub const OBSERVATIONS: &str = "observations.safetensors";

/// Writes bytes to `path` atomically: a temporary file beside it, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| EnvError::io(dir, e))?;
    let file_name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{file_name}.tmp"));
    let mut f = fs::File::create(&tmp).map_err(|e| EnvError::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| EnvError::io(&tmp, e))?;
    f.sync_all().map_err(|e| EnvError::io(&tmp, e))?;
    drop(f);
    fs::rename(&tmp, path).map_err(|e| EnvError::io(path, e))?;
    Ok(())
}

/// Serialises a value as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| EnvError::Json {
        path: path.to_path_buf(),
        source: e,
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Reads and parses a JSON file. A syntax error names the line; a missing, unknown or
/// mistyped field names its path (`views[3].heading`).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| EnvError::io(path, e))?;
    let de = &mut serde_json::Deserializer::from_slice(&bytes);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let source = e.into_inner();
        if source.is_data() && field != "." {
            EnvError::invalid(path, field, source.to_string())
        } else {
            EnvError::Json {
                path: path.to_path_buf(),
                source,
            }
        }
    })
}

pub fn save_scene(dir: &Path, scene: &Scene) -> Result<()> {
    let obs = &scene.observations;
    let res = obs.resolution;
    let v = scene.num_views();
    let (h, w) = (res.height as usize, res.width as usize);
    let depth_bytes: Vec<u8> = obs.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let tensor_err = |name: &str, e: safetensors::SafeTensorError| EnvError::Tensor {
        path: dir.join(OBSERVATIONS),
        tensor: name.into(),
        reason: e.to_string(),
    };
    let mut tensors: Vec<(&str, TensorView<'_>)> = vec![(
        "depth",
        TensorView::new(Dtype::U16, vec![v, h, w], &depth_bytes)
            .map_err(|e| tensor_err("depth", e))?,
    )];
    if let Some(rgb) = &obs.rgb {
        tensors.push((
            "rgb",
            TensorView::new(Dtype::U8, vec![v, h, w, 3], rgb).map_err(|e| tensor_err("rgb", e))?,
        ));
    }
    if let Some(class) = &obs.class {
        tensors.push((
            "class",
            TensorView::new(Dtype::U8, vec![v, h, w], class).map_err(|e| tensor_err("class", e))?,
        ));
    }
    let bytes = safetensors::serialize(tensors, None).map_err(|e| tensor_err("*", e))?;
    fs::create_dir_all(dir).map_err(|e| EnvError::io(dir, e))?;
    write_atomic(&dir.join(OBSERVATIONS), &bytes)?;
    write_json(&dir.join(SCENE_JSON), &scene.meta)
}

/// Reads only `scene.json`, validated on its own (no images).
pub fn load_scene_meta(dir: &Path) -> Result<SceneMeta> {
    let path = dir.join(SCENE_JSON);
    let meta: SceneMeta = read_json(&path)?;
    validate_meta(&path, &meta)?;
    Ok(meta)
}

pub fn load_scene(dir: &Path) -> Result<Scene> {
    let meta = load_scene_meta(dir)?;
    let path = dir.join(OBSERVATIONS);
    let bytes = fs::read(&path).map_err(|e| EnvError::io(&path, e))?;
    let observations = parse_observations(&path, &bytes, &meta)?;
    Ok(Scene { meta, observations })
}

fn parse_observations(path: &Path, bytes: &[u8], meta: &SceneMeta) -> Result<Observations> {
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| EnvError::Tensor {
        path: path.to_path_buf(),
        tensor: "*".into(),
        reason: format!("not a valid safetensors file: {e}"),
    })?;
    let res = meta.resolution;
    let (v, h, w) = (meta.views.len(), res.height as usize, res.width as usize);
    let fetch =
        |name: &str, dtype: Dtype, shape: &[usize], required: bool| -> Result<Option<Vec<u8>>> {
            let t = match tensors.tensor(name) {
                Ok(t) => t,
                Err(_) if !required => return Ok(None),
                Err(_) => {
                    return Err(EnvError::Tensor {
                        path: path.to_path_buf(),
                        tensor: name.into(),
                        reason: "missing".into(),
                    });
                }
            };
            let bad = |reason: String| EnvError::Tensor {
                path: path.to_path_buf(),
                tensor: name.into(),
                reason,
            };
            if t.dtype() != dtype {
                return Err(bad(format!(
                    "dtype is {:?}, expected {:?}",
                    t.dtype(),
                    dtype
                )));
            }
            if t.shape() != shape {
                return Err(bad(format!(
                    "shape is {:?}, expected {:?} (views × height × width from {SCENE_JSON})",
                    t.shape(),
                    shape
                )));
            }
            Ok(Some(t.data().to_vec()))
        };
    let depth = fetch("depth", Dtype::U16, &[v, h, w], true)?
        .unwrap_or_default()
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    let rgb = fetch("rgb", Dtype::U8, &[v, h, w, 3], false)?;
    let class = fetch("class", Dtype::U8, &[v, h, w], false)?;
    if let Some(c) = &class
        && let Some(&bad) = c.iter().find(|&&x| x as usize >= meta.classes.len())
    {
        return Err(EnvError::Tensor {
            path: path.to_path_buf(),
            tensor: "class".into(),
            reason: format!(
                "class id {bad} is not in the scene's class table of {}",
                meta.classes.len()
            ),
        });
    }
    Ok(Observations {
        resolution: res,
        depth,
        rgb,
        class,
    })
}

/// Checks everything in `scene.json` that the types alone cannot.
pub fn validate_meta(path: &Path, meta: &SceneMeta) -> Result<()> {
    validate_header(path, meta)?;
    validate_views(path, meta)?;
    validate_rooms_and_objects(path, meta)?;
    validate_targets(path, meta)
}

/// The format, version, image size, camera, step and class list.
fn validate_header(path: &Path, meta: &SceneMeta) -> Result<()> {
    let bad = |field: String, reason: String| Err(EnvError::invalid(path, field, reason));
    if meta.format != SCENE_FORMAT {
        return bad(
            "format".into(),
            format!("is {:?}, expected {SCENE_FORMAT:?}", meta.format),
        );
    }
    if meta.version != SCENE_VERSION {
        return bad(
            "version".into(),
            format!(
                "is {}, this build reads version {SCENE_VERSION}",
                meta.version
            ),
        );
    }
    let res = meta.resolution;
    if res.width == 0 || res.height == 0 || res.width > 4096 || res.height > 4096 {
        return bad(
            "resolution".into(),
            format!("{}×{} is outside 1..=4096", res.width, res.height),
        );
    }
    let cam = &meta.camera;
    if !(cam.max_depth_m > 0.0 && cam.max_depth_m <= 65.535 && cam.height_m.is_finite()) {
        return bad(
            "camera".into(),
            "max_depth_m must be in (0, 65.535] and height_m finite".into(),
        );
    }
    if !(meta.step_m > 0.0 && meta.step_m.is_finite()) {
        return bad(
            "step_m".into(),
            format!("{} is not a positive length", meta.step_m),
        );
    }
    if meta.classes.is_empty() || meta.classes.len() > 256 {
        return bad("classes".into(), "must hold 1 to 256 names".into());
    }
    if meta.views.is_empty() {
        return bad("views".into(), "the scene has no views".into());
    }
    Ok(())
}

/// Each view's id, pose and transitions: ids are indices and every transition a view.
fn validate_views(path: &Path, meta: &SceneMeta) -> Result<()> {
    let bad = |field: String, reason: String| Err(EnvError::invalid(path, field, reason));
    let n = meta.views.len();
    for (i, v) in meta.views.iter().enumerate() {
        if v.id as usize != i {
            return bad(
                format!("views[{i}].id"),
                format!("is {}, expected {i} (ids are the view's index)", v.id),
            );
        }
        if !v.position.iter().all(|x| x.is_finite()) || !v.yaw_deg.is_finite() {
            return bad(
                format!("views[{i}].position"),
                "position and yaw_deg must be finite".into(),
            );
        }
        for a in Action::MOVES {
            if let Some(t) = v.transitions.get(a)
                && t as usize >= n
            {
                return bad(
                    format!("views[{i}].transitions.{}", a.name()),
                    format!("view id {t} is out of range (the scene has {n} views)"),
                );
            }
        }
        if v.transitions.rotate_ccw.is_none() {
            return bad(
                format!("views[{i}].transitions.rotate_ccw"),
                "is null, but every view needs it to form the 4-view panorama".into(),
            );
        }
    }
    Ok(())
}

/// Rooms and objects: ids are indices, boxes are not empty, classes and rooms exist.
fn validate_rooms_and_objects(path: &Path, meta: &SceneMeta) -> Result<()> {
    let bad = |field: String, reason: String| Err(EnvError::invalid(path, field, reason));
    for (i, r) in meta.rooms.iter().enumerate() {
        if r.id as usize != i || !(r.min[0] < r.max[0] && r.min[1] < r.max[1]) {
            return bad(
                format!("rooms[{i}]"),
                "id must equal the index and min < max".into(),
            );
        }
    }
    for (i, o) in meta.objects.iter().enumerate() {
        if o.id as usize != i {
            return bad(
                format!("objects[{i}].id"),
                format!("is {}, expected {i}", o.id),
            );
        }
        if !(o.min[0] < o.max[0] && o.min[1] < o.max[1] && o.bottom_m < o.top_m) {
            return bad(
                format!("objects[{i}]"),
                "needs min < max and bottom_m < top_m".into(),
            );
        }
        if !meta.classes.contains(&o.class) {
            return bad(
                format!("objects[{i}].class"),
                format!("{:?} is not in `classes`", o.class),
            );
        }
        if let Some(r) = o.room
            && r as usize >= meta.rooms.len()
        {
            return bad(
                format!("objects[{i}].room"),
                format!("room {r} is out of range"),
            );
        }
    }
    Ok(())
}

/// Targets: ids are indices, and their views and objects exist.
fn validate_targets(path: &Path, meta: &SceneMeta) -> Result<()> {
    let bad = |field: String, reason: String| Err(EnvError::invalid(path, field, reason));
    let n = meta.views.len();
    for (i, t) in meta.targets.iter().enumerate() {
        if t.id as usize != i {
            return bad(
                format!("targets[{i}].id"),
                format!("is {}, expected {i}", t.id),
            );
        }
        if t.view as usize >= n {
            return bad(
                format!("targets[{i}].view"),
                format!("view id {} is out of range ({n} views)", t.view),
            );
        }
        if let Some(o) = t.object
            && o as usize >= meta.objects.len()
        {
            return bad(
                format!("targets[{i}].object"),
                format!("object {o} is out of range"),
            );
        }
    }
    Ok(())
}
