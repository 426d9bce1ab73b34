//! The replay across a clean stop. An ack promises that a shard is kept, so at SIGTERM the
//! learner writes what its replay holds, with the de-duplication table taken under the
//! same lock, to `replay.bin` beside its final checkpoint, and a learner starting from
//! that checkpoint reads it back: every shard acked and not yet retired (evicted for room)
//! is in the replay again, and the table that answers resends is the one that matches it.
//!
//! Each shard is stored as the wire message it arrived in (its payload's bytes exactly as
//! received, resealed with a CRC-32C), so restoring runs it through the same validation as
//! ingest: a damaged or foreign record is refused field by field, never trusted. Every
//! record has its own checksum as well, and a file cut short keeps the records before the
//! cut; whatever is lost is counted and logged.
//!
//! The file names the checkpoint and the run it belongs to. A learner resuming from any
//! other checkpoint (one written after it, or a SIGKILL's older one) leaves it alone, and
//! the trainer's next checkpoint deletes it: it is only ever consistent with the one.
//!
//! Layout: `NNVREPL1`, then a length-prefixed JSON header with its CRC-32C, then per shard
//! a little-endian u32 length, an encoded `neonav.v1.Shard`, and the CRC-32C of those bytes.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use bytes::Bytes;
use neonav_proto::v1::Shard;
use prost::Message;
use serde::{Deserialize, Serialize};

use crate::error::{LearnerError, Result};
use crate::replay::DedupTable;
use crate::validate::{Limits, ValidShard, validate};

/// The file's name in the checkpoints directory.
pub const FILE: &str = "replay.bin";
const MAGIC: &[u8; 8] = b"NNVREPL1";
/// A record longer than this is damage, not a shard (the learner refuses larger payloads).
const MAX_RECORD_BYTES: usize = neonav_proto::MAX_MESSAGE_BYTES;

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Header {
    /// The checkpoint it was written beside (`step-…`) and that checkpoint's run.
    checkpoint: String,
    run_id: String,
    shards: u64,
    /// The de-duplication table when the shards were taken.
    dedup: DedupTable,
}

/// What a save wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saved {
    pub shards: usize,
    pub bytes: u64,
    pub seconds: f64,
}

/// What a start found.
#[derive(Debug)]
pub enum Restore {
    /// No saved replay.
    Missing,
    /// A saved replay of another checkpoint or run: left alone.
    Other { checkpoint: String, run_id: String },
    /// The replay of the checkpoint resumed from: its table and the shards that passed
    /// validation; `lost` counts the records refused, damaged or missing.
    Found {
        dedup: DedupTable,
        shards: Vec<ValidShard>,
        lost: u64,
        seconds: f64,
    },
}

pub fn path(checkpoints: &Path) -> PathBuf {
    checkpoints.join(FILE)
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LearnerError + '_ {
    move |source| LearnerError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `shards` and `dedup` (taken together) as the replay of `checkpoint`, replacing
/// any saved before: to a temporary file, synced, then renamed over `replay.bin`.
pub fn save(
    checkpoints: &Path,
    checkpoint: &str,
    run_id: &str,
    dedup: DedupTable,
    shards: &[Arc<ValidShard>],
) -> Result<Saved> {
    let started = Instant::now();
    let target = path(checkpoints);
    let tmp = checkpoints.join(format!(".{FILE}.tmp"));
    let header = Header {
        checkpoint: checkpoint.into(),
        run_id: run_id.into(),
        shards: shards.len() as u64,
        dedup,
    };
    let header = serde_json::to_vec(&header)
        .map_err(|e| LearnerError::Config(format!("cannot encode the replay's header: {e}")))?;
    let file = File::create(&tmp).map_err(io(&tmp))?;
    let mut out = BufWriter::with_capacity(1 << 20, file);
    let mut written = 0u64;
    let mut put = |out: &mut BufWriter<File>, bytes: &[u8]| -> Result<()> {
        let len = u32::try_from(bytes.len())
            .map_err(|_| LearnerError::Config("a replay record over 4 GiB".into()))?;
        out.write_all(&len.to_le_bytes()).map_err(io(&tmp))?;
        out.write_all(bytes).map_err(io(&tmp))?;
        out.write_all(&neonav_proto::crc32c(bytes).to_le_bytes())
            .map_err(io(&tmp))?;
        written += bytes.len() as u64 + 8;
        Ok(())
    };
    out.write_all(MAGIC).map_err(io(&tmp))?;
    put(&mut out, &header)?;
    let mut record = Vec::new();
    for shard in shards {
        record.clear();
        // The payload as received, resealed as a worker would have sent it.
        neonav_proto::seal(
            &shard.worker_id,
            shard.incarnation,
            shard.sequence,
            shard.payload.clone(),
        )
        .encode(&mut record)
        .map_err(|e| LearnerError::Config(format!("cannot encode a replay record: {e}")))?;
        put(&mut out, &record)?;
    }
    let file = out.into_inner().map_err(|e| LearnerError::Io {
        path: tmp.clone(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(io(&tmp))?;
    drop(file);
    std::fs::rename(&tmp, &target).map_err(io(&target))?;
    // The rename itself survives a power cut only once the directory is synced.
    if let Ok(dir) = File::open(checkpoints) {
        let _ = dir.sync_all();
    }
    Ok(Saved {
        shards: shards.len(),
        bytes: written + MAGIC.len() as u64,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Deletes a saved replay: a checkpoint newer than the one it belongs to was written.
pub fn remove(checkpoints: &Path) -> Result<()> {
    let target = path(checkpoints);
    match std::fs::remove_file(&target) {
        Ok(()) => {
            tracing::info!(file = %target.display(), "the saved replay belonged to an older checkpoint; removed");
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(LearnerError::Io {
            path: target,
            source,
        }),
    }
}

/// One record: `None` at a clean end of file, an error for a damaged or cut record.
fn next_record(input: &mut impl Read) -> std::result::Result<Option<Vec<u8>>, String> {
    let mut len = [0u8; 4];
    match input.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.to_string()),
    }
    let len = u32::from_le_bytes(len) as usize;
    if len > MAX_RECORD_BYTES {
        return Err(format!("a record claims {len} bytes"));
    }
    let mut record = vec![0u8; len];
    let mut crc = [0u8; 4];
    input
        .read_exact(&mut record)
        .and_then(|()| input.read_exact(&mut crc))
        .map_err(|e| format!("cut short ({e})"))?;
    if neonav_proto::crc32c(&record) != u32::from_le_bytes(crc) {
        return Err("a record does not match its checksum".into());
    }
    Ok(Some(record))
}

/// The replay saved beside `checkpoint` of run `run_id`, each shard validated against
/// `limits` as ingest would. A file that is not a saved replay at all is an error (it is
/// not this learner's to ignore); damage inside one loses the records it reaches.
pub fn load(
    checkpoints: &Path,
    checkpoint: &str,
    run_id: &str,
    limits: &Limits,
) -> Result<Restore> {
    let started = Instant::now();
    let target = path(checkpoints);
    let file = match File::open(&target) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Restore::Missing),
        Err(source) => {
            return Err(LearnerError::Io {
                path: target,
                source,
            });
        }
    };
    let mut input = BufReader::with_capacity(1 << 20, file);
    let unreadable = |why: String| {
        LearnerError::Config(format!(
            "{}: not a readable saved replay ({why}); move it away to start without it",
            target.display()
        ))
    };
    let mut magic = [0u8; 8];
    input
        .read_exact(&mut magic)
        .map_err(|e| unreadable(e.to_string()))?;
    if &magic != MAGIC {
        return Err(unreadable("it does not begin with NNVREPL1".into()));
    }
    let header = next_record(&mut input)
        .map_err(unreadable)?
        .ok_or_else(|| unreadable("it has no header".into()))?;
    let header: Header =
        serde_json::from_slice(&header).map_err(|e| unreadable(format!("its header: {e}")))?;
    if header.checkpoint != checkpoint || header.run_id != run_id {
        return Ok(Restore::Other {
            checkpoint: header.checkpoint,
            run_id: header.run_id,
        });
    }
    let mut shards = Vec::with_capacity(header.shards.min(1 << 20) as usize);
    let mut read = 0u64;
    while read < header.shards {
        let record = match next_record(&mut input) {
            Ok(Some(record)) => record,
            Ok(None) => break,
            Err(why) => {
                tracing::warn!(file = %target.display(), record = read, %why, "the saved replay is damaged; the records from here on are lost");
                break;
            }
        };
        read += 1;
        // Each record owns its buffer, so that the shards it holds free it when they leave.
        let shard = Shard::decode(Bytes::from(record))
            .map_err(|e| e.to_string())
            .and_then(|s| validate(&s, limits).map_err(|r| r.to_string()));
        match shard {
            Ok(shard) => shards.push(shard),
            Err(why) => {
                tracing::warn!(file = %target.display(), record = read - 1, %why, "a saved shard was refused");
            }
        }
    }
    Ok(Restore::Found {
        dedup: header.dedup,
        lost: header.shards - shards.len() as u64,
        shards,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::SeenSequences;
    use neonav_env::scene::Modality;
    use neonav_proto::v1::{Observation, ShardData, ShardStep};

    fn limits() -> Limits {
        Limits {
            image_size: 2,
            modality: Modality::Depth,
            max_payload_bytes: 1 << 20,
            max_steps: 16,
            max_observations: 81,
            memory_width: 0,
        }
    }

    /// A valid shard from worker `w`, as ingest would have made it.
    fn shard(sequence: u64, depth: u16) -> ValidShard {
        let data = ShardData {
            policy_version: sequence,
            scene: "s".into(),
            height: 2,
            width: 2,
            max_depth_m: 10.0,
            observations: vec![Observation {
                depth_mm: [depth; 4]
                    .iter()
                    .flat_map(|d| d.to_le_bytes())
                    .collect::<Vec<u8>>()
                    .into(),
                rgb: Bytes::new(),
            }],
            steps: vec![ShardStep {
                panorama: vec![0; 4],
                label: 0,
                distance: 2,
                executed: 0,
                progress: 1,
                ..Default::default()
            }],
        };
        let wire = neonav_proto::seal("w", 7, sequence, data.encode_to_vec().into());
        validate(&wire, &limits()).unwrap()
    }

    fn table() -> DedupTable {
        let mut seen = SeenSequences {
            highest: 3,
            last_seen_s: 5,
            ..Default::default()
        };
        seen.recent.extend([1, 2, 3]);
        DedupTable::from([("w#7".to_string(), seen)])
    }

    fn saved(dir: &Path) -> Vec<Arc<ValidShard>> {
        let shards: Vec<_> = (1..=3)
            .map(|s| Arc::new(shard(s, 100 * s as u16)))
            .collect();
        let done = save(dir, "step-0000000004", "run", table(), &shards).unwrap();
        assert_eq!(done.shards, 3);
        assert_eq!(
            done.bytes,
            std::fs::metadata(path(dir)).unwrap().len(),
            "it says what it wrote"
        );
        shards
    }

    #[test]
    fn a_saved_replay_comes_back_with_its_table_for_its_own_checkpoint_only() {
        let dir = tempfile::tempdir().unwrap();
        let shards = saved(dir.path());
        match load(dir.path(), "step-0000000004", "run", &limits()).unwrap() {
            Restore::Found {
                dedup,
                shards: back,
                lost,
                ..
            } => {
                assert_eq!(dedup, table());
                assert_eq!(lost, 0);
                let want: Vec<ValidShard> = shards.iter().map(|s| ValidShard::clone(s)).collect();
                assert_eq!(back, want);
            }
            other => panic!("{other:?}"),
        }
        for (checkpoint, run) in [("step-0000000008", "run"), ("step-0000000004", "another")] {
            assert!(matches!(
                load(dir.path(), checkpoint, run, &limits()).unwrap(),
                Restore::Other { .. }
            ));
        }
        remove(dir.path()).unwrap();
        assert!(matches!(
            load(dir.path(), "step-0000000004", "run", &limits()).unwrap(),
            Restore::Missing
        ));
        remove(dir.path()).unwrap();
    }

    #[test]
    fn damage_loses_the_records_it_reaches_and_a_foreign_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        saved(dir.path());
        let bytes = std::fs::read(path(dir.path())).unwrap();
        let found = |bytes: &[u8]| {
            std::fs::write(path(dir.path()), bytes).unwrap();
            match load(dir.path(), "step-0000000004", "run", &limits()).unwrap() {
                Restore::Found { shards, lost, .. } => {
                    (shards.iter().map(|s| s.sequence).collect::<Vec<_>>(), lost)
                }
                other => panic!("{other:?}"),
            }
        };
        // Cut inside the last record: the first two stay.
        assert_eq!(found(&bytes[..bytes.len() - 10]), (vec![1, 2], 1));
        // A flipped byte inside the second record: its checksum catches it, and the
        // records after it are not trusted to be framed right either. The three records
        // are of one size, after the magic and the framed header.
        let header_len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
        let first = 8 + 8 + header_len;
        let record = (bytes.len() - first) / 3;
        let mut flipped = bytes.clone();
        flipped[first + record + 10] ^= 0x40;
        assert_eq!(found(&flipped), (vec![1], 2));
        // Not a saved replay at all: an error that names the file.
        std::fs::write(path(dir.path()), b"something else entirely").unwrap();
        let err = load(dir.path(), "step-0000000004", "run", &limits()).unwrap_err();
        assert!(err.to_string().contains(FILE), "{err}");
    }

    #[test]
    fn a_saved_shard_that_no_longer_fits_the_network_is_refused_not_trusted() {
        let dir = tempfile::tempdir().unwrap();
        saved(dir.path());
        let wider = Limits {
            image_size: 4,
            ..limits()
        };
        match load(dir.path(), "step-0000000004", "run", &wider).unwrap() {
            Restore::Found { shards, lost, .. } => {
                assert!(shards.is_empty());
                assert_eq!(lost, 3);
            }
            other => panic!("{other:?}"),
        }
    }
}
