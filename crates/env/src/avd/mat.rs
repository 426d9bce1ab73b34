//! `image_structs.mat`: every image's camera centre (`world_pos`) and viewing direction,
//! and the reconstruction's `scale` (`world_pos · scale` is millimetres).

use std::path::Path;

use matrw::{MatFile, MatVariable, MatlabType};

use crate::error::{EnvError, Result};

/// One image's pose from `image_structs.mat`.
#[derive(Debug, Clone)]
pub struct ImagePose {
    pub image_name: String,
    pub world_pos: [f64; 3],
    pub direction: [f64; 3],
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
