//! Pre-training a learned encoder's CNN on many homes' views, before it is frozen.
//!
//! The pooled encoder sees 8×8 block means of every channel: the layout of depth and
//! colour, no shapes. A CNN that sees the full image could tell more, but trained inside
//! the navigator on a CPU it costs a hundred times the pooled encoder's update, and trained
//! on a few homes it learns those homes. So it is trained first, alone, on targets the
//! benchmark has in every home, then frozen and cached per view (`PooledImages::
//! from_encoder`), where a navigation update never runs it.
//!
//! Each sample is a view v and a goal image g of the same home, drawn as the navigator's
//! expert-labelled states are (a goal, then a view within 40 actions of its success region,
//! 30% within 3), both through the CNN:
//! - **how far**: a head on [f(v), f(g), |f(v) − f(g)|, f(v) ⊙ f(g)] (the navigator's
//!   comparison fusion) classifies the actions from v to the goal's success region into
//!   [`DISTANCE_BUCKETS`]: the comparison the target checker and the controller make, learnt
//!   across hundreds of homes;
//! - **what is where**: a linear head on each image's feature predicts the share of every
//!   object class in each of [`BANDS`] vertical bands of its class mask (soft cross-entropy),
//!   so that the feature names the furniture in view and its bearing, which colour alone
//!   does not.
//!
//! Held-out homes (another dataset's test split) score the distance head's accuracy.

use std::path::PathBuf;
use std::time::Instant;

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use neonav_env::dataset::Dataset;
use neonav_env::expert::SceneExperts;
use neonav_env::rng::mix_seed;
use neonav_env::scene::{Modality, Scene};
use serde::{Deserialize, Serialize};

use crate::backbone::{self, BACKBONE_FORMAT, BackboneMeta};
use crate::config::BackboneConfig;
use crate::error::{ModelError, Result};
use crate::layers::encoder::Encoder;
use crate::network::{Mlp, MlpConfig};
use crate::training::rollouts::{Collector, RolloutConfig, Step};

/// Upper ends (inclusive) of the distance classes, in actions to the success region: 0 is
/// inside it; the last class holds everything farther than the one before.
pub const DISTANCE_BUCKETS: [u32; 6] = [0, 2, 5, 10, 20, u32::MAX];
/// Vertical bands of the class mask whose class shares the layout head predicts.
pub const BANDS: usize = 4;
/// Weight of the layout term beside the distance term.
const LAYOUT_WEIGHT: f64 = 1.0;
/// Share of samples whose view is within 3 actions of the goal's success region.
const NEAR_SHARE: f64 = 0.3;

/// What `neonav encoder train` is asked for.
#[derive(Debug, Clone)]
pub struct PretrainOptions {
    /// The dataset whose train split's homes the CNN learns from.
    pub data: PathBuf,
    /// Homes to score on (their test split): never trained on.
    pub eval_data: Option<PathBuf>,
    pub out: PathBuf,
    pub modality: Modality,
    pub backbone: BackboneConfig,
    /// Training homes to load (the first this many of the split; 0 for all).
    pub homes: usize,
    pub steps: u64,
    /// Samples (view and goal pairs) per update.
    pub batch: usize,
    pub learning_rate: f64,
    pub seed: u64,
    /// Held-out pairs scored at the end (and every `eval_every` updates; 0: at the end).
    pub eval_pairs: usize,
    pub eval_every: u64,
}

impl PretrainOptions {
    pub fn new(data: PathBuf, out: PathBuf) -> Self {
        Self {
            data,
            eval_data: None,
            out,
            modality: Modality::RgbD,
            backbone: BackboneConfig::new(),
            homes: 0,
            steps: 3000,
            batch: 64,
            learning_rate: 1e-3,
            seed: 0,
            eval_pairs: 2000,
            eval_every: 0,
        }
    }

    fn check(&self) -> Result<()> {
        if self.steps == 0 || self.batch == 0 {
            return Err(ModelError::Config(
                "steps and batch must be positive".into(),
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(ModelError::Config(format!(
                "learning_rate must be a positive number, got {}",
                self.learning_rate
            )));
        }
        if self.backbone.cnn_width == 0 || self.backbone.feature == 0 {
            return Err(ModelError::Config(
                "cnn_width and feature must be positive".into(),
            ));
        }
        Ok(())
    }
}

/// How the distance head does on pairs of homes it never saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PairScores {
    pub pairs: usize,
    /// Share of pairs whose distance class is the right one.
    pub accuracy: f64,
    /// Share within one class of the right one.
    pub within_one: f64,
    /// Share a classifier that always answers the commonest class would get.
    pub majority: f64,
    /// Mean of the distance term (cross-entropy, nats).
    pub distance_loss: f64,
    /// Mean of the layout term (soft cross-entropy, nats per band).
    pub layout_loss: f64,
}

/// One line of the run's progress.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PretrainProgress {
    pub step: u64,
    pub steps: u64,
    pub distance_loss: f64,
    pub layout_loss: f64,
    pub pairs_per_s: f64,
    pub held_out: Option<PairScores>,
}

/// What a finished run reports (also in `backbone.json`'s `trained`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PretrainReport {
    pub steps: u64,
    pub homes: usize,
    pub classes: usize,
    pub seconds: f64,
    pub held_out: Option<PairScores>,
    pub weights: PathBuf,
}

/// The CNN with its two pre-training heads (the heads are dropped when it is saved).
#[derive(Module, Debug)]
struct Pretrainer {
    cnn: Encoder,
    distance: Mlp,
    layout: Linear,
}

/// Homes with their images and experts, and the class list their masks index into.
struct Homes {
    scenes: Vec<Scene>,
    experts: Vec<SceneExperts>,
    /// The class names every home's masks index into (one list, checked on loading).
    class_names: Vec<String>,
}

impl Homes {
    fn classes(&self) -> usize {
        self.class_names.len()
    }

    fn side(&self) -> usize {
        self.scenes[0].observations.resolution.width as usize
    }

    fn load(dataset: &Dataset, split: &str, limit: usize, modality: Modality) -> Result<Self> {
        let names = dataset.split(split)?;
        let take = if limit == 0 {
            names.len()
        } else {
            limit.min(names.len())
        };
        let mut scenes = Vec::with_capacity(take);
        for name in &names[..take] {
            let scene = dataset.load_scene(name)?;
            if scene.model_input(0, modality).is_none() || scene.class_mask(0).is_none() {
                return Err(ModelError::Data(format!(
                    "home {} lacks the images ({modality:?}) or class masks the encoder learns from",
                    scene.name()
                )));
            }
            scenes.push(scene);
        }
        let Some(first) = scenes.first() else {
            return Err(ModelError::Data(format!(
                "{} has no homes in its {split} split",
                dataset.root.display()
            )));
        };
        let classes = first.meta.classes.clone();
        if classes.is_empty() {
            return Err(ModelError::Data(format!(
                "home {} names no object classes; the layout head needs them",
                first.name()
            )));
        }
        let resolution = first.observations.resolution;
        if resolution.width != resolution.height {
            return Err(ModelError::Data(format!(
                "home {} has {}×{} images; the CNN reads square ones",
                first.name(),
                resolution.width,
                resolution.height
            )));
        }
        if let Some(other) = scenes.iter().find(|s| s.meta.classes != classes) {
            return Err(ModelError::Data(format!(
                "homes {} and {} name their object classes differently; the layout head needs one list",
                first.name(),
                other.name()
            )));
        }
        if let Some(other) = scenes
            .iter()
            .find(|s| s.observations.resolution != resolution)
        {
            return Err(ModelError::Data(format!(
                "homes {} and {} have images of different sizes",
                first.name(),
                other.name()
            )));
        }
        Ok(Self {
            experts: dataset.experts(&scenes),
            class_names: classes,
            scenes,
        })
    }

    fn collector(
        &self,
        batch: usize,
        seed: u64,
        sampler: neonav_env::tasks::SamplerConfig,
    ) -> Result<Collector<'_>> {
        let config = RolloutConfig {
            segments: batch,
            segment_len: 1,
            expert_states: true,
            near_probability: Some(NEAR_SHARE),
            ..RolloutConfig::default()
        };
        Collector::new(
            self.scenes.iter().zip(&self.experts).collect(),
            sampler,
            config,
            seed,
        )
    }
}

/// The distance class of `distance` actions.
pub fn distance_bucket(distance: u32) -> usize {
    DISTANCE_BUCKETS
        .iter()
        .position(|&end| distance <= end)
        .unwrap_or(DISTANCE_BUCKETS.len() - 1)
}

/// The share of each class in each vertical band of a class mask (`side`×`side`, row
/// major), band-major: [BANDS × classes]. Ids past `classes` count as the last class.
pub fn band_shares(mask: &[u8], side: usize, classes: usize) -> Vec<f32> {
    let mut shares = vec![0f32; BANDS * classes];
    let band_width = side.div_ceil(BANDS);
    for (i, &id) in mask.iter().enumerate() {
        let band = ((i % side) / band_width).min(BANDS - 1);
        let class = (id as usize).min(classes - 1);
        shares[band * classes + class] += 1.0;
    }
    for band in shares.chunks_mut(classes) {
        let total: f32 = band.iter().sum();
        if total > 0.0 {
            band.iter_mut().for_each(|v| *v /= total);
        }
    }
    shares
}

/// A batch's tensors: the views then the goals as images, their distance classes and the
/// layout targets of every image.
struct PairBatch {
    images: Tensor<4>,
    buckets: Tensor<1, Int>,
    layouts: Tensor<2>,
    size: usize,
}

fn pair_batch(
    homes: &Homes,
    steps: &[Step],
    modality: Modality,
    device: &Device,
) -> Result<PairBatch> {
    let side = homes.side();
    let c = modality.channels();
    let mut pixels = Vec::with_capacity(2 * steps.len() * c * side * side);
    let mut layouts = Vec::with_capacity(2 * steps.len() * BANDS * homes.classes());
    let images = steps
        .iter()
        .map(|s| (s.scene, s.panorama[0]))
        .chain(steps.iter().map(|s| (s.scene, s.target_view)));
    for (scene, view) in images {
        let scene = &homes.scenes[scene];
        scene
            .model_input_into(view, modality, &mut pixels)
            .ok_or_else(|| ModelError::Data(format!("{} lacks images", scene.name())))?;
        let mask = scene
            .class_mask(view)
            .ok_or_else(|| ModelError::Data(format!("{} lacks class masks", scene.name())))?;
        layouts.extend(band_shares(mask, side, homes.classes()));
    }
    let n = steps.len();
    let buckets: Vec<i64> = steps
        .iter()
        .map(|s| distance_bucket(s.distance) as i64)
        .collect();
    Ok(PairBatch {
        images: Tensor::from_data(TensorData::new(pixels, [2 * n, c, side, side]), device),
        buckets: Tensor::from_data(TensorData::new(buckets, [n]), device),
        layouts: Tensor::from_data(
            TensorData::new(layouts, [2 * n * BANDS, homes.classes()]),
            device,
        ),
        size: n,
    })
}

impl Pretrainer {
    /// The distance logits [B, buckets] and the two terms of the loss.
    fn losses(&self, batch: &PairBatch, classes: usize) -> (Tensor<2>, Tensor<1>, Tensor<1>) {
        let feats = self.cnn.forward(batch.images.clone());
        let n = batch.size;
        let view = feats.clone().narrow(0, 0, n);
        let goal = feats.clone().narrow(0, n, n);
        let fused = Tensor::cat(
            vec![
                view.clone(),
                goal.clone(),
                (view.clone() - goal.clone()).abs(),
                view * goal,
            ],
            1,
        );
        let logits = self.distance.forward(fused);
        let picked = log_softmax(logits.clone(), 1)
            .gather(1, batch.buckets.clone().reshape([n, 1]))
            .reshape([n]);
        let distance = picked.mean().neg();
        let layout_logits = self.layout.forward(feats).reshape([2 * n * BANDS, classes]);
        let layout = (log_softmax(layout_logits, 1) * batch.layouts.clone())
            .sum_dim(1)
            .mean()
            .neg();
        (logits, distance, layout)
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

/// Scores the distance head on `pairs` pairs of `homes` (drawn with `seed`).
fn score(
    model: &Pretrainer,
    homes: &Homes,
    pairs: usize,
    sampler: neonav_env::tasks::SamplerConfig,
    seed: u64,
    modality: Modality,
    device: &Device,
) -> Result<PairScores> {
    const CHUNK: usize = 250;
    let mut collector = homes.collector(CHUNK, seed, sampler)?;
    let mut counts = vec![0usize; DISTANCE_BUCKETS.len()];
    let (mut right, mut near, mut done) = (0usize, 0usize, 0usize);
    let (mut distance_sum, mut layout_sum) = (0.0, 0.0);
    while done < pairs {
        let steps: Vec<Step> = collector
            .collect_states()?
            .into_iter()
            .flat_map(|s| s.steps)
            .take(pairs - done)
            .collect();
        let batch = pair_batch(homes, &steps, modality, device)?;
        let (logits, distance, layout) = model.losses(&batch, homes.classes());
        let predicted = logits
            .argmax(1)
            .into_data()
            .convert::<i64>()
            .try_into_vec::<i64>()
            .map_err(|e| ModelError::Data(format!("reading predictions: {e:?}")))?;
        for (s, p) in steps.iter().zip(predicted) {
            let truth = distance_bucket(s.distance);
            counts[truth] += 1;
            right += (p as usize == truth) as usize;
            near += ((p - truth as i64).abs() <= 1) as usize;
        }
        distance_sum += scalar(distance) * steps.len() as f64;
        layout_sum += scalar(layout) * steps.len() as f64;
        done += steps.len();
    }
    let n = done.max(1) as f64;
    Ok(PairScores {
        pairs: done,
        accuracy: right as f64 / n,
        within_one: near as f64 / n,
        majority: *counts.iter().max().unwrap_or(&0) as f64 / n,
        distance_loss: distance_sum / n,
        layout_loss: layout_sum / n,
    })
}

/// Trains the CNN, scores it on held-out homes and writes it to `opts.out`
/// (`crate::backbone`). `device` must have autodiff enabled.
pub fn pretrain(
    opts: &PretrainOptions,
    device: &Device,
    mut progress: impl FnMut(&PretrainProgress),
) -> Result<PretrainReport> {
    opts.check()?;
    // Refused before the training, not after it.
    backbone::refuse_existing(&opts.out)?;
    let started = Instant::now();
    let dataset = Dataset::open(&opts.data)?;
    let homes = Homes::load(&dataset, "train", opts.homes, opts.modality)?;
    let held_out = match &opts.eval_data {
        Some(dir) => {
            let eval = Dataset::open(dir)?;
            let homes_out = Homes::load(&eval, "test", 0, opts.modality)?;
            if homes_out.class_names != homes.class_names || homes_out.side() != homes.side() {
                return Err(ModelError::Data(format!(
                    "{}'s homes ({} object classes, {}-pixel images) are not like the training homes ({} classes, {} pixels): the heads read one class list and one image size",
                    dir.display(),
                    homes_out.classes(),
                    homes_out.side(),
                    homes.classes(),
                    homes.side()
                )));
            }
            Some((homes_out, eval.meta.sampler))
        }
        None => None,
    };
    // What the file will say of the CNN; `trained` is filled in at the end.
    let mut meta = BackboneMeta {
        format: BACKBONE_FORMAT.into(),
        backbone: opts.backbone,
        modality: opts.modality,
        image_size: homes.side(),
        trained: serde_json::Value::Null,
    };
    let feature = opts.backbone.feature;
    device.seed(mix_seed(&[opts.seed, u64::MAX]));
    let mut model = Pretrainer {
        cnn: meta.encoder_config()?.init(device),
        distance: MlpConfig::new(vec![4 * feature, feature, DISTANCE_BUCKETS.len()]).init(device),
        layout: crate::layers::init::linear(feature, BANDS * homes.classes(), device),
    };
    let mut optim = AdamConfig::new().init();
    let mut collector =
        homes.collector(opts.batch, mix_seed(&[opts.seed, 1]), dataset.meta.sampler)?;
    let plain = device.clone().without_autodiff();
    let held_out_scores = |model: &Pretrainer| -> Result<Option<PairScores>> {
        held_out
            .as_ref()
            .map(|(h, sampler)| {
                score(
                    &model.valid(),
                    h,
                    opts.eval_pairs,
                    *sampler,
                    mix_seed(&[opts.seed, 2]),
                    opts.modality,
                    &plain,
                )
            })
            .transpose()
    };
    let mut last_scores = None;
    for step in 1..=opts.steps {
        let span = tracing::info_span!("step", step);
        let _guard = span.enter();
        let tick = Instant::now();
        let steps: Vec<Step> = collector
            .collect_states()?
            .into_iter()
            .flat_map(|s| s.steps)
            .collect();
        let batch = pair_batch(&homes, &steps, opts.modality, device)?;
        if step == 1 {
            model.cnn.set_input_mean(&batch.images);
        }
        model.cnn.power_iteration();
        let (_, distance, layout) = model.losses(&batch, homes.classes());
        let total = distance.clone() + layout.clone() * LAYOUT_WEIGHT;
        let grads = GradientsParams::from_grads(total.backward(), &model);
        model = optim.step(opts.learning_rate, model, grads);
        let (distance, layout) = (scalar(distance), scalar(layout));
        if !(distance.is_finite() && layout.is_finite()) {
            return Err(ModelError::Data(format!(
                "the pre-training loss became {distance} + {layout} at step {step}"
            )));
        }
        // Timed before any held-out scoring, so that the rate is the training's.
        let pairs_per_s = steps.len() as f64 / tick.elapsed().as_secs_f64();
        let eval_due = step == opts.steps || (opts.eval_every > 0 && step % opts.eval_every == 0);
        let held = if eval_due {
            held_out_scores(&model)?
        } else {
            None
        };
        if held.is_some() {
            last_scores = held;
        }
        progress(&PretrainProgress {
            step,
            steps: opts.steps,
            distance_loss: distance,
            layout_loss: layout,
            pairs_per_s,
            held_out: held,
        });
    }
    let seconds = started.elapsed().as_secs_f64();
    let mut report = PretrainReport {
        steps: opts.steps,
        homes: homes.scenes.len(),
        classes: homes.classes(),
        seconds,
        held_out: last_scores,
        weights: PathBuf::new(),
    };
    meta.trained = serde_json::json!({
            "data": opts.data,
            "homes": report.homes,
            "steps": opts.steps,
            "batch": opts.batch,
            "learning_rate": opts.learning_rate,
            "seed": opts.seed,
            "seconds": seconds,
            "eval_data": opts.eval_data,
            "held_out": report.held_out,
    });
    report.weights = backbone::save(&opts.out, &model.cnn.valid(), &meta)?;
    Ok(report)
}
