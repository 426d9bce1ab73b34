//! A learned encoder's frozen input, remembered by image content, so that the learner runs
//! the frozen CNN once per distinct view instead of once per batch that holds it.
//!
//! With a backbone (`NetworkConfig::backbone`), every image of a batch goes through a CNN
//! whose output never changes: `neonav train` caches it per view before training, but the
//! learner sees images only as shards carry them, without view ids. So it keys the frozen
//! input (the pooled grid and the backbone's features, `Encoder::frozen_input`) by a hash
//! of the image's bytes. The cache is filled once from the learner's own dataset (the
//! train split its workers render) and grows with whatever else arrives; an image it has
//! not seen is encoded live with the rest of its batch's misses. The numbers are those of
//! the live encoder (tested), since the key is the image itself.

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use neonav_env::dataset::Dataset;
use neonav_env::scene::{Modality, Resolution, Scene};
use neonav_model::layers::encoder::Encoder;
use neonav_model::network::NeoNav;
use neonav_model::training::batch::ImageSource;
use neonav_model::training::pooled::PooledImages;

use crate::error::{LearnerError, Result};
use crate::validate::ValidShard;

/// Beyond this many bytes of rows the cache stops growing (misses are still encoded).
const MAX_CACHED_BYTES: usize = 1 << 30;

/// The key of one image: its depth bytes (little-endian millimetres), its RGB bytes where
/// the modality reads them, and the depth range that scales them.
pub fn image_key(depth_le: &[u8], rgb: Option<&[u8]>, max_depth_m: f32) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    depth_le.hash(&mut h);
    rgb.unwrap_or_default().hash(&mut h);
    max_depth_m.to_bits().hash(&mut h);
    h.finish()
}

fn reads_rgb(modality: Modality) -> bool {
    modality != Modality::Depth
}

/// The frozen inputs seen so far, and the encoder that makes new ones.
pub struct FrozenCache {
    /// An inference copy of the network's encoder, taken when the learner starts: its
    /// frozen part is the same at every step.
    encoder: Encoder,
    device: Device,
    modality: Modality,
    width: usize,
    rows: HashMap<u64, Arc<[f32]>>,
    pub hits: u64,
    pub misses: u64,
}

impl FrozenCache {
    /// A cache for `model`'s encoder; `None` unless it has a backbone (a pooled encoder's
    /// fixed part alone is cheaper to compute than to look up).
    pub fn for_model(model: &NeoNav, modality: Modality, device: &Device) -> Option<Self> {
        let encoder = model.phi.valid();
        if encoder.backbone.is_empty() {
            return None;
        }
        Some(Self {
            width: encoder.frozen_width(),
            encoder,
            device: device.clone(),
            modality,
            rows: HashMap::new(),
            hits: 0,
            misses: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    fn has_room(&self) -> bool {
        self.rows.len() * self.width * 4 < MAX_CACHED_BYTES
    }

    /// Encodes every view of `scene` into the cache.
    pub fn warm(&mut self, scene: &Scene) -> Result<()> {
        let cached = PooledImages::from_encoder(scene, self.modality, &self.encoder, &self.device)?;
        let max_depth = scene.meta.camera.max_depth_m as f32;
        for view in 0..scene.num_views() as u32 {
            if !self.has_room() {
                break;
            }
            let depth: Vec<u8> = scene
                .depth(view)
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .collect();
            let rgb = scene.rgb(view).filter(|_| reads_rgb(self.modality));
            let key = image_key(&depth, rgb, max_depth);
            if let Some(row) = cached.view(view) {
                self.rows.insert(key, row.into());
            }
        }
        Ok(())
    }

    /// Warms the cache with every home of `dataset`'s train split (what workers render).
    pub fn warm_from(&mut self, dataset: &Dataset) -> Result<()> {
        let started = Instant::now();
        let names = dataset.split("train")?;
        for name in names {
            let scene = dataset.load_scene(name)?;
            self.warm(&scene)?;
        }
        tracing::info!(
            homes = names.len(),
            views = self.rows.len(),
            seconds = started.elapsed().as_secs_f64(),
            "frozen encoder inputs cached"
        );
        Ok(())
    }

    /// The frozen input of every observation of `shard`, in order; those not cached are
    /// encoded together and remembered.
    pub fn shard_rows(&mut self, shard: &ValidShard) -> Result<CachedShard> {
        let keys: Vec<u64> = shard
            .observations
            .iter()
            .map(|o| {
                let rgb = o.rgb.as_deref().filter(|_| reads_rgb(self.modality));
                image_key(&o.depth_le, rgb, shard.max_depth_m)
            })
            .collect();
        let missing: Vec<usize> = (0..keys.len())
            .filter(|&i| !self.rows.contains_key(&keys[i]))
            .collect();
        self.hits += (keys.len() - missing.len()) as u64;
        self.misses += missing.len() as u64;
        let mut fresh: HashMap<u64, Arc<[f32]>> = HashMap::new();
        if !missing.is_empty() {
            let side = shard.resolution.width as usize;
            let channels = self.modality.channels();
            let mut pixels = Vec::with_capacity(missing.len() * channels * side * side);
            for &i in &missing {
                shard
                    .model_input_into(i as u32, self.modality, &mut pixels)
                    .ok_or_else(|| {
                        LearnerError::Config(format!(
                            "shard {} lacks images for {:?}",
                            shard.sequence, self.modality
                        ))
                    })?;
            }
            let images = Tensor::<4>::from_data(
                TensorData::new(pixels, [missing.len(), channels, side, side]),
                &self.device,
            );
            let values = self
                .encoder
                .frozen_input(images)
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| LearnerError::Config(format!("reading encoder inputs: {e:?}")))?;
            for (&i, row) in missing.iter().zip(values.chunks_exact(self.width)) {
                fresh.insert(keys[i], row.into());
            }
        }
        let rows = keys
            .iter()
            .map(|k| self.rows.get(k).or_else(|| fresh.get(k)).cloned())
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| LearnerError::Config("an encoded image went missing".into()))?;
        for (key, row) in fresh {
            if !self.has_room() {
                break;
            }
            self.rows.insert(key, row);
        }
        Ok(CachedShard {
            name: shard.scene.clone(),
            width: self.width,
            rows,
        })
    }
}

/// A shard's observations as their frozen encoder inputs: 1×1 images of `width`
/// channels, which the encoder passes through to its learned layers.
pub struct CachedShard {
    name: String,
    width: usize,
    rows: Vec<Arc<[f32]>>,
}

impl ImageSource for CachedShard {
    fn name(&self) -> &str {
        &self.name
    }

    fn resolution(&self) -> Resolution {
        Resolution::square(1)
    }

    fn channels(&self, _modality: Modality) -> usize {
        self.width
    }

    fn model_input_into(&self, index: u32, _modality: Modality, out: &mut Vec<f32>) -> Option<()> {
        out.extend_from_slice(self.rows.get(index as usize)?);
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::StoredObservation;
    use bytes::Bytes;
    use neonav_env::testing::corridor_with_images;
    use neonav_model::config::{BackboneConfig, NetworkConfig};

    fn backbone_model() -> NeoNav {
        NetworkConfig::preset("tiny-pooled")
            .unwrap()
            .with_backbone(Some(
                BackboneConfig::new().with_cnn_width(4).with_feature(8),
            ))
            .init(&Device::flex())
            .unwrap()
    }

    /// A shard carrying `views` of `scene` as a worker sends them (depth only).
    fn shard_of(scene: &Scene, views: &[u32], max_depth_m: f32) -> ValidShard {
        let mut shard = crate::replay::tests::shard("w", 1, 1);
        shard.resolution = scene.observations.resolution;
        shard.max_depth_m = max_depth_m;
        shard.observations = views
            .iter()
            .map(|&v| StoredObservation {
                depth_le: Bytes::from(
                    scene
                        .depth(v)
                        .iter()
                        .flat_map(|d| d.to_le_bytes())
                        .collect::<Vec<u8>>(),
                ),
                rgb: None,
            })
            .collect();
        shard
    }

    fn rows(cached: &CachedShard) -> Vec<f32> {
        let mut out = Vec::new();
        for i in 0..cached.rows.len() as u32 {
            cached
                .model_input_into(i, Modality::Depth, &mut out)
                .unwrap();
        }
        out
    }

    #[test]
    fn cached_rows_are_the_live_encoders_whether_warmed_or_met_in_a_shard() {
        let dev = Device::flex();
        let model = backbone_model();
        let scene = corridor_with_images(3, 16);
        let max_depth = scene.meta.camera.max_depth_m as f32;
        let views = [0u32, 2, 5, 2];
        let mut pixels = Vec::new();
        for &v in &views {
            scene
                .model_input_into(v, Modality::Depth, &mut pixels)
                .unwrap();
        }
        let live = model
            .phi
            .frozen_input(Tensor::from_data(
                TensorData::new(pixels, [4, 2, 16, 16]),
                &dev,
            ))
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();

        // Unseen images are encoded with their batch and remembered.
        let mut cache = FrozenCache::for_model(&model, Modality::Depth, &dev).unwrap();
        let first = cache
            .shard_rows(&shard_of(&scene, &views, max_depth))
            .unwrap();
        assert_eq!(first.channels(Modality::Depth), 2 * 16 + 8);
        assert_eq!(first.resolution(), Resolution::square(1));
        assert_eq!((cache.hits, cache.misses, cache.len()), (0, 4, 3));
        let close = |got: &[f32]| {
            got.len() == live.len()
                && got
                    .iter()
                    .zip(&live)
                    .all(|(a, b)| (a - b).abs() <= 1e-5 * (1.0 + b.abs()))
        };
        assert!(close(&rows(&first)), "encoded live");
        let again = cache
            .shard_rows(&shard_of(&scene, &views, max_depth))
            .unwrap();
        assert_eq!((cache.hits, cache.misses), (4, 4));
        assert!(close(&rows(&again)), "from the cache");

        // Warmed from the scene itself: every view found, the same numbers.
        let mut warmed = FrozenCache::for_model(&model, Modality::Depth, &dev).unwrap();
        warmed.warm(&scene).unwrap();
        assert_eq!(warmed.len(), scene.num_views());
        let from_warm = warmed
            .shard_rows(&shard_of(&scene, &views, max_depth))
            .unwrap();
        assert_eq!((warmed.hits, warmed.misses), (4, 0));
        assert!(close(&rows(&from_warm)), "warmed");
        // The depth range is part of the key: the same bytes at another range are new.
        warmed
            .shard_rows(&shard_of(&scene, &views, 2.0 * max_depth))
            .unwrap();
        assert_eq!(warmed.misses, 4);
    }

    #[test]
    fn only_a_network_with_a_backbone_gets_a_cache() {
        let plain = NetworkConfig::preset("tiny-pooled")
            .unwrap()
            .init(&Device::flex())
            .unwrap();
        assert!(FrozenCache::for_model(&plain, Modality::Depth, &Device::flex()).is_none());
    }
}
