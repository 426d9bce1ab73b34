//! The pooled encoder's feature cache: every view's input channels averaged to the
//! encoder's grid, computed once per scene.
//!
//! A pooled encoder (`NetworkConfig::pooled_grid`) begins with a fixed average pooling, so
//! what it reads of a 64×64 view is 64 numbers a channel. Keeping only those, a home's
//! thousands of views take about a megabyte instead of sixty, hundreds of training homes
//! fit in memory at once, and a batch is built from them without touching an image.
//! `PooledImages` is an [`ImageSource`] of grid-sized images, which the encoder passes
//! through its pooling unchanged: the same features as from the full images.

use neonav_env::scene::{Modality, Resolution, Scene};

use crate::error::{ModelError, Result};
use crate::training::batch::ImageSource;

/// One scene's views, pooled: [views, channels, grid, grid] flattened.
#[derive(Debug, Clone, PartialEq)]
pub struct PooledImages {
    name: String,
    grid: usize,
    channels: usize,
    values: Vec<f32>,
}

impl PooledImages {
    /// Pools every view of `scene` as `modality` reads it. The image side must be a
    /// multiple of `grid`.
    pub fn from_scene(scene: &Scene, modality: Modality, grid: usize) -> Result<Self> {
        let res = scene.observations.resolution;
        let side = res.width as usize;
        if grid == 0 || res.width != res.height || !side.is_multiple_of(grid) {
            return Err(ModelError::Config(format!(
                "scene {} has {}×{} images, which do not pool to a {grid}×{grid} grid",
                scene.name(),
                res.width,
                res.height
            )));
        }
        let channels = modality.channels();
        let per_view = channels * grid * grid;
        let mut values = Vec::with_capacity(scene.num_views() * per_view);
        let mut pixels = Vec::with_capacity(channels * side * side);
        for view in 0..scene.num_views() as u32 {
            pixels.clear();
            scene
                .model_input_into(view, modality, &mut pixels)
                .ok_or_else(|| {
                    ModelError::Data(format!(
                        "scene {} has no images for modality {modality:?}",
                        scene.name()
                    ))
                })?;
            pool_into(&pixels, channels, side, grid, &mut values);
        }
        Ok(Self {
            name: scene.name().to_string(),
            grid,
            channels,
            values,
        })
    }

    /// The pooled values of one view, [channels, grid, grid].
    pub fn view(&self, view: u32) -> Option<&[f32]> {
        let per_view = self.channels * self.grid * self.grid;
        let start = view as usize * per_view;
        self.values.get(start..start + per_view)
    }

    pub fn num_views(&self) -> usize {
        self.values.len() / (self.channels * self.grid * self.grid).max(1)
    }
}

/// Block means of `channels` square images of side `side` (channel-major) down to
/// `grid`×`grid`, appended to `out` channel by channel, row by row.
pub fn pool_into(pixels: &[f32], channels: usize, side: usize, grid: usize, out: &mut Vec<f32>) {
    let block = side / grid;
    let scale = 1.0 / (block * block) as f32;
    for image in pixels.chunks_exact(side * side).take(channels) {
        for gy in 0..grid {
            for gx in 0..grid {
                let mut sum = 0.0f32;
                for y in gy * block..(gy + 1) * block {
                    let row = &image[y * side + gx * block..y * side + (gx + 1) * block];
                    sum += row.iter().sum::<f32>();
                }
                out.push(sum * scale);
            }
        }
    }
}

impl ImageSource for PooledImages {
    fn name(&self) -> &str {
        &self.name
    }

    fn resolution(&self) -> Resolution {
        Resolution::square(self.grid as u32)
    }

    fn model_input_into(&self, index: u32, _modality: Modality, out: &mut Vec<f32>) -> Option<()> {
        out.extend_from_slice(self.view(index)?);
        Some(())
    }
}
