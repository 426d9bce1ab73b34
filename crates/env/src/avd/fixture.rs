//! A small scene folder in AVD's layout that the project writes itself, for tests and
//! demonstrations (AVD's own files are under AVD's licence and stay out of the repository).

use std::path::{Path, PathBuf};

use matrw::{MatFile, MatVariable, MatlabType, StructureArray};

use super::images::{DEPTH_DIR, RGB_DIR, depth_name, image_err};
use super::{ANNOTATIONS, IMAGE_STRUCTS};
use crate::error::{EnvError, Result};

/// Writes a small scene folder in AVD's layout, for tests and demonstrations: a 3 × 2
/// grid of positions 0.3 m apart with 12 images each, pointers that follow AVD's rules
/// (translations only along the image's axis, blocked at the grid's edge), synthetic 16:9
/// images and a few boxed objects. As in real AVD homes, each image's camera centre lies
/// 20 mm off its position towards where it looks, the yaws off the grid's axes are not
/// multiples of 30° (rounding them would give two images of one position the same
/// heading), and one more position, reached from the grid by a forward move, has no move
/// back (the import drops it with everything outside the largest strongly connected
/// component). Returns the image names, the dead-end position's last.
pub fn write_fixture(dir: &Path) -> Result<Vec<String>> {
    use matrw::NumericArray;
    let (gw, gh) = (3i32, 2i32);
    let dead_end = gw * gh;
    let (img_w, img_h) = (64u32, 36u32);
    let step = 300.0; // millimetres
    let scale = 2.0; // world_pos · scale = mm
    let name = |p: i32, h: i32| format!("0001100{:06}01.jpg", p * 12 + h + 1);
    let pos = |p: i32| match p == dead_end {
        true => [gw as f64 * step, 0.0, 0.0],
        false => [(p % gw) as f64 * step, 0.0, (p / gw) as f64 * step],
    };
    let cell = |x: i32, z: i32| {
        if x == gw && z == 0 {
            return Some(dead_end);
        }
        (x >= 0 && z >= 0 && x < gw && z < gh).then_some(z * gw + x)
    };
    std::fs::create_dir_all(dir.join(RGB_DIR)).map_err(|e| EnvError::io(dir, e))?;
    std::fs::create_dir_all(dir.join(DEPTH_DIR)).map_err(|e| EnvError::io(dir, e))?;
    let mut ann = serde_json::Map::new();
    let mut structs = Vec::new();
    let mut written = Vec::new();
    for p in 0..=dead_end {
        let (x, z) = (p % gw, p / gw);
        for h in 0..12 {
            let nominal = (h as f64 * 30.0).to_radians();
            let jitter = [0.0, 5.0, -16.0][(h % 3) as usize];
            let yaw = (h as f64 * 30.0 + jitter).to_radians();
            // Translations exist only at headings along the grid's axes.
            let axis_move = |turn: i32| -> String {
                if h % 3 != 0 || p == dead_end {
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
            let centre = pos(p);
            let wp = [
                centre[0] + 20.0 * nominal.cos(),
                0.0,
                centre[2] + 20.0 * nominal.sin(),
            ]
            .map(|v| v / scale);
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
            write_images(dir, &n, (p, h), (img_w, img_h))?;
            written.push(n);
        }
    }
    crate::io::write_json(&dir.join(ANNOTATIONS), &serde_json::Value::Object(ann))?;
    write_image_structs(dir, structs, scale)?;
    Ok(written)
}

/// The RGB and depth images of heading `h` at position `p`: colours that tell them apart,
/// depth rising with the heading, and a hole in a corner.
fn write_images(dir: &Path, n: &str, (p, h): (i32, i32), (img_w, img_h): (u32, u32)) -> Result<()> {
    let rgb = image::RgbImage::from_fn(img_w, img_h, |c, r| {
        image::Rgb([(p * 40) as u8, (h * 20) as u8, ((c + r) * 3) as u8])
    });
    let rgb_path = dir.join(RGB_DIR).join(n);
    rgb.save_with_format(&rgb_path, image::ImageFormat::Jpeg)
        .map_err(|e| image_err(&rgb_path, e))?;
    let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(img_w, img_h, |c, r| {
        // A hole in the corner, as Kinect depth has.
        if c < 4 && r < 4 {
            image::Luma([0])
        } else {
            image::Luma([1000 + 50 * h as u16 + c as u16 + r as u16])
        }
    });
    let depth_path = dir.join(DEPTH_DIR).join(depth_name(n));
    depth
        .save_with_format(&depth_path, image::ImageFormat::Png)
        .map_err(|e| image_err(&depth_path, e))?;
    Ok(())
}

/// `image_structs.mat`: each image's name, camera centre and direction, and the scale.
fn write_image_structs(dir: &Path, structs: Vec<MatVariable>, scale: f64) -> Result<()> {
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
    Ok(())
}
