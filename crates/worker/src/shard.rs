//! Segments of labelled steps into wire shards. Each distinct view a segment uses (panorama
//! views, targets, NEO targets) is carried once; steps refer to it by index. A segment that
//! moves to another scene (its task ended and a new one began) becomes one shard per scene,
//! since a shard has one camera.

use std::collections::HashMap;

use neonav_env::scene::Scene;
use neonav_model::training::rollouts::{Segment, Step};
use neonav_proto::v1::{Observation, Shard, ShardData, ShardStep};
use prost::Message;

/// Who sends a shard: the worker's name and this process's incarnation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sender {
    pub worker_id: String,
    pub incarnation: u64,
}

impl Sender {
    /// `worker_id` in a new incarnation: a random non-zero number
    /// (`neonav_proto::unique_u64`), so that two processes, or one process before and after a
    /// restart, never share one.
    pub fn new(worker_id: &str) -> Self {
        Self {
            worker_id: worker_id.into(),
            incarnation: neonav_proto::unique_u64(),
        }
    }
}

/// Wraps an encoded payload with its checksum.
pub fn seal(sender: &Sender, sequence: u64, data: &ShardData) -> Shard {
    neonav_proto::seal(
        &sender.worker_id,
        sender.incarnation,
        sequence,
        data.encode_to_vec().into(),
    )
}

/// The payload for consecutive `steps` that all come from `scene`; RGB only `with_rgb`.
pub fn shard_data(scene: &Scene, steps: &[Step], policy_version: u64, with_rgb: bool) -> ShardData {
    let mut index: HashMap<u32, u32> = HashMap::new();
    let mut observations = Vec::new();
    let mut slot = |view: u32| -> u32 {
        *index.entry(view).or_insert_with(|| {
            observations.push(Observation {
                depth_mm: scene
                    .depth(view)
                    .iter()
                    .flat_map(|d| d.to_le_bytes())
                    .collect::<Vec<u8>>()
                    .into(),
                rgb: scene
                    .rgb(view)
                    .filter(|_| with_rgb)
                    .map(|r| r.to_vec())
                    .unwrap_or_default()
                    .into(),
            });
            observations.len() as u32 - 1
        })
    };
    let steps = steps
        .iter()
        .map(|s| ShardStep {
            panorama: s.panorama.iter().map(|&v| slot(v)).collect(),
            target: slot(s.target_view),
            next: slot(s.next_view),
            label: s.label.id() as u32,
            previous: s.previous.map(|a| a.id() as u32),
            collision_mask: s
                .collision
                .iter()
                .enumerate()
                .filter(|(_, c)| **c)
                .map(|(a, _)| 1u32 << a)
                .sum(),
            stop: s.stop,
            distance: s.distance,
            executed: s.executed.id() as u32,
            memory: s.memory.clone().unwrap_or_default(),
            episode_start: s.episode_start,
            progress: s.progress,
            behaviour: s.behaviour,
        })
        .collect();
    let res = scene.observations.resolution;
    ShardData {
        policy_version,
        scene: scene.name().into(),
        height: res.height,
        width: res.width,
        max_depth_m: scene.meta.camera.max_depth_m as f32,
        observations,
        steps,
    }
}

/// Splits `segment` where its scene changes; each part with the scene it comes from.
pub fn split_by_scene(segment: &Segment) -> Vec<(usize, &[Step])> {
    segment
        .steps
        .chunk_by(|a, b| a.scene == b.scene)
        .map(|run| (run[0].scene, run))
        .collect()
}
