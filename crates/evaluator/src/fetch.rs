//! Copying a checkpoint from the learner: every file is checked against the SHA-256 the
//! learner announced, then the copy is verified as a checkpoint, and only then renamed into
//! place. The CLI's `checkpoint download` uses the same code.
//!
//! A checkpoint's name (`step-N`) says nothing about whose weights it holds: another
//! learner run writes the same names. What identifies one is the SHA-256 of its meta.json
//! (`CheckpointInfo.sha256`), which lists every other file's SHA-256. A copy is reused only
//! when its meta.json has the hash the learner announces, or the hash a job recorded when
//! it was accepted; jobs keep their copies under that hash (`copy_for_job`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use neonav_model::checkpoint;
use neonav_proto::v1::{
    CheckpointInfo, DownloadCheckpointRequest, ListCheckpointsRequest, checkpoint_chunk,
};
use sha2::{Digest, Sha256};

use crate::error::{EvaluatorError, Result};

/// The longest wait for the next chunk of a download once it has started.
const CHUNK_DEADLINE: std::time::Duration = std::time::Duration::from_secs(30);

fn fail(reason: impl Into<String>) -> EvaluatorError {
    EvaluatorError::Download(reason.into())
}

/// The learner's description of checkpoint `id` (`latest`: its newest). A learner without
/// it answers a permanent error naming the id.
pub async fn describe(learner: &neonav_proto::Remote, id: &str) -> Result<CheckpointInfo> {
    let mut client = learner
        .learner()
        .await
        .map_err(|e| EvaluatorError::Unreachable(e.to_string()))?;
    let list = neonav_proto::opened(client.list_checkpoints(ListCheckpointsRequest {}))
        .await
        .map_err(|e| EvaluatorError::Unreachable(format!("the checkpoint list: {e}")))?
        .map_err(|s| EvaluatorError::from_status(&s))?
        .into_inner()
        .checkpoints;
    let found = if id == "latest" {
        list.into_iter().last()
    } else {
        list.into_iter().find(|c| c.id == id)
    };
    found.ok_or_else(|| EvaluatorError::NoCheckpoint(id.to_string()))
}

/// The SHA-256 of the meta.json in `dir` when `dir` holds a checkpoint that verifies.
fn verified_hash(dir: &Path) -> Option<String> {
    let verified = checkpoint::read_verified(dir).ok()?;
    Some(checkpoint::sha256_hex(&verified.meta_json))
}

/// Downloads checkpoint `id` (or `latest`) from the learner at `learner` into
/// `out/<id>/`; returns that directory. A copy already there is kept only when it is the
/// checkpoint the learner has under that name now (the same meta.json hash).
pub async fn download_checkpoint(
    learner: &neonav_proto::Remote,
    id: &str,
    out: &Path,
) -> Result<PathBuf> {
    // Checked here, before the learner is asked, since the id becomes a path under `out`.
    if id != "latest" && checkpoint::parse_dir_name(id).is_none() {
        return Err(fail(format!(
            "id: {id:?} is an invalid argument: neither \"latest\" nor a checkpoint id like step-0000000100"
        )));
    }
    let info = describe(learner, id).await?;
    if checkpoint::parse_dir_name(&info.id).is_none() {
        return Err(fail(format!(
            "the learner named the checkpoint {:?}",
            info.id
        )));
    }
    let dest = out.join(&info.id);
    if !info.sha256.is_empty() && verified_hash(&dest).as_deref() == Some(info.sha256.as_str()) {
        return Ok(dest);
    }
    let expected = Some(info.sha256.as_str()).filter(|h| !h.is_empty());
    fetch(learner, &info.id, expected, out, &info.id).await
}

/// The copy of checkpoint `id` whose meta.json has SHA-256 `sha256` (what the job was
/// accepted for), in `copies/<sha256>/`: the one there if it verifies, else downloaded.
/// A learner whose `id` is now another checkpoint (replaced, or another run's) fails the
/// job, naming both hashes, rather than have it score other weights.
pub async fn copy_for_job(
    learner: &neonav_proto::Remote,
    id: &str,
    sha256: &str,
    copies: &Path,
) -> Result<PathBuf> {
    if sha256.len() != 64 || !sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(fail(format!("{sha256:?} is not a SHA-256 in hex")));
    }
    let dest = copies.join(sha256);
    if verified_hash(&dest).as_deref() == Some(sha256) {
        return Ok(dest);
    }
    fetch(learner, id, Some(sha256), copies, sha256).await
}

/// Downloads checkpoint `id` into `out/<name>/`, refusing it unless its meta.json has the
/// SHA-256 `expected` (when given).
async fn fetch(
    learner: &neonav_proto::Remote,
    id: &str,
    expected: Option<&str>,
    out: &Path,
    name: &str,
) -> Result<PathBuf> {
    let mut client = learner
        .learner()
        .await
        .map_err(|e| EvaluatorError::Unreachable(e.to_string()))?;
    let opening = client.download_checkpoint(DownloadCheckpointRequest { id: id.into() });
    let mut stream = neonav_proto::opened(opening)
        .await
        .map_err(|e| EvaluatorError::Unreachable(e.to_string()))?
        .map_err(|s| EvaluatorError::from_status(&s))?
        .into_inner();
    // Between chunks the link may die silently; keepalive ends the stream then, and this
    // deadline covers a learner that stalls.
    let mut next = async || {
        neonav_proto::next_within(&mut stream, CHUNK_DEADLINE)
            .await
            .map_err(|e| EvaluatorError::Unreachable(format!("the download stalled: {e}")))
    };
    let Some(first) = next().await? else {
        return Err(EvaluatorError::Unreachable(
            "the learner sent nothing".into(),
        ));
    };
    let first = first.map_err(|s| EvaluatorError::from_status(&s))?;
    let Some(checkpoint_chunk::Chunk::Info(info)) = first.chunk else {
        return Err(fail("the first chunk is not the checkpoint description"));
    };
    if checkpoint::parse_dir_name(&info.id).is_none() {
        return Err(fail(format!(
            "the learner named the checkpoint {:?}",
            info.id
        )));
    }
    let announced_meta = info
        .files
        .iter()
        .find(|f| f.name == checkpoint::META)
        .map(|f| f.sha256.clone())
        .unwrap_or_default();
    if let Some(expected) = expected
        && announced_meta != expected
    {
        return Err(EvaluatorError::Replaced {
            id: info.id.clone(),
            expected: expected.to_string(),
            found: announced_meta,
            run_id: info.run_id.clone(),
        });
    }
    let mut files = announced_files(&info)?;
    while let Some(chunk) = next().await? {
        let chunk = chunk.map_err(|s| EvaluatorError::from_status(&s))?;
        let Some(checkpoint_chunk::Chunk::File(part)) = chunk.chunk else {
            return Err(fail("a second checkpoint description"));
        };
        let Some(buf) = files.get_mut(&part.file) else {
            return Err(fail(format!(
                "a file that was not announced: {:?}",
                part.file
            )));
        };
        if part.offset != buf.len() as u64 {
            return Err(fail(format!(
                "{}: a chunk at offset {} after {} bytes",
                part.file,
                part.offset,
                buf.len()
            )));
        }
        buf.extend_from_slice(&part.data);
    }
    check_received(&info, &files)?;
    write_verified(out, name, &files)
}

/// An empty buffer for each file the description announces, under a plain file name.
fn announced_files(info: &CheckpointInfo) -> Result<BTreeMap<String, Vec<u8>>> {
    let mut files = BTreeMap::new();
    for f in &info.files {
        if f.name.is_empty()
            || f.name.contains('/')
            || f.name.contains('\\')
            || f.name.contains("..")
        {
            return Err(fail(format!("file name {:?} is not plain", f.name)));
        }
        files.insert(
            f.name.clone(),
            Vec::with_capacity(f.bytes.min(1 << 30) as usize),
        );
    }
    Ok(files)
}

/// Every announced file arrived whole, with the announced SHA-256.
fn check_received(info: &CheckpointInfo, files: &BTreeMap<String, Vec<u8>>) -> Result<()> {
    for f in &info.files {
        let data = &files[&f.name];
        if data.len() as u64 != f.bytes {
            return Err(fail(format!(
                "{}: received {} of {} bytes (truncated)",
                f.name,
                data.len(),
                f.bytes
            )));
        }
        let got: String = Sha256::digest(data)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if got != f.sha256 {
            return Err(fail(format!(
                "{}: sha256 {got} does not match the announced {}",
                f.name, f.sha256
            )));
        }
    }
    Ok(())
}

/// Writes the files into a temporary directory beside `out/<name>`, verifies the checkpoint
/// there and only then renames it into place, so that a failed download leaves nothing
/// that looks like a checkpoint.
fn write_verified(out: &Path, name: &str, files: &BTreeMap<String, Vec<u8>>) -> Result<PathBuf> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| EvaluatorError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    // A name of its own, so that two copies of one checkpoint made at once (a CLI beside a
    // service, two evaluators on one store) never write into each other's files.
    let tmp = out.join(format!(
        ".{name}.{:016x}.download",
        neonav_proto::unique_u64()
    ));
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    for (name, data) in files {
        let path = tmp.join(name);
        std::fs::write(&path, data).map_err(io(&path))?;
    }
    if let Err(e) = checkpoint::verify(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(fail(format!("the copy does not verify: {e}")));
    }
    let dest = out.join(name);
    if dest.exists() {
        // Made by another copy meanwhile: the same files if it verifies with the same
        // meta.json, else stale and replaced.
        let same = |dir: &Path| std::fs::read(dir.join(checkpoint::META)).ok();
        if checkpoint::verify(&dest).is_ok() && same(&dest) == same(&tmp) {
            std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
            return Ok(dest);
        }
        std::fs::remove_dir_all(&dest).map_err(io(&dest))?;
    }
    std::fs::rename(&tmp, &dest).map_err(io(&dest))?;
    Ok(dest)
}
