//! One view's images: the RGB JPEG and the 16-bit millimetre depth PNG, checked against
//! each other and resized by nearest neighbour; or blank stand-ins when only the metadata
//! is at hand.

use std::path::Path;

use crate::error::{EnvError, Result};
use crate::scene::Resolution;

pub const RGB_DIR: &str = "jpg_rgb";
pub const DEPTH_DIR: &str = "high_res_depth";

/// The size of AVD's RGB and depth images, in which its bounding boxes are drawn. Blank
/// stand-in images take this size, so that boxes scale as they would with the real ones.
pub const AVD_IMAGE_SIZE: (u32, u32) = (1920, 1080);

/// The depth image's file name for an RGB image name (`…01.jpg` → `…03.png`).
pub fn depth_name(image_name: &str) -> String {
    let stem = image_name.strip_suffix(".jpg").unwrap_or(image_name);
    match stem.strip_suffix("01") {
        Some(base) => format!("{base}03.png"),
        None => format!("{stem}.png"),
    }
}

/// Where the import takes images from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageSource {
    /// `jpg_rgb/` and `high_res_depth/` in the scene folder.
    #[default]
    Files,
    /// Blank images of AVD's size: for graph-only work (the random baseline, the expert)
    /// with the published metadata alone.
    Placeholder,
}

/// One view's images, resized: depth in millimetres, RGB, and the source images' size.
pub struct ViewImages {
    pub depth: Vec<u16>,
    pub rgb: Vec<u8>,
    pub source_size: (u32, u32),
}

/// Nearest-neighbour resize of a row-major image with `ch` channels.
fn resize_nearest<T: Copy>(
    src: &[T],
    (sw, sh): (usize, usize),
    ch: usize,
    (dw, dh): (usize, usize),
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

pub(crate) fn image_err(path: &Path, reason: impl std::fmt::Display) -> EnvError {
    EnvError::Image {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Loads (or stands in for) the images of `image_name` at `res`.
pub fn load(
    src: &Path,
    image_name: &str,
    res: Resolution,
    source: ImageSource,
) -> Result<ViewImages> {
    let (w, h) = (res.width as usize, res.height as usize);
    if source == ImageSource::Placeholder {
        return Ok(ViewImages {
            depth: vec![0; w * h],
            rgb: vec![128; 3 * w * h],
            source_size: AVD_IMAGE_SIZE,
        });
    }
    let rgb_path = src.join(RGB_DIR).join(image_name);
    let rgb = image::open(&rgb_path)
        .map_err(|e| image_err(&rgb_path, e))?
        .to_rgb8();
    let depth_path = src.join(DEPTH_DIR).join(depth_name(image_name));
    let depth = match image::open(&depth_path).map_err(|e| image_err(&depth_path, e))? {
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
    if sw == 0 || sh == 0 {
        return Err(image_err(&rgb_path, "the image has no pixels"));
    }
    // AVD's depth is registered to the RGB image pixel for pixel; a depth image of another
    // size belongs to another camera or was resized, and its pixels would not line up.
    if depth.dimensions() != (sw, sh) {
        return Err(image_err(
            &depth_path,
            format!(
                "is {}×{}, but its RGB image {} is {sw}×{sh}; AVD's depth and RGB images \
                 have one size",
                depth.width(),
                depth.height(),
                rgb_path.display()
            ),
        ));
    }
    let size = (sw as usize, sh as usize);
    Ok(ViewImages {
        depth: resize_nearest(depth.as_raw(), size, 1, (w, h)),
        rgb: resize_nearest(rgb.as_raw(), size, 3, (w, h)),
        source_size: (sw, sh),
    })
}
