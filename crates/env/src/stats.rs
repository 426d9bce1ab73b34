//! What `neonav scenes info` reports: per scene its size and connectivity, per split its
//! scenes and task file. Typed, so that the JSON a script reads and the table a person
//! reads come from one place.

use std::collections::{BTreeMap, HashSet};

use serde::Serialize;

use crate::dataset::Dataset;
use crate::error::Result;
use crate::io;
use crate::scene::SceneMeta;
use crate::tasks::TaskFile;

/// One scene's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneStats {
    pub name: String,
    pub source: String,
    /// The split that names the scene, when it is read from a dataset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    pub views: usize,
    /// Distinct positions (a position holds one view per heading).
    pub positions: usize,
    pub rooms: usize,
    /// Objects other than walls.
    pub furniture: usize,
    pub targets: usize,
    /// The share of the six moves of every view that are blocked.
    pub blocked_move_share: f64,
    pub resolution: [u32; 2],
}

impl SceneStats {
    pub fn of(meta: &SceneMeta) -> SceneStats {
        let positions: HashSet<_> = meta
            .views
            .iter()
            .map(|v| (v.position[0].to_bits(), v.position[1].to_bits()))
            .collect();
        let blocked = meta
            .views
            .iter()
            .flat_map(|v| v.transitions.to_array())
            .filter(|t| t.is_none())
            .count();
        SceneStats {
            name: meta.name.clone(),
            source: meta.source.clone(),
            split: None,
            views: meta.views.len(),
            positions: positions.len(),
            rooms: meta.rooms.len(),
            furniture: meta.objects.iter().filter(|o| o.class != "wall").count(),
            targets: meta.targets.len(),
            blocked_move_share: blocked as f64 / (6 * meta.views.len()).max(1) as f64,
            resolution: [meta.resolution.width, meta.resolution.height],
        }
    }
}

/// A split's task file, in figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskFileStats {
    pub tasks: usize,
    pub difficulty_p: f64,
    pub mean_shortest_moves: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitStats {
    pub scenes: usize,
    /// `None` for a split without a task file.
    pub task_file: Option<TaskFileStats>,
}

/// A dataset's figures: its splits and every scene.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetStats {
    pub source: String,
    pub seed: Option<u64>,
    pub splits: BTreeMap<String, SplitStats>,
    pub scenes: Vec<SceneStats>,
}

impl DatasetStats {
    /// Reads every scene's metadata and every task file (no images).
    pub fn of(ds: &Dataset) -> Result<DatasetStats> {
        let mut scenes = Vec::new();
        let mut splits = BTreeMap::new();
        for (split, names) in &ds.meta.splits {
            for name in names {
                let mut s = SceneStats::of(&io::load_scene_meta(&ds.scene_dir(name))?);
                s.split = Some(split.clone());
                scenes.push(s);
            }
            let task_file = match ds.meta.task_files.get(split) {
                Some(rel) => {
                    let file: TaskFile = io::read_json(&ds.root.join(rel))?;
                    Some(TaskFileStats {
                        tasks: file.tasks.len(),
                        difficulty_p: file.difficulty_p,
                        mean_shortest_moves: file.mean_shortest_moves,
                    })
                }
                None => None,
            };
            splits.insert(
                split.clone(),
                SplitStats {
                    scenes: names.len(),
                    task_file,
                },
            );
        }
        Ok(DatasetStats {
            source: ds.meta.source.clone(),
            seed: ds.meta.seed,
            splits,
            scenes,
        })
    }
}
