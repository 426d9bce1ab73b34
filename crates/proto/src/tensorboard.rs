//! TensorBoard event files, so that a run can be watched with `tensorboard --logdir RUN`
//! like the navigation trainers people know. The format is small and stable: a file of
//! TFRecords (a little-endian u64 length, its masked CRC-32C, the bytes, their masked
//! CRC-32C), each an `Event` protobuf; the first names the file version, the others carry
//! scalar summaries. The three messages are declared here with prost's derive (the fields
//! TensorBoard reads, with TensorFlow's tag numbers), which keeps TensorFlow's .proto files
//! and a crate pulling in a protobuf runtime of its own out of the build, and the CRC is the
//! one shards are checked with.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use prost::Message;

/// `tensorflow.Event`: the fields of its `what` oneof as optional fields, which encode
/// the same when one is set.
#[derive(Clone, PartialEq, Message)]
pub struct Event {
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    #[prost(int64, tag = "2")]
    pub step: i64,
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a `simple_value`: a scalar, as TensorBoard's scalar
/// dashboard reads it.
#[derive(Clone, PartialEq, Message)]
pub struct SummaryValue {
    #[prost(string, tag = "1")]
    pub tag: String,
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// TFRecord's CRC: CRC-32C rotated and offset, so that a CRC of data holding CRCs is not
/// degenerate.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crate::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// How long written scalars may wait in the buffer: TensorBoard shows them this late at
/// most.
const FLUSH_EVERY: Duration = Duration::from_secs(5);

/// An event file being written in one directory.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
    flushed: Instant,
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl EventWriter {
    /// A new event file in `dir` (created), named as TensorBoard's writers name theirs
    /// (`events.out.tfevents.SECONDS.HOST.PID…`), so that runs restarted in the same
    /// directory add files rather than overwrite one.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .ok()
            .filter(|h| !h.is_empty() && !h.contains('/'))
            .unwrap_or_else(|| "localhost".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}.{}",
            now_s() as u64,
            std::process::id(),
            crate::unique_u64() % 1_000_000
        ));
        let out = BufWriter::new(File::create_new(&path)?);
        let mut writer = Self {
            out,
            path,
            flushed: Instant::now(),
        };
        writer.write(&Event {
            wall_time: now_s(),
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        writer.flush()?;
        Ok(writer)
    }

    /// `create` for a service that goes on without its event file: `None`, with a warning
    /// naming the directory, where it cannot be made.
    pub fn create_or_warn(dir: &Path) -> Option<Self> {
        Self::create(dir)
            .inspect_err(|e| tracing::warn!(error = %e, dir = %dir.display(), "cannot write TensorBoard events; going on without them"))
            .ok()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: &Event) -> std::io::Result<()> {
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(&data)?;
        self.out.write_all(&masked_crc(&data).to_le_bytes())
    }

    /// One event at `step` with a scalar per (tag, value); flushed when the last flush is
    /// `FLUSH_EVERY` old. Values that are not finite are left out (TensorBoard draws them
    /// as gaps anyway, and a NaN would hide the rest of a curve's range).
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let value = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| SummaryValue {
                tag: (*tag).to_string(),
                simple_value: Some(*v as f32),
            })
            .collect();
        self.write(&Event {
            wall_time: now_s(),
            step: step as i64,
            file_version: None,
            summary: Some(Summary { value }),
        })?;
        if self.flushed.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.flushed = Instant::now();
        self.out.flush()
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// One scalar of an event file: its step, tag and value.
#[derive(Debug, Clone, PartialEq)]
pub struct Scalar {
    pub step: i64,
    pub tag: String,
    pub value: f32,
}

/// Every scalar of an event file, each record's CRCs checked; an error names the record
/// that fails. (TensorBoard reads these files itself; this is for `neonav` and its tests.)
pub fn read_scalars(path: &Path) -> std::result::Result<Vec<Scalar>, String> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut scalars = Vec::new();
    let mut rest = &bytes[..];
    let mut record = 0;
    while !rest.is_empty() {
        let bad = |what: &str| format!("{}: record {record}: {what}", path.display());
        if rest.len() < 12 {
            return Err(bad("cut short"));
        }
        let (len_bytes, tail) = rest.split_at(8);
        let len = u64::from_le_bytes(len_bytes.try_into().map_err(|_| bad("length"))?) as usize;
        if u32::from_le_bytes(tail[..4].try_into().map_err(|_| bad("length CRC"))?)
            != masked_crc(len_bytes)
        {
            return Err(bad("its length does not match its CRC"));
        }
        let tail = &tail[4..];
        if tail.len() < len.saturating_add(4) {
            return Err(bad("cut short"));
        }
        let (data, tail) = tail.split_at(len);
        if u32::from_le_bytes(tail[..4].try_into().map_err(|_| bad("data CRC"))?)
            != masked_crc(data)
        {
            return Err(bad("its data does not match its CRC"));
        }
        let event = Event::decode(data).map_err(|e| bad(&format!("not an Event: {e}")))?;
        for v in event.summary.into_iter().flat_map(|s| s.value) {
            if let Some(value) = v.simple_value {
                scalars.push(Scalar {
                    step: event.step,
                    tag: v.tag,
                    value,
                });
            }
        }
        rest = &tail[4..];
        record += 1;
    }
    Ok(scalars)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tfrecords() {
        // CRC-32C's check value, and TFRecord's mask of it worked out by hand:
        // ((0xE3069283 >> 15) | (0xE3069283 << 17)) + 0xa282ead8, modulo 2^32. The empty
        // string's CRC is 0, so its mask is the offset alone.
        assert_eq!(crate::crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xc78ab0e5);
        assert_eq!(masked_crc(b""), 0xa282_ead8);
    }

    #[test]
    fn scalars_written_read_back_and_damage_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = {
            let mut w = EventWriter::create(dir.path()).unwrap();
            w.scalars(1, &[("loss/total", 2.5), ("skipped", f64::NAN)])
                .unwrap();
            w.scalars(2, &[("loss/total", 1.5), ("samples_per_s", 300.0)])
                .unwrap();
            w.path().to_path_buf()
        };
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        let got = read_scalars(&path).unwrap();
        let want = [
            (1, "loss/total", 2.5),
            (2, "loss/total", 1.5),
            (2, "samples_per_s", 300.0),
        ];
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, (step, tag, value)) in got.iter().zip(want) {
            assert_eq!((g.step, g.tag.as_str(), g.value), (step, tag, value));
        }
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 6;
        bytes[last] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        let err = read_scalars(&path).unwrap_err();
        assert!(err.contains("record 2") && err.contains("CRC"), "{err}");
    }
}
