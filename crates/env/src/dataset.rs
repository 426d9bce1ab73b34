//! Dataset directories: `dataset.json` (splits, generator parameters, seed), one scene
//! directory per scene under `scenes/`, and fixed evaluation task files under `tasks/`.
//!
//! ```text
//! DIR/dataset.json
//! DIR/scenes/train_000/{scene.json, observations.safetensors}
//! DIR/tasks/test.json
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{EnvError, Result};
use crate::expert::{SceneExperts, SuccessCriterion};
use crate::generator::{GeneratorConfig, generate_scene};
use crate::io;
use crate::rng::mix_seed;
use crate::scene::Scene;
use crate::tasks::{SamplerConfig, TASKS_FORMAT, TASKS_VERSION, TaskFile, TaskSampler};

pub const DATASET_JSON: &str = "dataset.json";
pub const DATASET_FORMAT: &str = "neonav-dataset";
pub const DATASET_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetMeta {
    pub format: String,
    pub version: u32,
    /// `procedural` or `avd`.
    pub source: String,
    pub seed: Option<u64>,
    pub generator: Option<GeneratorConfig>,
    pub success: SuccessCriterion,
    pub sampler: SamplerConfig,
    /// Split name → scene names (directories under `scenes/`).
    pub splits: BTreeMap<String, Vec<String>>,
    /// Split name → task file, relative to the dataset directory.
    pub task_files: BTreeMap<String, String>,
}

/// An opened, validated dataset directory. Scenes load on demand.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub meta: DatasetMeta,
}

/// A scene name must be a plain directory name.
pub fn check_scene_name(name: &str) -> std::result::Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
        && name != "."
        && name != "..";
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{name:?} is not a plain name (letters, digits, '_', '-', '.')"
        ))
    }
}

impl Dataset {
    pub fn open(root: &Path) -> Result<Dataset> {
        let path = root.join(DATASET_JSON);
        let meta: DatasetMeta = io::read_json(&path)?;
        let bad = |field: String, reason: String| Err(EnvError::invalid(&path, field, reason));
        if meta.format != DATASET_FORMAT {
            return bad(
                "format".into(),
                format!("is {:?}, expected {DATASET_FORMAT:?}", meta.format),
            );
        }
        if meta.version != DATASET_VERSION {
            return bad(
                "version".into(),
                format!(
                    "is {}, this build reads version {DATASET_VERSION}",
                    meta.version
                ),
            );
        }
        for (split, names) in &meta.splits {
            for (i, name) in names.iter().enumerate() {
                if let Err(reason) = check_scene_name(name) {
                    return bad(format!("splits.{split}[{i}]"), reason);
                }
                let scene_json = root.join("scenes").join(name).join(io::SCENE_JSON);
                if !scene_json.is_file() {
                    return bad(
                        format!("splits.{split}[{i}]"),
                        format!("{} does not exist", scene_json.display()),
                    );
                }
            }
        }
        for (split, file) in &meta.task_files {
            if !meta.splits.contains_key(split) {
                return bad(
                    format!("task_files.{split}"),
                    "names a split that `splits` lacks".into(),
                );
            }
            if file.contains("..") || Path::new(file).is_absolute() {
                return bad(
                    format!("task_files.{split}"),
                    "must be a path inside the dataset directory".into(),
                );
            }
        }
        Ok(Dataset {
            root: root.to_path_buf(),
            meta,
        })
    }

    pub fn split(&self, split: &str) -> Result<&[String]> {
        self.meta
            .splits
            .get(split)
            .map(|v| v.as_slice())
            .ok_or_else(|| EnvError::Unknown {
                kind: "split",
                name: split.to_string(),
            })
    }

    pub fn scene_dir(&self, name: &str) -> PathBuf {
        self.root.join("scenes").join(name)
    }

    pub fn load_scene(&self, name: &str) -> Result<Scene> {
        if !self
            .meta
            .splits
            .values()
            .any(|names| names.iter().any(|n| n == name))
        {
            return Err(EnvError::Unknown {
                kind: "scene",
                name: name.to_string(),
            });
        }
        let scene = io::load_scene(&self.scene_dir(name))?;
        self.meta
            .success
            .check(&scene)
            .map_err(|reason| EnvError::invalid(self.root.join(DATASET_JSON), "success", reason))?;
        Ok(scene)
    }

    /// The expert of every target of `scenes`, under this dataset's success criterion.
    pub fn experts(&self, scenes: &[Scene]) -> Vec<SceneExperts> {
        scenes
            .iter()
            .map(|s| SceneExperts::new(s, self.meta.success))
            .collect()
    }

    pub fn load_split(&self, split: &str) -> Result<Vec<Scene>> {
        self.split(split)?
            .iter()
            .map(|n| self.load_scene(n))
            .collect()
    }

    /// Loads and checks a split's task file against its scenes.
    pub fn load_tasks(&self, split: &str, scenes: &[Scene]) -> Result<TaskFile> {
        let rel = self
            .meta
            .task_files
            .get(split)
            .ok_or_else(|| EnvError::Unknown {
                kind: "task file for split",
                name: split.to_string(),
            })?;
        let path = self.root.join(rel);
        let file: TaskFile = io::read_json(&path)?;
        validate_task_file(&path, &file, scenes)?;
        Ok(file)
    }
}

pub fn validate_task_file(path: &Path, file: &TaskFile, scenes: &[Scene]) -> Result<()> {
    let bad = |field: String, reason: String| Err(EnvError::invalid(path, field, reason));
    if file.format != TASKS_FORMAT || file.version != TASKS_VERSION {
        return bad(
            "format".into(),
            format!("expected {TASKS_FORMAT:?} version {TASKS_VERSION}"),
        );
    }
    for (i, t) in file.tasks.iter().enumerate() {
        let Some(scene) = scenes.iter().find(|s| s.name() == t.scene) else {
            return bad(
                format!("tasks[{i}].scene"),
                format!("{:?} is not a scene of split {}", t.scene, file.split),
            );
        };
        if t.target as usize >= scene.meta.targets.len() {
            return bad(
                format!("tasks[{i}].target"),
                format!("target {} is out of range", t.target),
            );
        }
        if t.start as usize >= scene.num_views() {
            return bad(
                format!("tasks[{i}].start"),
                format!("view {} is out of range", t.start),
            );
        }
    }
    Ok(())
}

/// What `generate_dataset` makes.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    pub train: usize,
    pub test: usize,
    pub seed: u64,
    pub tasks_per_split: usize,
    pub success: SuccessCriterion,
    pub sampler: SamplerConfig,
    /// Replace an existing dataset in the output directory.
    pub overwrite: bool,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            train: 8,
            test: 3,
            seed: 0,
            tasks_per_split: 1000,
            success: SuccessCriterion::default(),
            sampler: SamplerConfig::default(),
            overwrite: false,
        }
    }
}

/// Progress of a dataset generation, for a progress bar.
#[derive(Debug, Clone)]
pub enum GenerateEvent {
    SceneDone {
        name: String,
        views: usize,
        done: usize,
        total: usize,
    },
    TasksDone {
        split: String,
        count: usize,
        difficulty_p: f64,
    },
}

/// Refuses to write a dataset into a directory that holds anything, unless `overwrite`.
pub(crate) fn check_output_dir(out: &Path, overwrite: bool) -> Result<()> {
    if out.join(DATASET_JSON).exists() && !overwrite {
        return Err(EnvError::config(
            "output directory",
            format!(
                "{} already holds a dataset (pass overwrite/--force to replace it)",
                out.display()
            ),
        ));
    }
    if out.is_dir()
        && !overwrite
        && std::fs::read_dir(out)
            .map_err(|e| EnvError::io(out, e))?
            .next()
            .is_some()
    {
        return Err(EnvError::config(
            "output directory",
            format!(
                "{} is not empty (pass overwrite/--force to write into it)",
                out.display()
            ),
        ));
    }
    Ok(())
}

/// Samples a split's tasks and writes them to `out/tasks/<split>.json`; returns that path
/// relative to `out` (what `dataset.json` records) and the file.
fn write_task_file(
    out: &Path,
    sampler: &TaskSampler<'_>,
    split: &str,
    count: usize,
    seed: u64,
) -> Result<(String, TaskFile)> {
    let file = sampler.task_file(split, count, seed);
    let rel = format!("tasks/{split}.json");
    io::write_json(&out.join(&rel), &file)?;
    Ok((rel, file))
}

/// What `subset` keeps of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct SubsetOptions {
    /// Scene names, from any split of the source.
    pub scenes: Vec<String>,
    /// Keep only the first N targets of each scene (all when None).
    pub targets: Option<usize>,
    pub tasks_per_split: usize,
    pub seed: u64,
    pub overwrite: bool,
}

/// Writes a dataset of a few of `source`'s scenes into `out`, with both its `train` and its
/// `test` split naming all of them and fresh task files for each. A ladder for debugging
/// learning: a policy that cannot learn one home with one target has a bug; one that can
/// but fails on held-out homes needs more data or training.
pub fn subset(source: &Dataset, opts: &SubsetOptions, out: &Path) -> Result<DatasetMeta> {
    if opts.scenes.is_empty() {
        return Err(EnvError::config("scenes", "name at least one scene"));
    }
    if opts.targets == Some(0) {
        return Err(EnvError::config("targets", "keep at least one target"));
    }
    let known: Vec<&String> = source.meta.splits.values().flatten().collect();
    for name in &opts.scenes {
        if !known.contains(&name) {
            return Err(EnvError::Unknown {
                kind: "scene",
                name: name.clone(),
            });
        }
    }
    check_output_dir(out, opts.overwrite)?;
    let mut scenes = Vec::with_capacity(opts.scenes.len());
    for name in &opts.scenes {
        let mut scene = source.load_scene(name)?;
        if let Some(k) = opts.targets {
            scene.meta.targets.truncate(k);
        }
        io::save_scene(&out.join("scenes").join(name), &scene)?;
        scenes.push(scene.without_images());
    }
    let experts: Vec<SceneExperts> = scenes
        .iter()
        .map(|s| SceneExperts::new(s, source.meta.success))
        .collect();
    let sampler = TaskSampler::new(scenes.iter().zip(&experts).collect(), source.meta.sampler)?;
    let mut splits = BTreeMap::new();
    let mut task_files = BTreeMap::new();
    for (split_id, split) in ["train", "test"].into_iter().enumerate() {
        let seed = mix_seed(&[opts.seed, split_id as u64, 0x5b5e]);
        let (rel, _) = write_task_file(out, &sampler, split, opts.tasks_per_split, seed)?;
        splits.insert(split.to_string(), opts.scenes.clone());
        task_files.insert(split.to_string(), rel);
    }
    let meta = DatasetMeta {
        splits,
        task_files,
        ..source.meta.clone()
    };
    io::write_json(&out.join(DATASET_JSON), &meta)?;
    Ok(meta)
}

/// Generates the procedural benchmark into `out`.
pub fn generate_dataset(
    cfg: &GeneratorConfig,
    opts: &GenerateOptions,
    out: &Path,
    mut progress: impl FnMut(GenerateEvent),
) -> Result<DatasetMeta> {
    cfg.validate()?;
    if opts.train + opts.test == 0 {
        return Err(EnvError::config("dataset", "at least one scene is needed"));
    }
    check_output_dir(out, opts.overwrite)?;
    let total = opts.train + opts.test;
    let mut splits = BTreeMap::new();
    let mut task_files = BTreeMap::new();
    let mut done = 0;
    for (split_id, (split, count)) in [("train", opts.train), ("test", opts.test)]
        .into_iter()
        .enumerate()
    {
        if count == 0 {
            continue;
        }
        let mut scenes = Vec::with_capacity(count);
        for i in 0..count {
            let name = format!("{split}_{i:03}");
            let seed = mix_seed(&[opts.seed, split_id as u64, i as u64]);
            let scene = generate_scene(cfg, &name, seed)?;
            io::save_scene(&out.join("scenes").join(&name), &scene)?;
            // Task sampling needs the graph only; dropping the images keeps memory flat
            // when generating hundreds of scenes.
            let scene = scene.without_images();
            done += 1;
            progress(GenerateEvent::SceneDone {
                name: name.clone(),
                views: scene.num_views(),
                done,
                total,
            });
            scenes.push(scene);
        }
        let experts: Vec<SceneExperts> = scenes
            .iter()
            .map(|s| SceneExperts::new(s, opts.success))
            .collect();
        let sampler = TaskSampler::new(scenes.iter().zip(&experts).collect(), opts.sampler)?;
        let seed = mix_seed(&[opts.seed, split_id as u64, 0x7a5c]);
        let (rel, file) = write_task_file(out, &sampler, split, opts.tasks_per_split, seed)?;
        progress(GenerateEvent::TasksDone {
            split: split.to_string(),
            count: file.tasks.len(),
            difficulty_p: file.difficulty_p,
        });
        splits.insert(
            split.to_string(),
            scenes.iter().map(|s| s.name().to_string()).collect(),
        );
        task_files.insert(split.to_string(), rel);
    }
    let meta = DatasetMeta {
        format: DATASET_FORMAT.into(),
        version: DATASET_VERSION,
        source: "procedural".into(),
        seed: Some(opts.seed),
        generator: Some(cfg.clone()),
        success: opts.success,
        sampler: opts.sampler,
        splits,
        task_files,
    };
    io::write_json(&out.join(DATASET_JSON), &meta)?;
    Ok(meta)
}
