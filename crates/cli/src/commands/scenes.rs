//! `neonav scenes …`: the embedded benchmark and AVD scenes.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use neonav_env::dataset::{Dataset, GenerateEvent, GenerateOptions, generate_dataset};
use neonav_env::expert::SceneExperts;
use neonav_env::generator::GeneratorConfig;
use neonav_env::metrics::Summary;
use neonav_env::render::NoiseConfig;
use neonav_env::{Scene, episode, io, picture};
use serde_json::json;

use crate::progress;
use crate::results::metrics_table;

#[derive(Subcommand)]
pub enum ScenesCommand {
    /// Generate the procedural benchmark (train and test homes, tasks) into a directory.
    Generate(GenerateArgs),
    /// Summarise a dataset directory (or one scene directory).
    Info {
        dir: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Draw the 4 panorama views of a view: depth, RGB and class mask, side by side.
    Render {
        dir: PathBuf,
        #[arg(long)]
        scene: String,
        #[arg(long)]
        view: u32,
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw the top-down map of a scene: walls, furniture, reachable positions, targets.
    Map {
        dir: PathBuf,
        #[arg(long)]
        scene: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Import a real Active Vision Dataset scene folder into the scene format.
    ImportAvd(ImportAvdArgs),
    /// Build a dataset from scene directories (imported AVD homes): named splits, a
    /// success rule, and tasks sampled or read from task lists (such as the paper's).
    Assemble(AssembleArgs),
    /// Run a built-in policy (random or oracle) on a split's task file.
    Baseline {
        dir: PathBuf,
        #[arg(long, value_parser = ["random", "oracle"], default_value = "random")]
        policy: String,
        #[arg(long, default_value = "test")]
        split: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
    /// Write a dataset of a few homes (optionally their first N targets only) whose train and
    /// test splits both name them: for telling "cannot learn at all" from "does not
    /// generalise".
    Subset(SubsetArgs),
}

#[derive(Args)]
pub struct SubsetArgs {
    /// The source dataset directory.
    src: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// Scene names to keep, comma-separated (from any split).
    #[arg(long, value_delimiter = ',', required = true)]
    scenes: Vec<String>,
    /// Keep only each scene's first N targets.
    #[arg(long)]
    targets: Option<usize>,
    /// Tasks per split.
    #[arg(long, default_value_t = 200)]
    tasks: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Replace a dataset already in the output directory.
    #[arg(long)]
    force: bool,
}

#[derive(Args)]
pub struct GenerateArgs {
    #[arg(long)]
    out: PathBuf,
    /// Number of training homes.
    #[arg(long, default_value_t = 8)]
    train: usize,
    /// Number of test homes.
    #[arg(long, default_value_t = 3)]
    test: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image side in pixels.
    #[arg(long)]
    resolution: Option<u32>,
    /// Evaluation tasks per split.
    #[arg(long, default_value_t = 1000)]
    tasks: usize,
    /// `default` (3–7 rooms, 6–16 m) or `tiny` (small homes at 16×16, for tests).
    #[arg(long, default_value = "default")]
    preset: String,
    /// Add seeded Kinect-like depth noise (Gaussian noise and holes).
    #[arg(long)]
    noise: bool,
    /// Do not store RGB images (depth and class masks only; a third of the size).
    #[arg(long)]
    no_rgb: bool,
    /// Replace a dataset already in the output directory.
    #[arg(long)]
    force: bool,
}

#[derive(Args)]
pub struct ImportAvdArgs {
    /// An AVD scene folder (annotations.json, image_structs.mat, jpg_rgb/, high_res_depth/).
    src: PathBuf,
    /// Output scene directory.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 64)]
    resolution: u32,
    /// Scene name (defaults to the folder's name).
    #[arg(long)]
    name: Option<String>,
    /// The share of an image's central region an object's box must cover for the object
    /// to become a target (at its best view).
    #[arg(long, default_value_t = neonav_env::avd::DEFAULT_MIN_COVERAGE)]
    min_coverage: f64,
    /// Import the metadata alone, with blank images of AVD's size: for graph-only work
    /// (the random baseline under the paper's rule) when the images are not at hand.
    #[arg(long)]
    placeholder_images: bool,
}

#[derive(Args)]
pub struct AssembleArgs {
    #[arg(long)]
    out: PathBuf,
    /// A split and its scene directories, `NAME=DIR,DIR,…`; repeat for each split.
    #[arg(long = "split", required = true, value_parser = parse_split)]
    splits: Vec<(String, Vec<PathBuf>)>,
    /// The success rule: `default` (1 m between positions, heading under 90°, SPL to the
    /// success region) or `paper` (the paper's senv3.py: camera centres at most 1.0 apart
    /// in AVD's raw world_pos units, heading under 61°, SPL to where the agent stopped).
    #[arg(long, default_value = "default", value_parser = neonav_env::expert::RULE_NAMES)]
    rule: String,
    /// Override the rule's radius (in its unit: metres, or raw units for `paper`).
    #[arg(long)]
    radius: Option<f64>,
    /// Override the rule's heading limit, in degrees.
    #[arg(long)]
    max_heading_deg: Option<f64>,
    /// A task list for a split, `NAME=FILE` (a pickle like the paper's testdata lists, or
    /// text lines `scene start goal`); repeat to concatenate. A split with lists takes its
    /// tasks from them, in order; the others are sampled.
    #[arg(long = "task-list", value_parser = parse_task_list)]
    task_lists: Vec<(String, PathBuf)>,
    /// Take only the first N tasks of each list.
    #[arg(long)]
    list_take: Option<usize>,
    /// Tasks per sampled split.
    #[arg(long, default_value_t = 1000)]
    tasks: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Replace a dataset already in the output directory.
    #[arg(long)]
    force: bool,
}

fn split_pair(text: &str) -> std::result::Result<(&str, &str), String> {
    match text.split_once('=') {
        Some((name, rest)) if !name.is_empty() && !rest.is_empty() => Ok((name, rest)),
        _ => Err(format!("{text:?} is not NAME=VALUE")),
    }
}

fn parse_split(text: &str) -> std::result::Result<(String, Vec<PathBuf>), String> {
    let (name, dirs) = split_pair(text)?;
    Ok((
        name.to_string(),
        dirs.split(',')
            .filter(|d| !d.is_empty())
            .map(PathBuf::from)
            .collect(),
    ))
}

fn parse_task_list(text: &str) -> std::result::Result<(String, PathBuf), String> {
    let (name, file) = split_pair(text)?;
    Ok((name.to_string(), PathBuf::from(file)))
}

pub fn run(cmd: ScenesCommand) -> Result<()> {
    match cmd {
        ScenesCommand::Generate(args) => generate(args),
        ScenesCommand::Info { dir, json } => info(&dir, json),
        ScenesCommand::Render {
            dir,
            scene,
            view,
            out,
        } => render(&dir, &scene, view, &out),
        ScenesCommand::Map { dir, scene, out } => map(&dir, &scene, &out),
        ScenesCommand::ImportAvd(args) => import_avd(args),
        ScenesCommand::Assemble(args) => assemble(args),
        ScenesCommand::Baseline {
            dir,
            policy,
            split,
            seed,
            json,
        } => baseline(&dir, &policy, &split, seed, json),
        ScenesCommand::Subset(args) => write_subset(args),
    }
}

fn write_subset(args: SubsetArgs) -> Result<()> {
    let source = Dataset::open(&args.src)?;
    let options = neonav_env::dataset::SubsetOptions {
        scenes: args.scenes,
        targets: args.targets,
        tasks_per_split: args.tasks,
        seed: args.seed,
        overwrite: args.force,
    };
    let meta = neonav_env::dataset::subset(&source, &options, &args.out).with_context(|| {
        format!(
            "writing a subset of {} to {}",
            args.src.display(),
            args.out.display()
        )
    })?;
    println!(
        "wrote {} with {} scene(s) in both splits, {} tasks each",
        args.out.display(),
        meta.splits.get("train").map_or(0, Vec::len),
        args.tasks
    );
    Ok(())
}

fn generate(args: GenerateArgs) -> Result<()> {
    let mut cfg = GeneratorConfig::preset(&args.preset)?;
    if let Some(r) = args.resolution {
        cfg.resolution = r;
    }
    if args.noise {
        cfg.noise = Some(NoiseConfig::default());
    }
    cfg.store_rgb = !args.no_rgb;
    let opts = GenerateOptions {
        train: args.train,
        test: args.test,
        seed: args.seed,
        tasks_per_split: args.tasks,
        overwrite: args.force,
        ..GenerateOptions::default()
    };
    let span = tracing::info_span!("generate", out = %args.out.display(), seed = args.seed);
    let _guard = span.enter();
    let bar = progress::bar((args.train + args.test) as u64, "scenes");
    let meta = generate_dataset(&cfg, &opts, &args.out, |event| match event {
        GenerateEvent::SceneDone { name, views, .. } => {
            bar.inc(1);
            bar.set_message(format!("{name}: {views} views"));
            tracing::debug!(scene = %name, views, "scene written");
        }
        GenerateEvent::TasksDone {
            split,
            count,
            difficulty_p,
        } => {
            tracing::info!(%split, count, difficulty_p, "task file written");
        }
    })
    .with_context(|| format!("generating the benchmark into {}", args.out.display()))?;
    bar.finish_and_clear();
    let scenes: usize = meta.splits.values().map(|v| v.len()).sum();
    println!(
        "wrote {} scenes and {} task files to {}",
        scenes,
        meta.task_files.len(),
        args.out.display()
    );
    Ok(())
}

/// A dataset directory, or a single scene directory.
enum Source {
    Dataset(Box<Dataset>),
    Scene(PathBuf),
}

fn open(dir: &Path) -> Result<Source> {
    if dir.join(neonav_env::dataset::DATASET_JSON).is_file() {
        Ok(Source::Dataset(Box::new(Dataset::open(dir)?)))
    } else if dir.join(io::SCENE_JSON).is_file() {
        Ok(Source::Scene(dir.to_path_buf()))
    } else {
        bail!(
            "{} holds neither dataset.json nor scene.json",
            dir.display()
        )
    }
}

fn load_named(dir: &Path, name: &str) -> Result<Scene> {
    match open(dir)? {
        Source::Dataset(ds) => ds
            .load_scene(name)
            .with_context(|| format!("loading scene {name}")),
        Source::Scene(path) => {
            let scene = io::load_scene(&path)?;
            if scene.name() != name {
                bail!(
                    "{} holds scene {:?}, not {name:?}",
                    path.display(),
                    scene.name()
                );
            }
            Ok(scene)
        }
    }
}

fn info(dir: &Path, as_json: bool) -> Result<()> {
    use neonav_env::stats::{DatasetStats, SceneStats};
    let (scenes, splits) = match open(dir)? {
        Source::Scene(path) => {
            let stats = SceneStats::of(&io::load_scene_meta(&path)?);
            if as_json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&json!({ "scene": stats }))?
                );
                return Ok(());
            }
            (vec![stats], Default::default())
        }
        Source::Dataset(ds) => {
            let stats = DatasetStats::of(&ds)?;
            if as_json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
                return Ok(());
            }
            (stats.scenes, stats.splits)
        }
    };
    for (split, s) in &splits {
        match &s.task_file {
            Some(t) => println!(
                "split {split}: {} scenes, {} tasks, P = {}, mean shortest moves {}",
                s.scenes, t.tasks, t.difficulty_p, t.mean_shortest_moves
            ),
            None => println!("split {split}: {} scenes, no task file", s.scenes),
        }
    }
    if !splits.is_empty() {
        println!();
    }
    let rows = scenes.iter().map(|s| {
        [
            s.name.clone(),
            s.views.to_string(),
            s.positions.to_string(),
            s.rooms.to_string(),
            s.furniture.to_string(),
            s.targets.to_string(),
            format!("{:.1}%", s.blocked_move_share * 100.0),
        ]
    });
    let header = [
        "scene",
        "views",
        "positions",
        "rooms",
        "furniture",
        "targets",
        "blocked",
    ];
    println!("{}", crate::results::table(header, rows));
    Ok(())
}

fn save_png(img: &image::RgbImage, out: &Path) -> Result<()> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    img.save_with_format(out, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", out.display()))
}

fn render(dir: &Path, name: &str, view: u32, out: &Path) -> Result<()> {
    let scene = load_named(dir, name)?;
    if view as usize >= scene.num_views() {
        bail!(
            "--view {view} is out of range: scene {name} has {} views",
            scene.num_views()
        );
    }
    let img = picture::views_image(&scene, view).context("the view's rotation chain is broken")?;
    save_png(&img, out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn map(dir: &Path, name: &str, out: &Path) -> Result<()> {
    let scene = load_named(dir, name)?;
    save_png(&picture::map_image(&scene, None), out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn import_avd(args: ImportAvdArgs) -> Result<()> {
    let name = match args.name {
        Some(n) => n,
        None => args
            .src
            .file_name()
            .and_then(|n| n.to_str())
            .map(str::to_string)
            .context("cannot take a scene name from the source path; pass --name")?,
    };
    let options = neonav_env::avd::ImportOptions {
        resolution: args.resolution,
        min_coverage: args.min_coverage,
        images: match args.placeholder_images {
            true => neonav_env::avd::ImageSource::Placeholder,
            false => neonav_env::avd::ImageSource::Files,
        },
    };
    let bar = progress::bar(0, "images");
    let imported = neonav_env::avd::import_with(&args.src, &name, &options, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("importing AVD scene {}", args.src.display()))?;
    bar.finish_and_clear();
    let (scene, report) = (imported.scene, imported.report);
    io::save_scene(&args.out, &scene)?;
    for warning in &report.warnings {
        tracing::warn!(scene = %name, "{warning}");
    }
    println!(
        "imported {} views at {} positions and {} targets from {} into {} (median step {})",
        scene.num_views(),
        report.positions,
        scene.meta.targets.len(),
        args.src.display(),
        args.out.display(),
        report
            .median_step_mm
            .map_or("unknown".into(), |mm| format!("{mm:.0} mm"))
    );
    Ok(())
}

fn assemble(args: AssembleArgs) -> Result<()> {
    use neonav_env::assemble::{AssembleOptions, assemble};
    let mut success = neonav_env::expert::SuccessCriterion::named(&args.rule)
        .with_context(|| format!("unknown success rule {:?}", args.rule))?;
    if let Some(radius) = args.radius {
        success.radius = radius;
    }
    if let Some(limit) = args.max_heading_deg {
        success.max_heading_deg = limit;
    }
    let mut splits = std::collections::BTreeMap::new();
    for (name, dirs) in args.splits {
        if splits.insert(name.clone(), dirs).is_some() {
            bail!("--split {name} is given twice");
        }
    }
    let mut task_lists: std::collections::BTreeMap<String, Vec<PathBuf>> = Default::default();
    for (name, file) in args.task_lists {
        task_lists.entry(name).or_default().push(file);
    }
    let options = AssembleOptions {
        splits,
        success,
        sampler: Default::default(),
        task_lists,
        list_take: args.list_take,
        tasks_per_split: args.tasks,
        seed: args.seed,
        overwrite: args.force,
    };
    let spinner = progress::spinner("assembling");
    let (_, reports) = assemble(&options, &args.out, |what| {
        spinner.set_message(what.to_string())
    })
    .with_context(|| format!("assembling a dataset into {}", args.out.display()))?;
    spinner.finish_and_clear();
    println!("wrote {} with rule {}", args.out.display(), args.rule);
    let rows = reports.iter().map(|r| {
        [
            r.split.clone(),
            r.scenes.to_string(),
            r.tasks.to_string(),
            if r.listed { "lists" } else { "sampled" }.to_string(),
            format!("{:.3}", r.difficulty_p),
            format!("{:.2}", r.mean_shortest_moves),
            r.goals_registered.to_string(),
        ]
    });
    let header = [
        "split",
        "scenes",
        "tasks",
        "from",
        "P",
        "mean moves",
        "goals added",
    ];
    println!("{}", crate::results::table(header, rows));
    Ok(())
}

fn baseline(dir: &Path, policy: &str, split: &str, seed: u64, as_json: bool) -> Result<()> {
    let ds = Dataset::open(dir)?;
    let scenes = ds.load_split(split)?;
    let file = ds.load_tasks(split, &scenes)?;
    let experts: Vec<SceneExperts> = ds.experts(&scenes);
    let pairs: Vec<_> = scenes.iter().zip(&experts).collect();
    let results = match policy {
        "oracle" => episode::evaluate(&pairs, &file.tasks, seed, |_, e, _| {
            Box::new(episode::OraclePolicy::new(e))
        }),
        _ => episode::evaluate(&pairs, &file.tasks, seed, |_, _, s| {
            Box::new(episode::RandomPolicy::new(s))
        }),
    };
    let summary = Summary::of(&results);
    if as_json {
        let mut v = serde_json::to_value(&summary)?;
        v["policy"] = json!(policy);
        v["split"] = json!(split);
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!("{policy} on {split}: {} episodes", summary.overall.episodes);
        let per_scene = summary.per_scene.iter().map(|(s, m)| (s.as_str(), m));
        println!("{}", metrics_table(per_scene, &summary.overall));
    }
    Ok(())
}
