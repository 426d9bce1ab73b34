//! Datasets from scenes made elsewhere, such as imported AVD homes: named splits of scene
//! directories, the dataset's success rule, and per split a task file either sampled as for
//! procedural homes or read from task lists (the paper's evaluation lists name start and
//! goal by image). A listed goal view becomes a target of its scene whatever its coverage,
//! since the list, not the coverage rule, says what the goals are.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::dataset::{
    DATASET_FORMAT, DATASET_JSON, DATASET_VERSION, DatasetMeta, check_output_dir, check_scene_name,
};
use crate::error::{EnvError, Result};
use crate::expert::{SceneExperts, SuccessCriterion};
use crate::io;
use crate::rng::mix_seed;
use crate::scene::{Scene, Target};
use crate::task_list::{ListedTask, image_stem, read_task_list};
use crate::tasks::{SamplerConfig, Task, TaskFile, TaskSampler, TaskSource, geodesic_metres};

/// The class name of targets registered from a task list.
pub const LISTED_GOAL_CLASS: &str = "listed_goal";

/// What to assemble.
#[derive(Debug, Clone)]
pub struct AssembleOptions {
    /// Split name → scene directories (a scene may serve in several splits).
    pub splits: BTreeMap<String, Vec<PathBuf>>,
    pub success: SuccessCriterion,
    pub sampler: SamplerConfig,
    /// Split name → task lists, read in order; a split without lists gets sampled tasks.
    pub task_lists: BTreeMap<String, Vec<PathBuf>>,
    /// Take only the first N tasks of each list (the paper's evaluation takes 500 of each
    /// of its five lists).
    pub list_take: Option<usize>,
    /// Tasks per sampled split.
    pub tasks_per_split: usize,
    pub seed: u64,
    /// Replace a dataset already in the output directory.
    pub overwrite: bool,
}

/// What one split of the assembled dataset holds.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitReport {
    pub split: String,
    pub scenes: usize,
    pub tasks: usize,
    /// Whether the tasks came from task lists (else they were sampled).
    pub listed: bool,
    /// Goal views of the lists that were not targets yet.
    pub goals_registered: usize,
    pub difficulty_p: f64,
    pub mean_shortest_moves: f64,
}

fn config(reason: impl Into<String>) -> EnvError {
    EnvError::config("dataset assembly", reason)
}

/// A scene's views by image stem (registering targets leaves views as they are, so one
/// index serves every list).
fn views_by_image(scene: &Scene) -> HashMap<String, u32> {
    scene
        .meta
        .views
        .iter()
        .filter_map(|v| Some((image_stem(v.image.as_deref()?).to_string(), v.id)))
        .collect()
}

/// The target at `view`, registering one when the view is not a target yet.
fn target_at(scene: &mut Scene, view: u32, registered: &mut usize) -> u32 {
    if let Some(t) = scene.meta.targets.iter().find(|t| t.view == view) {
        return t.id;
    }
    let id = scene.meta.targets.len() as u32;
    scene.meta.targets.push(Target {
        id,
        view,
        object: None,
        class: LISTED_GOAL_CLASS.into(),
        coverage: 0.0,
    });
    *registered += 1;
    id
}

/// Where a listed task starts and which target it seeks.
struct Resolved {
    scene: usize,
    start: u32,
    target: u32,
    source: TaskSource,
}

/// Resolves one list's tasks against the split's scenes, registering goal targets.
fn resolve_list(
    path: &Path,
    listed: &[ListedTask],
    scenes: &mut [Scene],
    by_image: &[HashMap<String, u32>],
    members: &[usize],
    registered: &mut usize,
) -> Result<Vec<Resolved>> {
    let mut out = Vec::with_capacity(listed.len());
    for (i, task) in listed.iter().enumerate() {
        let Some(&s) = members.iter().find(|&&s| scenes[s].name() == task.scene) else {
            return Err(EnvError::invalid(
                path,
                format!("task {i}"),
                format!("scene {:?} is not in this split", task.scene),
            ));
        };
        let view_of = |image: &str, role: &str| {
            by_image[s].get(image).copied().ok_or_else(|| {
                EnvError::invalid(
                    path,
                    format!("task {i}"),
                    format!(
                        "{role} image {image} is not a view of scene {} (a view the import \
                         left out, outside the largest strongly connected component, or \
                         another home's image)",
                        task.scene
                    ),
                )
            })
        };
        let start = view_of(&task.start_image, "start")?;
        let goal = view_of(&task.goal_image, "goal")?;
        out.push(Resolved {
            scene: s,
            start,
            target: target_at(&mut scenes[s], goal, registered),
            source: TaskSource {
                start_image: task.start_image.clone(),
                goal_image: task.goal_image.clone(),
            },
        });
    }
    Ok(out)
}

/// Writes the dataset into `out`; `progress` hears what is being done.
pub fn assemble(
    options: &AssembleOptions,
    out: &Path,
    mut progress: impl FnMut(&str),
) -> Result<(DatasetMeta, Vec<SplitReport>)> {
    check_options(options)?;
    check_output_dir(out, options.overwrite)?;
    let (mut scenes, members) = load_members(options, &mut progress)?;
    // Listed tasks first: registering their goals changes the scenes' targets.
    let listed = resolve_task_lists(options, &mut scenes, &members)?;
    let experts: Vec<SceneExperts> = scenes
        .iter()
        .map(|s| SceneExperts::new(s, options.success))
        .collect();
    let mut splits = BTreeMap::new();
    let mut task_files = BTreeMap::new();
    let mut reports = Vec::new();
    for (split_id, (split, indices)) in members.iter().enumerate() {
        let file = match listed.tasks.get(split) {
            Some(tasks) => listed_task_file(split, tasks, &scenes, &experts, options)?,
            None => {
                let pairs = indices.iter().map(|&i| (&scenes[i], &experts[i])).collect();
                let sampler = TaskSampler::new(pairs, options.sampler)
                    .map_err(|e| config(format!("split {split}: {e}; give it a task list")))?;
                let seed = mix_seed(&[options.seed, split_id as u64, 0xa55e]);
                sampler.task_file(split, options.tasks_per_split, seed)
            }
        };
        let rel = format!("tasks/{split}.json");
        io::write_json(&out.join(&rel), &file)?;
        reports.push(SplitReport {
            split: split.to_string(),
            scenes: indices.len(),
            tasks: file.tasks.len(),
            listed: listed.tasks.contains_key(split),
            goals_registered: listed.goals_registered.get(split).copied().unwrap_or(0),
            difficulty_p: file.difficulty_p,
            mean_shortest_moves: file.mean_shortest_moves,
        });
        let names = indices.iter().map(|&i| scenes[i].name().to_string());
        splits.insert(split.to_string(), names.collect());
        task_files.insert(split.to_string(), rel);
    }
    for scene in &scenes {
        progress(&format!("writing scene {}", scene.name()));
        io::save_scene(&out.join("scenes").join(scene.name()), scene)?;
    }
    let source = match scenes
        .iter()
        .all(|s| s.meta.source == scenes[0].meta.source)
    {
        true => scenes[0].meta.source.clone(),
        false => "mixed".into(),
    };
    let meta = DatasetMeta {
        format: DATASET_FORMAT.into(),
        version: DATASET_VERSION,
        source,
        seed: Some(options.seed),
        generator: None,
        success: options.success,
        sampler: options.sampler,
        splits,
        task_files,
    };
    io::write_json(&out.join(DATASET_JSON), &meta)?;
    Ok((meta, reports))
}

/// Refuses options that cannot make a dataset, before anything is read or written.
fn check_options(options: &AssembleOptions) -> Result<()> {
    if options.splits.is_empty() {
        return Err(config("name at least one split"));
    }
    for (split, dirs) in &options.splits {
        check_scene_name(split).map_err(|r| config(format!("split name: {r}")))?;
        if dirs.is_empty() {
            return Err(config(format!("split {split} names no scene directory")));
        }
    }
    if let Some(split) = options
        .task_lists
        .keys()
        .find(|s| !options.splits.contains_key(*s))
    {
        return Err(config(format!(
            "task lists are given for {split}, which is not a split"
        )));
    }
    if options.list_take == Some(0) {
        return Err(config("taking 0 tasks of each list leaves none"));
    }
    if options.tasks_per_split == 0 {
        return Err(config("a sampled split needs at least one task"));
    }
    Ok(())
}

/// Each split's scenes, as indices into the scenes loaded.
type Members<'a> = BTreeMap<&'a str, Vec<usize>>;

/// Every scene the splits name, loaded once however many splits name it, and each split's
/// scenes as indices into them.
fn load_members<'a>(
    options: &'a AssembleOptions,
    progress: &mut impl FnMut(&str),
) -> Result<(Vec<Scene>, Members<'a>)> {
    let mut scenes: Vec<Scene> = Vec::new();
    let mut index_of_dir: HashMap<PathBuf, usize> = HashMap::new();
    let mut members = Members::new();
    for (split, dirs) in &options.splits {
        for dir in dirs {
            let key = dir.canonicalize().map_err(|e| EnvError::io(dir, e))?;
            let index = match index_of_dir.get(&key) {
                Some(&i) => i,
                None => {
                    progress(&format!("loading {}", dir.display()));
                    let scene = io::load_scene(dir)?;
                    check_scene_name(scene.name())
                        .map_err(|r| config(format!("{}: scene name: {r}", dir.display())))?;
                    if scenes.iter().any(|s| s.name() == scene.name()) {
                        return Err(config(format!(
                            "two scene directories hold scenes named {}",
                            scene.name()
                        )));
                    }
                    options.success.check(&scene).map_err(|r| {
                        EnvError::config("success rule", format!("{}: {r}", dir.display()))
                    })?;
                    scenes.push(scene);
                    index_of_dir.insert(key, scenes.len() - 1);
                    scenes.len() - 1
                }
            };
            let list = members.entry(split).or_default();
            if !list.contains(&index) {
                list.push(index);
            }
        }
    }
    Ok((scenes, members))
}

/// The splits whose tasks come from lists.
struct ListedSplits<'a> {
    /// Each split's tasks, resolved to views, in the lists' order.
    tasks: BTreeMap<&'a str, Vec<Resolved>>,
    /// How many goals of each split were no target yet and became one.
    goals_registered: BTreeMap<&'a str, usize>,
}

/// The tasks of every split with task lists, resolved to views; a goal that is no target
/// yet is registered as one.
fn resolve_task_lists<'a>(
    options: &'a AssembleOptions,
    scenes: &mut [Scene],
    members: &Members,
) -> Result<ListedSplits<'a>> {
    let mut resolved = BTreeMap::new();
    let mut registered: BTreeMap<&str, usize> = BTreeMap::new();
    let by_image: Vec<HashMap<String, u32>> = match options.task_lists.is_empty() {
        true => Vec::new(),
        false => scenes.iter().map(views_by_image).collect(),
    };
    for (split, lists) in &options.task_lists {
        let mut tasks = Vec::new();
        let count = registered.entry(split).or_default();
        for path in lists {
            let mut listed = read_task_list(path)?;
            if let Some(n) = options.list_take {
                listed.truncate(n);
            }
            tasks.extend(resolve_list(
                path,
                &listed,
                scenes,
                &by_image,
                &members[split.as_str()],
                count,
            )?);
        }
        resolved.insert(split.as_str(), tasks);
    }
    Ok(ListedSplits {
        tasks: resolved,
        goals_registered: registered,
    })
}

/// The task file of a split whose tasks were listed, in the lists' order.
fn listed_task_file(
    split: &str,
    listed: &[Resolved],
    scenes: &[Scene],
    experts: &[SceneExperts],
    options: &AssembleOptions,
) -> Result<TaskFile> {
    let mut geodesic: HashMap<(usize, u32), Vec<f64>> = HashMap::new();
    let mut tasks = Vec::with_capacity(listed.len());
    for (id, r) in listed.iter().enumerate() {
        let scene = &scenes[r.scene];
        let Some(moves) = experts[r.scene].target(r.target).distance(r.start) else {
            return Err(config(format!(
                "listed task {id} of split {split}: the goal {} cannot be reached from the \
                 start {} in scene {} under the dataset's success rule",
                r.source.goal_image,
                r.source.start_image,
                scene.name()
            )));
        };
        let geo = geodesic
            .entry((r.scene, r.target))
            .or_insert_with(|| geodesic_metres(scene, scene.target(r.target).view));
        let mut task = Task::measured(id as u32, scene, r.target, r.start, moves, geo);
        task.source = Some(r.source.clone());
        tasks.push(task);
    }
    Ok(TaskFile::new(split, options.seed, options.sampler, tasks))
}
