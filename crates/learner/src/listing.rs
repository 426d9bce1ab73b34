//! The checkpoint listing `ListCheckpoints` answers with, kept between calls.
//!
//! Evaluators in follow mode and people's commands ask for the list every few seconds;
//! parsing every checkpoint's meta.json each time grows with the checkpoints kept. A
//! checkpoint is written whole and renamed into place, and replaced only by another rename,
//! so its description changes only when its meta.json does: each entry is kept with the
//! identity of the file it was read from (inode, size, modification time) and read again
//! only when that changes.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use neonav_model::checkpoint::{self, CheckpointMeta};
use neonav_proto::v1::{CheckpointFile, CheckpointInfo};

use crate::error::{LearnerError, Result};

/// Key under which checkpoints keep the id of the learner run that wrote them.
pub const RUN_ID_KEY: &str = "run_id";

/// The run id a checkpoint's meta names (empty when it names none).
pub fn run_id_of(meta: &CheckpointMeta) -> String {
    meta.extra
        .get(RUN_ID_KEY)
        .and_then(|v| v.as_str())
        .unwrap_or_default()
        .to_string()
}

/// A new run's id: 16 hex digits no other run draws.
pub fn new_run_id() -> String {
    format!("{:016x}", neonav_proto::unique_u64())
}

/// The wire description of checkpoint `dir` from its meta and `meta.json` as stored.
pub fn checkpoint_info(dir: &Path, meta: &CheckpointMeta, meta_json: &[u8]) -> CheckpointInfo {
    let mut files: Vec<CheckpointFile> = meta
        .files
        .iter()
        .map(|(name, d)| CheckpointFile {
            name: name.clone(),
            bytes: d.bytes,
            sha256: d.sha256.clone(),
        })
        .collect();
    let sha256 = checkpoint::sha256_hex(meta_json);
    files.push(CheckpointFile {
        name: checkpoint::META.into(),
        bytes: meta_json.len() as u64,
        sha256: sha256.clone(),
    });
    CheckpointInfo {
        id: dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        step: meta.step,
        variant: meta.variant.clone(),
        preset: meta.preset.clone(),
        files,
        run_id: run_id_of(meta),
        sha256,
    }
}

/// What identifies the meta.json an entry was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Stamp {
    inode: u64,
    bytes: u64,
    modified_ns: i128,
}

fn stamp(meta_json: &Path) -> std::io::Result<Stamp> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(meta_json)?;
    Ok(Stamp {
        inode: m.ino(),
        bytes: m.len(),
        modified_ns: m.mtime() as i128 * 1_000_000_000 + m.mtime_nsec() as i128,
    })
}

pub struct CheckpointListing {
    root: PathBuf,
    entries: Mutex<HashMap<String, (Stamp, CheckpointInfo)>>,
    /// meta.json files parsed so far (for tests and logs: a warm listing parses none).
    parsed: AtomicU64,
}

impl CheckpointListing {
    pub fn new(root: PathBuf) -> Self {
        Self {
            root,
            entries: Mutex::new(HashMap::new()),
            parsed: AtomicU64::new(0),
        }
    }

    pub fn parsed(&self) -> u64 {
        self.parsed.load(Ordering::Relaxed)
    }

    /// The checkpoints, oldest first. One pruned between the directory listing and the
    /// read is skipped; one whose meta.json cannot be read or parsed is an error.
    pub fn list(&self) -> Result<Vec<CheckpointInfo>> {
        let dirs = checkpoint::list(&self.root)?;
        let mut listed = Vec::with_capacity(dirs.len());
        let mut fresh = HashMap::with_capacity(dirs.len());
        // Taken, not copied: a listing made meanwhile reads its meta files itself.
        let mut known = std::mem::take(
            &mut *self
                .entries
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner()),
        );
        for dir in dirs {
            let id = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let meta_path = dir.join(checkpoint::META);
            let current = match stamp(&meta_path) {
                Ok(s) => s,
                Err(_) if !dir.exists() => continue,
                Err(source) => {
                    return Err(LearnerError::Io {
                        path: meta_path,
                        source,
                    });
                }
            };
            let info = match known.remove(&id) {
                Some((seen, info)) if seen == current => info,
                _ => match checkpoint::read_meta(&dir) {
                    Ok((meta, json)) => {
                        self.parsed.fetch_add(1, Ordering::Relaxed);
                        checkpoint_info(&dir, &meta, &json)
                    }
                    Err(_) if !dir.exists() => continue,
                    Err(e) => return Err(e.into()),
                },
            };
            fresh.insert(id, (current, info.clone()));
            listed.push(info);
        }
        // Only what is listed now is kept, so pruned checkpoints leave the cache.
        *self
            .entries
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()) = fresh;
        Ok(listed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use neonav_model::config::{LossConfig, NetworkConfig};
    use neonav_model::training::trainer::{OptimConfig, Trainer};

    #[test]
    fn a_listing_reads_each_meta_once_until_it_changes() {
        let root = tempfile::tempdir().unwrap();
        let device = Device::flex().autodiff();
        let mut trainer = Trainer::new(
            NetworkConfig::preset("tiny").unwrap(),
            LossConfig::reference(),
            OptimConfig::default(),
            &device,
        )
        .unwrap();
        let mut save = |step: u64, run: &str| {
            trainer.step = step;
            checkpoint::save(
                root.path(),
                &trainer,
                "tiny",
                serde_json::json!({ RUN_ID_KEY: run }),
            )
            .unwrap()
        };
        save(1, "a");
        save(2, "a");
        let listing = CheckpointListing::new(root.path().to_path_buf());
        let first = listing.list().unwrap();
        assert_eq!(listing.parsed(), 2);
        assert_eq!(listing.list().unwrap(), first, "the same answer");
        assert_eq!(listing.parsed(), 2, "from the cache");
        assert!(
            first
                .iter()
                .all(|c| c.run_id == "a" && c.sha256.len() == 64)
        );
        let meta =
            std::fs::read(root.path().join("step-0000000002").join(checkpoint::META)).unwrap();
        assert_eq!(first[1].sha256, checkpoint::sha256_hex(&meta));

        save(3, "a");
        // Step 2 replaced by another run's checkpoint of that name.
        save(2, "b");
        let now = listing.list().unwrap();
        assert_eq!(listing.parsed(), 4, "the new and the replaced one are read");
        assert_eq!(now.len(), 3);
        assert_eq!(now[1].run_id, "b");
        assert_ne!(now[1].sha256, first[1].sha256);
        checkpoint::prune(root.path(), 1).unwrap();
        let ids: Vec<String> = listing.list().unwrap().into_iter().map(|c| c.id).collect();
        assert_eq!(ids, vec!["step-0000000003"]);
        assert_eq!(listing.parsed(), 4);
    }
}
