//! Every field of an incoming shard is checked before anything else sees it: a bad shard is
//! answered with INVALID_ARGUMENT naming the field (`payload.steps[3].label`), counted, and
//! dropped, and the stream that carried it keeps going.

use bytes::Bytes;
use neonav_env::scene::{Modality, Resolution, model_input_into};
use neonav_env::{Action, NUM_ACTIONS};
use neonav_model::training::batch::ImageSource;
use neonav_model::training::rollouts::Step;
use neonav_proto::v1::{Shard, ShardData};
use prost::Message;
use sha2::{Digest, Sha256};

/// What the learner accepts.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub image_size: u32,
    pub modality: Modality,
    pub max_payload_bytes: usize,
    pub max_steps: usize,
    pub max_observations: usize,
    /// The width of the network's recurrent state: what a step's `memory` must hold when
    /// it holds anything (0: the network has no memory, and steps carry none).
    pub memory_width: usize,
}

/// Why a shard was refused: the field's path and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    pub field: String,
    pub message: String,
}

impl Rejection {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// One observation as the shard carried it.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredObservation {
    /// Depth in millimetres, u16 little-endian: a slice of the shard's payload as it
    /// arrived, kept without a copy (the buffer tonic filled is the replay's storage; it
    /// may hold the start of the next message too, a read chunk that the replay's byte
    /// count leaves out).
    pub depth_le: Bytes,
    pub rgb: Option<Bytes>,
}

/// A shard that passed validation, ready for the replay. Its steps name observations by
/// index (`Step::panorama`, `target_view`, `next_view`), with `Step::scene` 0.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidShard {
    pub worker_id: String,
    pub incarnation: u64,
    pub sequence: u64,
    pub policy_version: u64,
    pub scene: String,
    pub resolution: Resolution,
    pub max_depth_m: f32,
    pub observations: Vec<StoredObservation>,
    pub steps: Vec<Step>,
    /// The payload as it arrived, which the observations are slices of (so keeping it
    /// costs no memory): what a saved replay writes back out (`saved_replay`).
    pub payload: Bytes,
    /// Memory the shard holds in the replay.
    pub bytes: usize,
}

impl ImageSource for ValidShard {
    fn name(&self) -> &str {
        &self.scene
    }
    fn resolution(&self) -> Resolution {
        self.resolution
    }
    fn model_input_into(&self, index: u32, modality: Modality, out: &mut Vec<f32>) -> Option<()> {
        let o = self.observations.get(index as usize)?;
        model_input_into(
            &depth_from_le_bytes(&o.depth_le),
            o.rgb.as_deref(),
            self.max_depth_m,
            modality,
            out,
        )
    }
}

/// Checks the envelope of a shard (worker id, sequence, size, checksum) before its payload
/// is decoded.
pub fn check_envelope(shard: &Shard, limits: &Limits) -> Result<(), Rejection> {
    neonav_proto::check_worker_id(&shard.worker_id)
        .map_err(|message| Rejection::new("worker_id", message))?;
    if shard.sequence == 0 {
        return Err(Rejection::new("sequence", "must be at least 1"));
    }
    if shard.payload.len() > limits.max_payload_bytes {
        return Err(Rejection::new(
            "payload",
            format!(
                "is {} bytes, over the limit of {}",
                shard.payload.len(),
                limits.max_payload_bytes
            ),
        ));
    }
    let corrupted = "does not match the payload (corrupted in transit?)";
    if let Some(crc) = shard.payload_crc32c {
        if neonav_proto::crc32c(&shard.payload) != crc {
            return Err(Rejection::new("payload_crc32c", corrupted));
        }
        return Ok(());
    }
    if shard.payload_sha256.is_empty() {
        return Err(Rejection::new(
            "payload_crc32c",
            "is missing, and so is payload_sha256: a shard carries one of them",
        ));
    }
    if shard.payload_sha256.len() != 32 {
        return Err(Rejection::new(
            "payload_sha256",
            format!("must be 32 bytes, got {}", shard.payload_sha256.len()),
        ));
    }
    if Sha256::digest(&shard.payload).as_slice() != &shard.payload_sha256[..] {
        return Err(Rejection::new("payload_sha256", corrupted));
    }
    Ok(())
}

fn action(field: String, id: u32, allow_stop: bool) -> Result<Action, Rejection> {
    match Action::from_id(id as usize) {
        Some(a) if allow_stop || a.is_move() => Ok(a),
        _ => Err(Rejection::new(
            field,
            format!(
                "{id} is not a valid action id (0..={})",
                if allow_stop { 6 } else { 5 }
            ),
        )),
    }
}

fn index(field: impl FnOnce() -> String, i: u32, len: usize) -> Result<u32, Rejection> {
    if (i as usize) < len {
        Ok(i)
    } else {
        Err(Rejection::new(
            field(),
            format!("{i} is out of range: the shard has {len} observations"),
        ))
    }
}

/// Decodes and checks the payload of a shard whose envelope passed `check_envelope`.
/// Little-endian u16 pixels from their bytes (an even count): one copy on little-endian
/// machines, where the wire's order is the memory's. Batches read images this way, a few
/// kilobytes each; the replay keeps the bytes as they came.
fn depth_from_le_bytes(bytes: &[u8]) -> Vec<u16> {
    let mut depth = vec![0u16; bytes.len() / 2];
    if cfg!(target_endian = "little") {
        bytemuck::cast_slice_mut::<u16, u8>(&mut depth).copy_from_slice(bytes);
    } else {
        for (d, c) in depth.iter_mut().zip(bytes.chunks_exact(2)) {
            *d = u16::from_le_bytes([c[0], c[1]]);
        }
    }
    depth
}

pub fn validate(shard: &Shard, limits: &Limits) -> Result<ValidShard, Rejection> {
    check_envelope(shard, limits)?;
    let data = ShardData::decode(shard.payload.clone())
        .map_err(|e| Rejection::new("payload", format!("does not decode as ShardData: {e}")))?;
    let side = limits.image_size;
    if data.height != side || data.width != side {
        return Err(Rejection::new(
            "payload.height",
            format!(
                "observations are {}×{}, the learner's network takes {side}×{side}",
                data.width, data.height
            ),
        ));
    }
    if !data.max_depth_m.is_finite() || data.max_depth_m <= 0.0 {
        return Err(Rejection::new(
            "payload.max_depth_m",
            format!("must be a finite positive number, got {}", data.max_depth_m),
        ));
    }
    let n = data.observations.len();
    if n == 0 || n > limits.max_observations {
        return Err(Rejection::new(
            "payload.observations",
            format!(
                "must hold 1 to {} observations, got {n}",
                limits.max_observations
            ),
        ));
    }
    let (observations, mut bytes) = validate_observations(&data.observations, limits)?;
    if data.steps.is_empty() || data.steps.len() > limits.max_steps {
        return Err(Rejection::new(
            "payload.steps",
            format!(
                "must hold 1 to {} steps, got {}",
                limits.max_steps,
                data.steps.len()
            ),
        ));
    }
    let steps = data
        .steps
        .iter()
        .enumerate()
        .map(|(i, s)| validate_step(i, s, n, limits.memory_width))
        .collect::<Result<Vec<_>, _>>()?;
    bytes += steps.len() * std::mem::size_of::<Step>();
    Ok(ValidShard {
        worker_id: shard.worker_id.clone(),
        incarnation: shard.incarnation,
        sequence: shard.sequence,
        policy_version: data.policy_version,
        scene: data.scene,
        resolution: Resolution {
            width: side,
            height: side,
        },
        max_depth_m: data.max_depth_m,
        observations,
        steps,
        payload: shard.payload.clone(),
        bytes,
    })
}

/// The shard's observations, each image the size the learner's network takes (RGB where it
/// reads RGB), kept as the payload's bytes; and how many bytes they hold.
fn validate_observations(
    wire: &[neonav_proto::v1::Observation],
    limits: &Limits,
) -> Result<(Vec<StoredObservation>, usize), Rejection> {
    let side = limits.image_size;
    let pixels = (side * side) as usize;
    let needs_rgb = matches!(limits.modality, Modality::Rgb | Modality::RgbD);
    let mut observations = Vec::with_capacity(wire.len());
    let mut bytes = 0;
    for (i, o) in wire.iter().enumerate() {
        if o.depth_mm.len() != 2 * pixels {
            return Err(Rejection::new(
                format!("payload.observations[{i}].depth_mm"),
                format!(
                    "must be {} bytes (u16 per pixel), got {}",
                    2 * pixels,
                    o.depth_mm.len()
                ),
            ));
        }
        let rgb = match o.rgb.len() {
            0 if needs_rgb => {
                return Err(Rejection::new(
                    format!("payload.observations[{i}].rgb"),
                    "is empty but the learner's network takes RGB",
                ));
            }
            0 => None,
            len if len == 3 * pixels => Some(o.rgb.clone()),
            len => {
                return Err(Rejection::new(
                    format!("payload.observations[{i}].rgb"),
                    format!("must be empty or {} bytes, got {len}", 3 * pixels),
                ));
            }
        };
        bytes += o.depth_mm.len() + rgb.as_ref().map_or(0, Bytes::len);
        observations.push(StoredObservation {
            depth_le: o.depth_mm.clone(),
            rgb,
        });
    }
    Ok((observations, bytes))
}

/// Step `i` of the shard, its indices checked against the `n` observations and its labels
/// against each other.
fn validate_step(
    i: usize,
    s: &neonav_proto::v1::ShardStep,
    n: usize,
    memory_width: usize,
) -> Result<Step, Rejection> {
    let at = |f: &str| format!("payload.steps[{i}].{f}");
    if s.panorama.len() != 4 {
        return Err(Rejection::new(
            at("panorama"),
            format!("must hold 4 observation indices, got {}", s.panorama.len()),
        ));
    }
    let mut panorama = [0u32; 4];
    for (j, &v) in s.panorama.iter().enumerate() {
        panorama[j] = index(|| format!("payload.steps[{i}].panorama[{j}]"), v, n)?;
    }
    let target_view = index(|| at("target"), s.target, n)?;
    let next_view = index(|| at("next"), s.next, n)?;
    let label = action(at("label"), s.label, true)?;
    let executed = action(at("executed"), s.executed, true)?;
    let previous = s
        .previous
        .map(|p| action(at("previous"), p, false))
        .transpose()?;
    if s.collision_mask >= 1 << (NUM_ACTIONS - 1) {
        return Err(Rejection::new(
            at("collision_mask"),
            format!(
                "{:#b} sets bits beyond the six moves (stop is never blocked)",
                s.collision_mask
            ),
        ));
    }
    if s.stop != (label == Action::Stop) {
        return Err(Rejection::new(
            at("stop"),
            format!("is {} but the label is {label:?}", s.stop),
        ));
    }
    if s.stop != (s.distance == 0) {
        return Err(Rejection::new(
            at("distance"),
            format!("is {} but stop is {}", s.distance, s.stop),
        ));
    }
    let mut collision = [false; NUM_ACTIONS];
    for (a, c) in collision.iter_mut().enumerate() {
        *c = s.collision_mask & (1 << a) != 0;
    }
    let memory = match s.memory.len() {
        0 => None,
        len if len != memory_width => {
            return Err(Rejection::new(
                at("memory"),
                format!("holds {len} values but the network's recurrent state has {memory_width}"),
            ));
        }
        _ if s.memory.iter().any(|v| !v.is_finite()) => {
            return Err(Rejection::new(
                at("memory"),
                "holds a value that is not finite",
            ));
        }
        _ => Some(s.memory.clone()),
    };
    let blocked_or_still = !executed.is_move() || collision[executed.id()];
    if (blocked_or_still && s.progress != 0) || s.progress > s.distance as i32 {
        return Err(Rejection::new(
            at("progress"),
            format!(
                "is {} for executed {executed:?} at distance {} (a stop or a blocked move makes none, and no step more than the distance)",
                s.progress, s.distance
            ),
        ));
    }
    if let Some(p) = s.behaviour
        && !(executed.is_move() && p > 0.0 && p <= 1.0)
    {
        return Err(Rejection::new(
            at("behaviour"),
            format!("is {p} for executed {executed:?} (a probability in (0, 1] of a move)"),
        ));
    }
    Ok(Step {
        scene: 0,
        panorama,
        target_view,
        next_view,
        label,
        previous,
        collision,
        stop: s.stop,
        distance: s.distance,
        executed,
        episode_start: s.episode_start,
        memory,
        progress: s.progress,
        behaviour: s.behaviour,
    })
}
