//! Copying a checkpoint from the learner: every file is checked against the SHA-256 the
//! learner announced, then the copy is verified as a checkpoint, and only then renamed into
//! place. The CLI's `checkpoint download` uses the same code.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use neonav_model::checkpoint;
use neonav_proto::v1::{CheckpointInfo, DownloadCheckpointRequest, checkpoint_chunk};
use sha2::{Digest, Sha256};

use crate::error::{EvaluatorError, Result};

/// The longest wait for the next chunk of a download once it has started.
const CHUNK_DEADLINE: std::time::Duration = std::time::Duration::from_secs(30);

fn fail(reason: impl Into<String>) -> EvaluatorError {
    EvaluatorError::Download(reason.into())
}

/// Downloads checkpoint `id` (or `latest`) from the learner at `learner` into
/// `out/<id>/`; returns that directory. A checkpoint already there that verifies is kept.
pub async fn download_checkpoint(
    learner: &neonav_proto::Remote,
    id: &str,
    out: &Path,
) -> Result<PathBuf> {
    if id != "latest" {
        let dest = out.join(id);
        if checkpoint::parse_dir_name(id).is_some() && checkpoint::verify(&dest).is_ok() {
            return Ok(dest);
        }
    }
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
    write_verified(out, &info.id, &files)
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

/// Writes the files into a temporary directory beside `out/<id>`, verifies the checkpoint
/// there and only then renames it into place, so that a failed download leaves nothing
/// that looks like a checkpoint.
fn write_verified(out: &Path, id: &str, files: &BTreeMap<String, Vec<u8>>) -> Result<PathBuf> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| EvaluatorError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let tmp = out.join(format!(".{}.download", id));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    for (name, data) in files {
        let path = tmp.join(name);
        std::fs::write(&path, data).map_err(io(&path))?;
    }
    if let Err(e) = checkpoint::verify(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(fail(format!("the copy does not verify: {e}")));
    }
    let dest = out.join(id);
    if dest.exists() {
        std::fs::remove_dir_all(&dest).map_err(io(&dest))?;
    }
    std::fs::rename(&tmp, &dest).map_err(io(&dest))?;
    Ok(dest)
}
