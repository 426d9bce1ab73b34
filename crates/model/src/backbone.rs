//! A learned encoder's frozen CNN on disk: what `neonav encoder train` writes and a recipe's
//! `backbone.weights` names.
//!
//! A directory holds `backbone.safetensors` (the CNN's weights, its spectral-norm vectors
//! and its input mean image) and `backbone.json` (its shape, the modality and image size it
//! reads, and how it was trained). A fresh navigation network takes the weights in
//! (`install`); from then on they travel inside its checkpoints and policy snapshots, so
//! workers, the evaluator and resumed runs never read this directory again.

use std::fs;
use std::path::{Path, PathBuf};

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use neonav_env::Modality;
use serde::{Deserialize, Serialize};

use crate::config::{BackboneConfig, NetworkConfig};
use crate::error::{ModelError, Result};
use crate::layers::encoder::{Encoder, EncoderConfig};
use crate::network::NeoNav;

pub const BACKBONE_FORMAT: &str = "neonav-backbone";
pub const WEIGHTS_FILE: &str = "backbone.safetensors";
pub const META_FILE: &str = "backbone.json";

/// `backbone.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneMeta {
    pub format: String,
    pub backbone: BackboneConfig,
    pub modality: Modality,
    pub image_size: usize,
    /// How it was trained and how it scored on held-out homes (free-form).
    #[serde(default)]
    pub trained: serde_json::Value,
}

impl BackboneMeta {
    /// The CNN this file describes, freshly initialised (weights to be loaded).
    pub fn encoder_config(&self) -> Result<EncoderConfig> {
        let downsamplings = NetworkConfig::new()
            .with_image_size(self.image_size)
            .downsamplings()?;
        Ok(EncoderConfig::new(
            self.modality.channels(),
            downsamplings,
            self.backbone.cnn_width,
            self.backbone.feature,
        )
        .with_image_size(self.image_size)
        .with_center_input(true))
    }
}

/// Writes `encoder` and `meta` to `dir` (created; an existing backbone there is refused,
/// so that nothing trained is overwritten by accident).
pub fn save(dir: &Path, encoder: &Encoder, meta: &BackboneMeta) -> Result<PathBuf> {
    refuse_existing(dir)?;
    let weights_path = dir.join(WEIGHTS_FILE);
    fs::create_dir_all(dir).map_err(|e| ModelError::io(dir, e))?;
    let mut store = SafetensorsStore::from_bytes(None);
    encoder
        .save_into(&mut store)
        .map_err(|e| ModelError::checkpoint(&weights_path, format!("serialising: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| ModelError::checkpoint(&weights_path, format!("serialising: {e}")))?;
    let json = serde_json::to_string_pretty(meta)
        .map_err(|e| ModelError::Data(format!("writing {META_FILE}: {e}")))?;
    // Weights first under a temporary name, then the metadata, then the rename: a
    // directory with `backbone.safetensors` is always whole.
    let partial = dir.join(format!("{WEIGHTS_FILE}.partial"));
    fs::write(&partial, &bytes).map_err(|e| ModelError::io(&partial, e))?;
    let meta_path = dir.join(META_FILE);
    fs::write(&meta_path, json + "\n").map_err(|e| ModelError::io(&meta_path, e))?;
    fs::rename(&partial, &weights_path).map_err(|e| ModelError::io(&weights_path, e))?;
    Ok(weights_path)
}

/// Refuses a `dir` that already holds a backbone, so that nothing trained is overwritten.
pub fn refuse_existing(dir: &Path) -> Result<()> {
    if dir.join(WEIGHTS_FILE).exists() {
        return Err(ModelError::Config(format!(
            "{} already holds a backbone; remove it or choose another --out",
            dir.display()
        )));
    }
    Ok(())
}

/// Reads `dir/backbone.json`.
pub fn read_meta(dir: &Path) -> Result<BackboneMeta> {
    let path = dir.join(META_FILE);
    let text = fs::read_to_string(&path).map_err(|e| ModelError::io(&path, e))?;
    let meta: BackboneMeta = serde_json::from_str(&text)
        .map_err(|e| ModelError::checkpoint(&path, format!("not a backbone description: {e}")))?;
    if meta.format != BACKBONE_FORMAT {
        return Err(ModelError::checkpoint(
            &path,
            format!("format {:?}, expected {BACKBONE_FORMAT:?}", meta.format),
        ));
    }
    Ok(meta)
}

/// The backbone at `dir`, on `device`.
pub fn load(dir: &Path, device: &Device) -> Result<(Encoder, BackboneMeta)> {
    let meta = read_meta(dir)?;
    let path = dir.join(WEIGHTS_FILE);
    let bytes = fs::read(&path).map_err(|e| ModelError::io(&path, e))?;
    let mut encoder = meta.encoder_config()?.init(device);
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = encoder
        .load_from(&mut store)
        .map_err(|e| ModelError::checkpoint(&path, format!("cannot load weights: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(ModelError::checkpoint(
            &path,
            format!(
                "weights do not fit {META_FILE}'s backbone: missing {:?}, errors {:?}",
                result.missing, result.errors
            ),
        ));
    }
    Ok((encoder, meta))
}

/// Puts the backbone at `dir` into a fresh `model` of `network`, refusing one whose shape,
/// modality or image size is not the network's.
pub fn install(
    model: &mut NeoNav,
    network: &NetworkConfig,
    dir: &Path,
    device: &Device,
) -> Result<()> {
    let Some(wanted) = network.backbone() else {
        return Err(ModelError::Config(
            "the network has no backbone to load weights into".into(),
        ));
    };
    let (encoder, meta) = load(dir, device)?;
    let mismatch = if meta.backbone != wanted {
        Some(format!(
            "backbone {:?}, the recipe's {:?}",
            meta.backbone, wanted
        ))
    } else if meta.modality != network.modality {
        Some(format!(
            "modality {:?}, the recipe's {:?}",
            meta.modality, network.modality
        ))
    } else if meta.image_size != network.image_size {
        Some(format!(
            "image_size {}, the recipe's {}",
            meta.image_size, network.image_size
        ))
    } else {
        None
    };
    if let Some(what) = mismatch {
        return Err(ModelError::Config(format!(
            "{} holds {what}",
            dir.join(META_FILE).display()
        )));
    }
    model.phi.backbone = vec![encoder];
    tracing::info!(backbone = %dir.display(), "frozen backbone loaded");
    Ok(())
}
