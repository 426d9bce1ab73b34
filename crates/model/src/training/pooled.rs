//! The pooled encoder's feature cache: every view's input channels averaged to the
//! encoder's grid, computed once per scene.
//!
//! A pooled encoder (`NetworkConfig::pooled_grid`) begins with a fixed average pooling, so
//! what it reads of a 64×64 view is 64 numbers a channel. Keeping only those, a home's
//! thousands of views take about a megabyte instead of sixty, hundreds of training homes
//! fit in memory at once, and a batch is built from them without touching an image.
//! `PooledImages` is an [`ImageSource`] of grid-sized images, which the encoder passes
//! through its pooling unchanged: the same features as from the full images.
//!
//! An encoder with a frozen backbone (`Encoder::backbone`) has a larger fixed part: the
//! pooled channels and the backbone's features. `PooledImages::from_encoder` keeps that
//! whole part per view, as 1×1 images of `Encoder::frozen_width` channels, which the
//! encoder also passes through: a backbone's convolutions then run once per view and
//! never in a training update.

use burn::tensor::{Device, Tensor, TensorData};
use neonav_env::scene::{Modality, Resolution, Scene};

use crate::error::{ModelError, Result};
use crate::layers::encoder::Encoder;
use crate::training::batch::ImageSource;

/// Views encoded at once when caching a backbone's features: large enough to keep the
/// convolutions' matrix products efficient, small enough to bound the images held.
const ENCODE_CHUNK: usize = 256;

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
            append_input(scene, view, modality, &mut pixels)?;
            pool_into(&pixels, channels, side, grid, &mut values);
        }
        Ok(Self {
            name: scene.name().to_string(),
            grid,
            channels,
            values,
        })
    }

    /// Every view's fixed encoder input, `encoder.frozen_input` of its images: the pooled
    /// grid and the frozen backbone's features, [frozen_width, 1, 1] a view. For a pooled
    /// encoder without a backbone, `from_scene` keeps the same numbers in less room.
    pub fn from_encoder(
        scene: &Scene,
        modality: Modality,
        encoder: &Encoder,
        device: &Device,
    ) -> Result<Self> {
        let views: Vec<u32> = (0..scene.num_views() as u32).collect();
        Ok(Self {
            name: scene.name().to_string(),
            grid: 1,
            channels: encoder.frozen_width(),
            values: frozen_rows(scene, &views, modality, encoder, device)?,
        })
    }

    /// Whether these inputs are `encoder`'s: `scene`'s first view encoded again matches
    /// its row to within rounding (alone rather than in a chunk of views, the sums may
    /// run in another order). A cache made under one frozen backbone is wrong under another.
    pub fn encoded_by(
        &self,
        scene: &Scene,
        modality: Modality,
        encoder: &Encoder,
        device: &Device,
    ) -> Result<bool> {
        let fresh = frozen_rows(scene, &[0], modality, encoder, device)?;
        Ok(self.grid == 1
            && self.view(0).is_some_and(|row| {
                row.len() == fresh.len()
                    && row
                        .iter()
                        .zip(&fresh)
                        .all(|(a, b)| (a - b).abs() <= 1e-4 * (1.0 + b.abs()))
            }))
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

/// `encoder.frozen_input` of `views` of `scene`, one row of `frozen_width` values a view,
/// encoded `ENCODE_CHUNK` views at a time.
fn frozen_rows(
    scene: &Scene,
    views: &[u32],
    modality: Modality,
    encoder: &Encoder,
    device: &Device,
) -> Result<Vec<f32>> {
    let width = encoder.frozen_width();
    if width == 0 {
        return Err(ModelError::Config(
            "only a pooled encoder has a fixed input to cache".into(),
        ));
    }
    let side = scene.observations.resolution.width as usize;
    let channels = modality.channels();
    let mut values = Vec::with_capacity(views.len() * width);
    for chunk in views.chunks(ENCODE_CHUNK) {
        let mut pixels = Vec::with_capacity(chunk.len() * channels * side * side);
        for &view in chunk {
            append_input(scene, view, modality, &mut pixels)?;
        }
        let images = Tensor::<4>::from_data(
            TensorData::new(pixels, [chunk.len(), channels, side, side]),
            device,
        );
        values.extend(
            encoder
                .frozen_input(images)
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| ModelError::Data(format!("reading encoder inputs: {e:?}")))?,
        );
    }
    Ok(values)
}

/// Appends a view's network input, or says which scene lacks the modality's images.
fn append_input(scene: &Scene, view: u32, modality: Modality, out: &mut Vec<f32>) -> Result<()> {
    scene.model_input_into(view, modality, out).ok_or_else(|| {
        ModelError::Data(format!(
            "scene {} has no images for modality {modality:?}",
            scene.name()
        ))
    })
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

    fn channels(&self, _modality: Modality) -> usize {
        self.channels
    }

    fn model_input_into(&self, index: u32, _modality: Modality, out: &mut Vec<f32>) -> Option<()> {
        out.extend_from_slice(self.view(index)?);
        Some(())
    }
}
