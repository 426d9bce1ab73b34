//! A training run in one process: load the benchmark, roll out, update, checkpoint every
//! K updates, evaluate on the test split every E updates into `RUN/metrics.jsonl`, and
//! resume from the newest valid checkpoint.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::Device;
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::metrics::{Metrics, Summary};
use neonav_env::rng::mix_seed;
use neonav_env::scene::Scene;
use neonav_env::tasks::Task;
use serde::{Deserialize, Serialize};

use crate::acting::agent::Agent;
use crate::acting::evaluate::{Acting, evaluate_model_parallel};
use crate::checkpoint;
use crate::config::{NetworkConfig, Variant};
use crate::error::{ModelError, Result};
use crate::recipe::Recipe;
use crate::training::batch::{Batch, make_batch};
use crate::training::loss::LossTerms;
use crate::training::pooled::PooledImages;
use crate::training::rollouts::{Collector, Step};
use crate::training::trainer::Trainer;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainOptions {
    pub data: PathBuf,
    pub run: PathBuf,
    /// What the run learns (a resumed run keeps its checkpoint's network, loss and
    /// optimiser, and says where they differ).
    pub recipe: Recipe,
    /// Train until this many updates in total (a resumed run counts its earlier ones).
    pub steps: u64,
    pub checkpoint_every: u64,
    pub keep_checkpoints: usize,
    pub eval_every: u64,
    pub eval_tasks: usize,
    /// The dataset whose test split the evaluations during training use (absent: `data`).
    /// Validation homes go here, so that choosing a checkpoint never looks at test homes.
    #[serde(default)]
    pub eval_data: Option<PathBuf>,
    pub seed: u64,
    pub resume: bool,
    /// A fresh run starts from this checkpoint's weights (see `checkpoint::init_from`).
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    /// Roll out with the weights of this many updates ago rather than the newest, as a
    /// learner's workers act with a snapshot some versions old: what the service's policy
    /// lag costs, measured in one process with nothing else changed.
    #[serde(default)]
    pub acting_lag: u64,
}

impl TrainOptions {
    pub fn new(data: PathBuf, run: PathBuf) -> Self {
        Self {
            data,
            run,
            recipe: Recipe::default(),
            steps: 1000,
            checkpoint_every: 100,
            keep_checkpoints: 3,
            eval_every: 100,
            eval_tasks: 100,
            eval_data: None,
            seed: 0,
            resume: false,
            init_from: None,
            acting_lag: 0,
        }
    }
}

/// Where a checkpoint's `meta.json` keeps the recipe it was trained with (in `extra`).
pub const RECIPE_KEY: &str = "recipe";

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MetricsLine {
    pub step: u64,
    pub loss: LossTerms,
    pub grad_norm: f64,
    pub samples_per_s: f64,
    pub eval: Option<Metrics>,
    /// Wall-clock seconds since this process began the run (loading included); a resumed
    /// run counts from its restart.
    #[serde(default)]
    pub elapsed_s: f64,
}

/// What the caller hears after every update.
#[derive(Debug, Clone)]
pub struct Progress {
    pub step: u64,
    pub target_steps: u64,
    pub loss: LossTerms,
    pub samples_per_s: f64,
    pub eval: Option<Metrics>,
    pub checkpoint: Option<PathBuf>,
}

pub fn checkpoints_dir(run: &Path) -> PathBuf {
    run.join("checkpoints")
}

/// Evaluates an inference copy of `model` on the first `count` tasks, acting as `acting`
/// says (the recipe's settings, as `neonav eval` of its checkpoints acts).
pub fn quick_eval(
    model: &crate::NeoNav,
    device: &Device,
    modality: neonav_env::Modality,
    scenes: &[(&Scene, &SceneExperts)],
    tasks: &[Task],
    acting: Acting,
) -> Result<Metrics> {
    let results =
        evaluate_model_parallel(model, device, modality, scenes, tasks, acting, |_| Ok(()))?;
    Ok(Summary::of(&results).overall)
}

/// Checks that the train split's images (its first scene's, as every scene of a batch must
/// share one size) have the size `network` (from `preset`) takes.
pub fn check_dataset_fits(dataset: &Dataset, preset: &str, network: &NetworkConfig) -> Result<()> {
    let first = dataset
        .split("train")?
        .first()
        .ok_or_else(|| ModelError::Data("the train split is empty".into()))?;
    let res = neonav_env::io::load_scene_meta(&dataset.scene_dir(first))?.resolution;
    if res.width as usize != network.image_size || res.height as usize != network.image_size {
        return Err(ModelError::Config(format!(
            "preset {preset} expects {}×{} images but the dataset has {}×{} (generate it with --resolution {} or pick another preset)",
            network.image_size, network.image_size, res.width, res.height, network.image_size
        )));
    }
    Ok(())
}

/// Refuses, before any work, scenes that lack the images `modality` reads (a depth-only
/// dataset for an RGB model).
pub fn check_modality<'a>(
    scenes: impl IntoIterator<Item = &'a Scene>,
    modality: neonav_env::Modality,
) -> Result<()> {
    let mut pixels = Vec::new();
    for scene in scenes {
        pixels.clear();
        if scene.num_views() > 0 && scene.model_input_into(0, modality, &mut pixels).is_none() {
            return Err(ModelError::Data(format!(
                "scene {} has no images for modality {modality:?} (it was generated or imported without RGB); train with the depth modality or use a dataset with RGB images",
                scene.name()
            )));
        }
    }
    Ok(())
}

/// Trains `opts.recipe` on `opts.data` to `opts.steps` updates: each update's batch,
/// then an evaluation and a checkpoint when they are due, then a line of `metrics.jsonl`
/// and a call of `progress`.
pub fn train(
    opts: &TrainOptions,
    device: &Device,
    mut progress: impl FnMut(&Progress),
) -> Result<Trainer> {
    let recipe = &opts.recipe;
    if recipe.variant == Variant::Random {
        return Err(ModelError::Config("the random variant has nothing to train; evaluate it with `neonav eval --variant random`".into()));
    }
    let run_started = Instant::now();
    let network = recipe.network();
    network.validate()?;
    let mut data = RunData::load(opts, &network)?;
    // Checked before anything is written; a resumed run keeps its checkpoint's weights.
    recipe.check()?;
    let mut trainer = open_trainer(opts, &network, device)?;
    crate::training::trainer::warn_unless_kept(&trainer.optim_config, &recipe.optim);
    let plain = device.clone().without_autodiff();
    if network.backbone().is_some() {
        data.cache_backbone(&trainer.model.valid(), network.modality, &plain)?;
    }
    device.seed(mix_seed(&[opts.seed, trainer.step]));
    let test_pairs = data.test_pairs();
    // Rollout streams are seeded by the step, so a resumed run draws fresh tasks.
    let mut collector = Collector::new(
        data.train_pairs(),
        data.dataset.meta.sampler,
        recipe.rollout,
        mix_seed(&[opts.seed, trainer.step, 1]),
    )?;
    collector.record_behaviour(recipe.actor_critic.is_some());
    let images = BatchImages::of(&data, network.modality);
    let mut metrics = MetricsFile::open(&opts.run)?;
    // Inference copies of the last `acting_lag + 1` updates' weights, oldest first.
    let mut acting_weights = std::collections::VecDeque::new();

    while trainer.step < opts.steps {
        let span = tracing::info_span!("step", step = trainer.step + 1);
        let _guard = span.enter();
        let started = Instant::now();
        collector.set_update(trainer.step);
        // One update's states: expert-labelled states sampled around the goals, or rollouts
        // of a recent policy (an inference copy, on `plain`, reading the homes' pooled
        // images where the run keeps only those) relabelled by the expert.
        let segments = if recipe.rollout.expert_states {
            collector.collect_states()?
        } else {
            acting_weights.push_back(trainer.model.valid());
            while acting_weights.len() as u64 > opts.acting_lag + 1 {
                acting_weights.pop_front();
            }
            let seed = mix_seed(&[opts.seed, trainer.step, 2]);
            let mut agent = Agent::new(&acting_weights[0], &plain, network.modality, seed, false)?
                .with_pooled_images(&data.pooled);
            collector.collect(&mut agent)?
        };
        let steps: Vec<&Step> = segments.iter().flat_map(|s| s.steps.iter()).collect();
        let lengths: Vec<usize> = segments.iter().map(|s| s.steps.len()).collect();
        let batch = images.batch(&steps, device)?.in_segments(
            &steps,
            &lengths,
            network.memory_width(),
            recipe.rollout.burn_in,
            device,
        )?;
        let stats = trainer.update(&batch)?;
        let samples_per_s = steps.len() as f64 / started.elapsed().as_secs_f64();
        if !stats.loss.total.is_finite() {
            return Err(ModelError::Data(format!(
                "the loss became {} at step {}",
                stats.loss.total, trainer.step
            )));
        }
        let (step, last) = (trainer.step, opts.steps);
        // An evaluation every `eval_every` updates and after the last (none with 0); a
        // checkpoint every `checkpoint_every` and always after the last.
        let eval_due = opts.eval_every > 0 && (step % opts.eval_every == 0 || step == last);
        let eval = eval_due
            .then(|| {
                let model = trainer.model.valid();
                quick_eval(
                    &model,
                    &plain,
                    network.modality,
                    &test_pairs,
                    &data.eval_tasks,
                    trainer.acting.acting(opts.seed),
                )
            })
            .transpose()?;
        let checkpoint_due =
            (opts.checkpoint_every > 0 && step % opts.checkpoint_every == 0) || step == last;
        let checkpoint = checkpoint_due
            .then(|| save_checkpoint(opts, &trainer))
            .transpose()?;
        metrics.append(&MetricsLine {
            step: trainer.step,
            loss: stats.loss,
            grad_norm: stats.grad_norm,
            samples_per_s,
            eval,
            elapsed_s: run_started.elapsed().as_secs_f64(),
        })?;
        progress(&Progress {
            step: trainer.step,
            target_steps: opts.steps,
            loss: stats.loss,
            samples_per_s,
            eval,
            checkpoint,
        });
    }
    Ok(trainer)
}

/// What a run reads, checked against its network before training starts: the training
/// homes (and their pooled images for a pooled encoder), and the homes and tasks of its
/// evaluations.
struct RunData {
    dataset: Dataset,
    train_scenes: Vec<Scene>,
    pooled: Vec<PooledImages>,
    train_experts: Vec<SceneExperts>,
    test_scenes: Vec<Scene>,
    test_experts: Vec<SceneExperts>,
    eval_tasks: Vec<Task>,
}

impl RunData {
    fn train_pairs(&self) -> Vec<(&Scene, &SceneExperts)> {
        self.train_scenes.iter().zip(&self.train_experts).collect()
    }

    fn test_pairs(&self) -> Vec<(&Scene, &SceneExperts)> {
        self.test_scenes.iter().zip(&self.test_experts).collect()
    }

    /// Replaces the training homes' images by every view's fixed encoder input (the pooled
    /// grid and the frozen backbone's features, `PooledImages::from_encoder`), computed
    /// once here with the run's own backbone, so that no update runs its convolutions.
    fn cache_backbone(
        &mut self,
        model: &crate::network::NeoNav,
        modality: neonav_env::Modality,
        device: &Device,
    ) -> Result<()> {
        let started = Instant::now();
        self.pooled.clear();
        // The homes were kept without their images; each is read again, one at a time.
        for kept in &self.train_scenes {
            let scene = self.dataset.load_scene(kept.name())?;
            self.pooled.push(PooledImages::from_encoder(
                &scene, modality, &model.phi, device,
            )?);
        }
        tracing::info!(
            homes = self.pooled.len(),
            seconds = started.elapsed().as_secs_f64(),
            "backbone features cached"
        );
        Ok(())
    }

    fn load(opts: &TrainOptions, network: &NetworkConfig) -> Result<Self> {
        let dataset = Dataset::open(&opts.data)?;
        check_dataset_fits(&dataset, opts.recipe.preset.as_str(), network)?;
        let eval_dataset = match &opts.eval_data {
            Some(dir) => Dataset::open(dir)?,
            None => dataset.clone(),
        };
        let test_scenes = eval_dataset.load_split("test")?;
        let mut test_file = eval_dataset.load_tasks("test", &test_scenes)?;
        check_modality(&test_scenes, network.modality)?;
        let (train_scenes, pooled) = load_training_scenes(&dataset, network)?;
        if train_scenes.iter().any(|s| s.meta.placeholder_images) {
            tracing::warn!(
                "some training scenes have blank stand-in images (imported from AVD's metadata \
                 alone): the policy will learn from nothing"
            );
        }
        test_file.tasks.truncate(opts.eval_tasks);
        Ok(Self {
            train_experts: dataset.experts(&train_scenes),
            test_experts: eval_dataset.experts(&test_scenes),
            dataset,
            train_scenes,
            pooled,
            test_scenes,
            eval_tasks: test_file.tasks,
        })
    }
}

/// The trainer a run starts from: its newest valid checkpoint when resuming, else the
/// weights of `opts.init_from` or a fresh seeded network. Checkpoints already in a run
/// that does not resume are an error, so that nothing is overwritten by accident.
fn open_trainer(opts: &TrainOptions, network: &NetworkConfig, device: &Device) -> Result<Trainer> {
    let recipe = &opts.recipe;
    let weights = recipe.loss_config()?;
    std::fs::create_dir_all(&opts.run).map_err(|e| ModelError::io(&opts.run, e))?;
    // The run's recipe says how its checkpoints' agents act, resumed or not.
    let with_recipes_acting = |mut trainer: Trainer| {
        trainer.acting = recipe.acting();
        trainer
    };
    match (
        opts.resume,
        checkpoint::latest_valid(&checkpoints_dir(&opts.run))?,
    ) {
        (true, Some((dir, meta))) => checkpoint::resume_matching(&dir, &meta, network, device),
        (false, Some((dir, _))) => Err(ModelError::Config(format!(
            "{} already holds checkpoints ({}); pass --resume to continue or choose another run directory",
            opts.run.display(),
            dir.display()
        ))),
        (_, None) => match &opts.init_from {
            Some(dir) => checkpoint::init_from(dir, network, weights, recipe.optim, device),
            None => recipe.fresh_trainer(network, device, opts.seed),
        },
    }
    .map(with_recipes_acting)
}

/// Writes the trainer's checkpoint, with the recipe and the run's data and seed in its
/// `extra`, and keeps the newest `opts.keep_checkpoints`.
fn save_checkpoint(opts: &TrainOptions, trainer: &Trainer) -> Result<PathBuf> {
    let recipe = &opts.recipe;
    let mut extra = serde_json::json!({
        "data": opts.data,
        "seed": opts.seed,
        "rollout": recipe.rollout,
    });
    extra[RECIPE_KEY] = serde_json::json!(recipe);
    let root = checkpoints_dir(&opts.run);
    let dir = checkpoint::save(&root, trainer, recipe.preset.as_str(), extra)?;
    checkpoint::prune(&root, opts.keep_checkpoints.max(1))?;
    tracing::info!(checkpoint = %dir.display(), "checkpoint written");
    Ok(dir)
}

/// Where a batch's images come from: the pooled images of a pooled encoder, else the scenes.
struct BatchImages<'a> {
    scenes: Vec<&'a Scene>,
    pooled: Vec<&'a PooledImages>,
    modality: neonav_env::Modality,
}

impl<'a> BatchImages<'a> {
    fn of(data: &'a RunData, modality: neonav_env::Modality) -> Self {
        Self {
            scenes: data.train_scenes.iter().collect(),
            pooled: data.pooled.iter().collect(),
            modality,
        }
    }

    fn batch(&self, steps: &[&Step], device: &Device) -> Result<Batch> {
        match self.pooled.is_empty() {
            true => make_batch(steps, &self.scenes, self.modality, device),
            false => make_batch(steps, &self.pooled, self.modality, device),
        }
    }
}

/// `RUN/metrics.jsonl`, appended to line by line (a resumed run adds to it).
struct MetricsFile {
    path: PathBuf,
    file: std::fs::File,
}

impl MetricsFile {
    fn open(run: &Path) -> Result<Self> {
        let path = run.join("metrics.jsonl");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| ModelError::io(&path, e))?;
        Ok(Self { path, file })
    }

    fn append(&mut self, line: &MetricsLine) -> Result<()> {
        let mut json = serde_json::to_vec(line).map_err(|e| ModelError::Data(e.to_string()))?;
        json.push(b'\n');
        self.file
            .write_all(&json)
            .map_err(|e| ModelError::io(&self.path, e))
    }
}

/// The train split's scenes. For a pooled encoder also their pooled images, with the
/// scenes' own images dropped as each is loaded: hundreds of homes then fit in memory (the
/// expert-state sampler needs only their graphs).
fn load_training_scenes(
    dataset: &Dataset,
    network: &NetworkConfig,
) -> Result<(Vec<Scene>, Vec<PooledImages>)> {
    if network.backbone().is_some() {
        // Its features are cached once the run's weights are known (`cache_backbone`).
        let mut scenes = Vec::new();
        for name in dataset.split("train")? {
            let scene = dataset.load_scene(name)?;
            check_modality(std::iter::once(&scene), network.modality)?;
            scenes.push(scene.without_images());
        }
        return Ok((scenes, Vec::new()));
    }
    let Some(grid) = network.pooled() else {
        let scenes = dataset.load_split("train")?;
        check_modality(&scenes, network.modality)?;
        return Ok((scenes, Vec::new()));
    };
    let mut scenes = Vec::new();
    let mut pooled = Vec::new();
    for name in dataset.split("train")? {
        let scene = dataset.load_scene(name)?;
        check_modality(std::iter::once(&scene), network.modality)?;
        pooled.push(PooledImages::from_scene(&scene, network.modality, grid)?);
        scenes.push(scene.without_images());
    }
    Ok((scenes, pooled))
}
