//! Checkpoints: `weights.safetensors` (burn-store), `optimizer.bpk` (burn's optimiser
//! record) and `meta.json` (step, configs, variant, preset, sha256 and size of each file).
//!
//! A checkpoint is written into a hidden temporary directory, every file fsynced, then the
//! directory is renamed into place, so a crash leaves either the whole checkpoint or none.
//! Loading verifies sizes and hashes before anything is parsed, and names the file at fault.
//!
//! An exported checkpoint (`export_weights`) lists only its weights: what evaluation, a
//! policy and a fine-tuning run need, at a third of the size. It cannot be resumed (there
//! is no optimiser state to continue); a new run starts from it instead (`init_from`).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{LossConfig, NetworkConfig};
use crate::error::{ModelError, Result};
use crate::network::NeoNav;
use crate::training::trainer::{OptimConfig, Trainer, rmsprop};

pub const META: &str = "meta.json";
pub const WEIGHTS: &str = "weights.safetensors";
pub const OPTIMIZER: &str = "optimizer.bpk";
pub const CHECKPOINT_FORMAT: &str = "neonav-checkpoint";
/// Key under which a learner's checkpoints keep its table of the worker sequences it has
/// received, to recognise resends when it resumes: state of the run, not of the model, so
/// an export leaves it out.
pub const INGEST_DEDUP_KEY: &str = "ingest_dedup";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileDigest {
    pub sha256: String,
    pub bytes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    pub step: u64,
    pub preset: String,
    pub variant: String,
    pub network: NetworkConfig,
    pub loss: LossConfig,
    pub optim: OptimConfig,
    /// File name → digest.
    pub files: std::collections::BTreeMap<String, FileDigest>,
    /// Anything the trainer wants to keep (data seed, samples seen, …).
    pub extra: serde_json::Value,
    /// The target checker's probability above which this model's agent stops, from its
    /// recipe or recorded at export (absent: `DEFAULT_STOP_THRESHOLD`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_threshold: Option<f32>,
    /// The logit a move loses per earlier time the agent took it from the same panorama
    /// (see `Agent`), from its recipe or recorded at export (absent: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub revisit_penalty: Option<f32>,
    /// Whether the agent takes the most likely move instead of sampling, from its recipe or
    /// recorded at export (absent: it samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub greedy: Option<bool>,
}

impl CheckpointMeta {
    /// How the model acts unless told otherwise, as recorded.
    pub fn recorded_acting(&self) -> ActingRecord {
        ActingRecord {
            stop_threshold: self.stop_threshold,
            revisit_penalty: self.revisit_penalty,
            greedy: self.greedy,
        }
    }
}

/// What a checkpoint records of how its model acts (from its recipe, or set at export),
/// each absent where the default holds: stop at `DEFAULT_STOP_THRESHOLD`, no revisit
/// penalty, sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActingRecord {
    pub stop_threshold: Option<f32>,
    pub revisit_penalty: Option<f32>,
    pub greedy: Option<bool>,
}

impl ActingRecord {
    /// The acting this record makes, defaults filled in, sampling with `seed`.
    pub fn acting(&self, seed: u64) -> crate::acting::evaluate::Acting {
        use crate::acting::agent::{DEFAULT_REVISIT_PENALTY, DEFAULT_STOP_THRESHOLD};
        crate::acting::evaluate::Acting::new(seed, self.greedy.unwrap_or(false))
            .with_stop_threshold(self.stop_threshold.unwrap_or(DEFAULT_STOP_THRESHOLD))
            .with_revisit_penalty(self.revisit_penalty.unwrap_or(DEFAULT_REVISIT_PENALTY))
    }

    /// Each setting that is there is one an agent takes.
    pub fn check(&self) -> Result<()> {
        if let Some(threshold) = self.stop_threshold {
            crate::acting::agent::check_stop_threshold(threshold)?;
        }
        if let Some(penalty) = self.revisit_penalty {
            crate::acting::agent::check_revisit_penalty(penalty)?;
        }
        Ok(())
    }

    /// This record with `other`'s settings where `other` has them.
    pub fn overridden_by(self, other: ActingRecord) -> ActingRecord {
        ActingRecord {
            stop_threshold: other.stop_threshold.or(self.stop_threshold),
            revisit_penalty: other.revisit_penalty.or(self.revisit_penalty),
            greedy: other.greedy.or(self.greedy),
        }
    }
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Checkpoint directory name for a step; sorts by step.
pub fn dir_name(step: u64) -> String {
    format!("step-{step:010}")
}

/// The step of a checkpoint id (`step-` and ten digits), or `None` for anything else, so
/// an id from a client can never name a path outside the checkpoint directory.
pub fn parse_dir_name(id: &str) -> Option<u64> {
    let digits = id.strip_prefix("step-")?;
    if digits.len() != 10 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = fs::File::create(path).map_err(|e| ModelError::io(path, e))?;
    f.write_all(bytes).map_err(|e| ModelError::io(path, e))?;
    f.sync_all().map_err(|e| ModelError::io(path, e))
}

pub fn weights_bytes(model: &NeoNav, path: &Path) -> Result<Vec<u8>> {
    let mut store = SafetensorsStore::from_bytes(None);
    model
        .save_into(&mut store)
        .map_err(|e| ModelError::checkpoint(path, format!("serialising weights: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| ModelError::checkpoint(path, format!("serialising weights: {e}")))
}

/// Writes a checkpoint of `trainer` under `root` and returns its directory.
pub fn save(
    root: &Path,
    trainer: &Trainer,
    preset: &str,
    extra: serde_json::Value,
) -> Result<PathBuf> {
    let final_dir = root.join(dir_name(trainer.step));
    let weights = weights_bytes(&trainer.model, &final_dir)?;
    let optimizer = trainer.optim.into_bytes().map_err(|e| {
        ModelError::checkpoint(&final_dir, format!("serialising optimiser state: {e:?}"))
    })?;
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT.into(),
        step: trainer.step,
        preset: preset.into(),
        variant: trainer.network.variant.name().into(),
        network: trainer.network.clone(),
        loss: trainer.loss.clone(),
        optim: trainer.optim_config,
        files: Default::default(),
        extra,
        stop_threshold: trainer.acting.stop_threshold,
        revisit_penalty: trainer.acting.revisit_penalty,
        greedy: trainer.acting.greedy,
    };
    write_atomically(
        &final_dir,
        &[(WEIGHTS, &weights[..]), (OPTIMIZER, &optimizer[..])],
        meta,
    )?;
    Ok(final_dir)
}

/// Writes `files` and `meta.json` (`meta` with the files' digests) into a hidden temporary
/// sibling of `dir`, every file and the directory fsynced, then renames it to `dir`,
/// replacing a checkpoint of that name, and syncs the parent so that the rename lasts.
pub(crate) fn write_atomically(
    dir: &Path,
    files: &[(&str, &[u8])],
    mut meta: CheckpointMeta,
) -> Result<()> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = dir
        .file_name()
        .ok_or_else(|| ModelError::Config(format!("{} names no directory", dir.display())))?;
    fs::create_dir_all(&parent).map_err(|e| ModelError::io(&parent, e))?;
    let tmp = parent.join(format!(".{}.tmp", name.to_string_lossy()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| ModelError::io(&tmp, e))?;
    }
    fs::create_dir_all(&tmp).map_err(|e| ModelError::io(&tmp, e))?;
    meta.files.clear();
    for (file, bytes) in files {
        write_synced(&tmp.join(file), bytes)?;
        meta.files.insert(
            file.to_string(),
            FileDigest {
                sha256: sha256_hex(bytes),
                bytes: bytes.len() as u64,
            },
        );
    }
    let json = serde_json::to_vec_pretty(&meta)
        .map_err(|e| ModelError::checkpoint(&tmp, e.to_string()))?;
    write_synced(&tmp.join(META), &json)?;
    sync_dir(&tmp)?;
    // A checkpoint being replaced moves aside first, so that a crash at any point leaves
    // either the old or the new one whole (the old one under its aside name at worst,
    // which `prune` clears), never neither.
    let aside = parent.join(format!(".{}.old", name.to_string_lossy()));
    if dir.exists() {
        if aside.exists() {
            fs::remove_dir_all(&aside).map_err(|e| ModelError::io(&aside, e))?;
        }
        fs::rename(dir, &aside).map_err(|e| ModelError::io(dir, e))?;
    }
    fs::rename(&tmp, dir).map_err(|e| ModelError::io(dir, e))?;
    // Make the renames themselves durable.
    sync_dir(&parent)?;
    if aside.exists() {
        fs::remove_dir_all(&aside).map_err(|e| ModelError::io(&aside, e))?;
    }
    Ok(())
}

/// fsync of a directory, so that the entries written or renamed in it survive a crash.
fn sync_dir(dir: &Path) -> Result<()> {
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| ModelError::io(dir, e))
}

/// Temporary and set-aside directories that a crash in `write_atomically` left in `root`.
fn leftovers(root: &Path) -> Result<Vec<PathBuf>> {
    let entries = match fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(ModelError::io(root, e)),
    };
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| ModelError::io(root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        // `.download`: an evaluator's copy cut off half-way.
        let left = name.starts_with(".step-")
            && [".tmp", ".old", ".download"]
                .iter()
                .any(|s| name.ends_with(s));
        if left && entry.path().is_dir() {
            found.push(entry.path());
        }
    }
    Ok(found)
}

/// Loss options added after a checkpoint was written take their defaults, so older
/// checkpoints keep loading (burn's `Config` derive has no serde defaults of its own).
fn fill_loss_defaults(meta: &mut serde_json::Value) {
    let Some(loss) = meta.get_mut("loss").and_then(|l| l.as_object_mut()) else {
        return;
    };
    if let Ok(serde_json::Value::Object(defaults)) = serde_json::to_value(LossConfig::new()) {
        for (key, value) in defaults {
            loss.entry(key).or_insert(value);
        }
    }
}

/// Reads and parses `meta.json` (without checking the other files); also returns its bytes.
pub fn read_meta(dir: &Path) -> Result<(CheckpointMeta, Vec<u8>)> {
    let meta_path = dir.join(META);
    let bytes = fs::read(&meta_path).map_err(|e| ModelError::io(&meta_path, e))?;
    let mut value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| ModelError::checkpoint(&meta_path, format!("invalid meta.json: {e}")))?;
    fill_loss_defaults(&mut value);
    let meta: CheckpointMeta = serde_json::from_value(value)
        .map_err(|e| ModelError::checkpoint(&meta_path, format!("invalid meta.json: {e}")))?;
    Ok((meta, bytes))
}

/// A checkpoint read whole and checked: its meta, `meta.json` as stored, and every file
/// it lists, by name. Loading and serving use these bytes, so no file is read twice.
#[derive(Debug, Clone)]
pub struct VerifiedCheckpoint {
    pub meta: CheckpointMeta,
    pub meta_json: Vec<u8>,
    pub files: std::collections::BTreeMap<String, Vec<u8>>,
}

/// Reads `meta.json` and checks every listed file's size and sha256.
pub fn verify(dir: &Path) -> Result<CheckpointMeta> {
    Ok(read_verified(dir)?.meta)
}

/// Reads a checkpoint and checks every listed file's size and sha256 (see `verify`).
pub fn read_verified(dir: &Path) -> Result<VerifiedCheckpoint> {
    let meta_path = dir.join(META);
    let (meta, meta_json) = read_meta(dir)?;
    let mut files = std::collections::BTreeMap::new();
    if meta.format != CHECKPOINT_FORMAT {
        return Err(ModelError::checkpoint(
            &meta_path,
            format!(
                "format is {:?}, expected {CHECKPOINT_FORMAT:?}",
                meta.format
            ),
        ));
    }
    for required in [WEIGHTS] {
        if !meta.files.contains_key(required) {
            return Err(ModelError::checkpoint(
                &meta_path,
                format!("lists no {required}"),
            ));
        }
    }
    for (file, digest) in &meta.files {
        if file.contains('/') || file.contains("..") {
            return Err(ModelError::checkpoint(
                &meta_path,
                format!("file name {file:?} is not plain"),
            ));
        }
        let path = dir.join(file);
        let data = fs::read(&path).map_err(|e| ModelError::io(&path, e))?;
        if data.len() as u64 != digest.bytes {
            return Err(ModelError::checkpoint(
                &path,
                format!(
                    "is {} bytes, meta.json says {} (truncated?)",
                    data.len(),
                    digest.bytes
                ),
            ));
        }
        if sha256_hex(&data) != digest.sha256 {
            return Err(ModelError::checkpoint(
                &path,
                "sha256 does not match meta.json (the file was altered)",
            ));
        }
        files.insert(file.clone(), data);
    }
    Ok(VerifiedCheckpoint {
        meta,
        meta_json,
        files,
    })
}

/// The bytes of `name` in a verified checkpoint (verification requires it to be listed).
fn take_file(checkpoint: &mut VerifiedCheckpoint, dir: &Path, name: &str) -> Result<Vec<u8>> {
    checkpoint
        .files
        .remove(name)
        .ok_or_else(|| ModelError::checkpoint(dir.join(META), format!("lists no {name}")))
}

/// Loads the weights of a verified checkpoint into a fresh model on `device`.
pub fn load_model(dir: &Path, device: &Device) -> Result<(NeoNav, CheckpointMeta)> {
    let mut checkpoint = read_verified(dir)?;
    let model = model_of(&mut checkpoint, dir, device)?;
    Ok((model, checkpoint.meta))
}

/// The model of a verified checkpoint, from the weights it holds.
fn model_of(checkpoint: &mut VerifiedCheckpoint, dir: &Path, device: &Device) -> Result<NeoNav> {
    let weights = take_file(checkpoint, dir, WEIGHTS)?;
    model_from_weights(
        &checkpoint.meta.network,
        weights,
        device,
        &dir.join(WEIGHTS),
    )
}

/// A fresh `network` on `device` holding the safetensors `weights` (from a checkpoint file
/// or a policy snapshot; `origin` names it in errors).
pub fn model_from_weights(
    network: &NetworkConfig,
    weights: Vec<u8>,
    device: &Device,
    origin: &Path,
) -> Result<NeoNav> {
    let mut model = network.init(device)?;
    let mut store = SafetensorsStore::from_bytes(Some(weights));
    let result = model
        .load_from(&mut store)
        .map_err(|e| ModelError::checkpoint(origin, format!("cannot load weights: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(ModelError::checkpoint(
            origin,
            format!(
                "weights do not fit the configured network: missing {:?}, errors {:?}",
                result.missing, result.errors
            ),
        ));
    }
    Ok(model)
}

/// Restores a trainer (weights, optimiser state, step) from a checkpoint; `device` must
/// have autodiff enabled.
pub fn load_trainer(dir: &Path, device: &Device) -> Result<(Trainer, CheckpointMeta)> {
    let mut checkpoint = read_verified(dir)?;
    let model = model_of(&mut checkpoint, dir, device)?;
    let bytes = checkpoint.files.remove(OPTIMIZER).ok_or_else(|| {
        ModelError::checkpoint(
            dir.join(META),
            "holds weights only (an exported checkpoint), so it cannot be resumed; start a new run from it (--init-from)",
        )
    })?;
    let meta = checkpoint.meta;
    let path = dir.join(OPTIMIZER);
    let optim = rmsprop(&meta.optim)
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| {
            ModelError::checkpoint(&path, format!("cannot load optimiser state: {e:?}"))
        })?;
    let trainer = Trainer {
        model,
        optim,
        step: meta.step,
        network: meta.network.clone(),
        loss: meta.loss.clone(),
        optim_config: meta.optim,
        device: device.clone(),
        acting: meta.recorded_acting(),
    };
    Ok((trainer, meta))
}

/// Restores the trainer of checkpoint `dir` (whose verified `meta` the caller holds) when
/// it was trained with `network`; a run must not silently continue with another network.
pub fn resume_matching(
    dir: &Path,
    meta: &CheckpointMeta,
    network: &NetworkConfig,
    device: &Device,
) -> Result<Trainer> {
    if &meta.network != network {
        return Err(ModelError::Config(format!(
            "{} was trained with another network ({} / {}; {}); continue it with the same --preset, --variant, --modality, --latent-std, --center-input, --fusion and --memory",
            dir.display(),
            meta.preset,
            meta.variant,
            network_difference(&meta.network, network)
        )));
    }
    tracing::info!(checkpoint = %dir.display(), step = meta.step, "resuming");
    Ok(load_trainer(dir, device)?.0)
}

/// Writes the weights of the checkpoint at `src` (verified first) as a checkpoint of its
/// own at `out`, without optimiser state; `meta.json` keeps the step, the configs, the
/// stop threshold, revisit penalty and greedy choice (`acting` replaces them where set) and the source's `extra` (but a learner's resend table, `INGEST_DEDUP_KEY`), and records
/// where it came from (for an export of an export, where the first came from). Written as `save` writes (see `write_atomically`), so `out` is
/// either the whole export or absent. Refuses to replace an existing `out`.
pub fn export_weights(src: &Path, out: &Path, acting: ActingRecord) -> Result<PathBuf> {
    acting.check()?;
    let mut checkpoint = read_verified(src)?;
    if out.exists() {
        return Err(ModelError::Config(format!(
            "{} already exists; remove it or export elsewhere",
            out.display()
        )));
    }
    let weights = take_file(&mut checkpoint, src, WEIGHTS)?;
    let mut meta = checkpoint.meta;
    let recorded = meta.recorded_acting().overridden_by(acting);
    meta.stop_threshold = recorded.stop_threshold;
    meta.revisit_penalty = recorded.revisit_penalty;
    meta.greedy = recorded.greedy;
    // An export of an export keeps where the weights were trained.
    if let serde_json::Value::Object(extra) = &mut meta.extra {
        extra.remove(INGEST_DEDUP_KEY);
        extra.entry("exported_from").or_insert_with(
            || serde_json::json!({ "step": meta.step, "dir": src.display().to_string() }),
        );
    }
    write_atomically(out, &[(WEIGHTS, &weights[..])], meta)?;
    Ok(out.to_path_buf())
}

/// A fresh trainer (step 0, new optimiser state) whose model holds the weights of the
/// checkpoint at `dir`: fine-tuning. The checkpoint's network must be `network`, the run's
/// recipe; a difference is refused, naming the first setting that differs.
pub fn init_from(
    dir: &Path,
    network: &NetworkConfig,
    loss: LossConfig,
    optim: OptimConfig,
    device: &Device,
) -> Result<Trainer> {
    let mut checkpoint = read_verified(dir)?;
    // A run may add a value head to a network trained without one (imitation first, then
    // an actor-critic term): the head starts fresh, every other weight is the checkpoint's.
    let stored = &checkpoint.meta.network;
    let adds_value_head = !stored.has_value_head()
        && network.has_value_head()
        && stored.clone().with_value_head(network.value_head) == *network;
    if stored != network && !adds_value_head {
        return Err(ModelError::Config(format!(
            "{} holds another network than this run's: {}",
            dir.display(),
            network_difference(stored, network)
        )));
    }
    let mut model = model_of(&mut checkpoint, dir, device)?;
    let mut trainer = Trainer::new(network.clone(), loss, optim, device)?;
    if adds_value_head {
        model.value = trainer.model.value.take();
        tracing::info!("the value head starts fresh");
    }
    trainer.model = model;
    tracing::info!(checkpoint = %dir.display(), step = checkpoint.meta.step, "starting from its weights");
    Ok(trainer)
}

/// The first setting in which two network configs differ, as `field: checkpoint's vs run's`.
pub fn network_difference(stored: &NetworkConfig, run: &NetworkConfig) -> String {
    let (a, b) = (
        serde_json::to_value(stored).unwrap_or_default(),
        serde_json::to_value(run).unwrap_or_default(),
    );
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        for (key, value) in a {
            let other = b.get(key).unwrap_or(&serde_json::Value::Null);
            if value != other {
                return format!("{key}: {value} in the checkpoint, {other} in this run");
            }
        }
    }
    "the configs differ".into()
}

/// Checkpoint directories under `root`, oldest first.
pub fn list(root: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs = Vec::new();
    let entries = match fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(dirs),
        Err(e) => return Err(ModelError::io(root, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| ModelError::io(root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with("step-") && entry.path().is_dir() {
            dirs.push(entry.path());
        }
    }
    dirs.sort();
    Ok(dirs)
}

/// The newest checkpoint that verifies, skipping damaged ones (each reported in the log).
pub fn latest_valid(root: &Path) -> Result<Option<(PathBuf, CheckpointMeta)>> {
    for dir in list(root)?.into_iter().rev() {
        match verify(&dir) {
            Ok(meta) => return Ok(Some((dir, meta))),
            Err(e) => {
                tracing::warn!(checkpoint = %dir.display(), error = %e, "skipping a damaged checkpoint")
            }
        }
    }
    Ok(None)
}

/// Deletes all but the newest `keep` checkpoints, and what interrupted writes left behind.
/// The newest checkpoint that verifies is always kept, even when damaged ones are newer,
/// so pruning can never leave a run with nothing to resume from. For the run's one writer,
/// after it has written: a write in progress would lose its temporary directory.
pub fn prune(root: &Path, keep: usize) -> Result<()> {
    for left in leftovers(root)? {
        tracing::info!(path = %left.display(), "removing what an interrupted checkpoint write left");
        fs::remove_dir_all(&left).map_err(|e| ModelError::io(&left, e))?;
    }
    let dirs = list(root)?;
    if dirs.len() > keep {
        let newest_valid = latest_valid(root)?.map(|(dir, _)| dir);
        for d in &dirs[..dirs.len() - keep] {
            if Some(d) == newest_valid.as_ref() {
                continue;
            }
            match fs::remove_dir_all(d) {
                Ok(()) => {}
                // Gone already (another pruner, an operator): nothing to do.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(ModelError::io(d, e)),
            }
        }
    }
    Ok(())
}
