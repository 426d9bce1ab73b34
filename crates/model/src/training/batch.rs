//! Turning labelled steps into tensors. Each distinct image of a batch (a view of a scene)
//! goes through the CNN once; samples index into the resulting feature rows.

use std::collections::HashMap;

use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use neonav_env::NUM_ACTIONS;
use neonav_env::reward::StepOutcome;
use neonav_env::scene::{Modality, Resolution, Scene};

use crate::config::NetworkConfig;
use crate::error::{ModelError, Result};
use crate::memory::{SegmentRows, Sequences};
use crate::training::loss::Labels;
use crate::training::rollouts::Step;

/// A batch ready for the network.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Distinct images, [U, C, S, S].
    pub images: Tensor<4>,
    /// Rows of `images` for the 4 panorama views of each sample, [B·4].
    pub views: Tensor<1, Int>,
    pub target: Tensor<1, Int>,
    pub next: Tensor<1, Int>,
    /// Rows of `images` from this one on are needed only as next views x_{t+1}, whose
    /// features only a generative variant's reconstruction reads: the others encode the
    /// rows before it alone.
    pub next_only_from: usize,
    /// One-hot previous action (zeros at an episode's first step), [B, 7].
    pub previous: Tensor<2>,
    /// One-hot label action, [B, 7].
    pub label_onehot: Tensor<2>,
    pub labels: Labels,
    pub size: usize,
    /// How the rows form segments of consecutive steps, for a network with memory
    /// (`None`: every row stands alone). Set only by `in_segments`, which checks that
    /// they cover the batch's rows.
    sequences: Option<Sequences>,
    /// What an actor-critic term reads of the segments (set with `sequences`).
    layout: Option<SegmentLayout>,
}

/// The rows of a batch read as segments of consecutive steps, with what an actor-critic
/// term needs of each step: how it turned out (for its reward), whether its episode goes
/// on to the next row, and the behaviour's probability of its executed move.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentLayout {
    pub lengths: Vec<usize>,
    pub outcomes: Vec<StepOutcome>,
    /// The next row continues this row's episode (false at a segment's last row).
    pub continues: Vec<bool>,
    pub behaviour: Vec<Option<f32>>,
    /// Executed action ids.
    pub executed: Vec<usize>,
}

impl Batch {
    /// The same batch on `device`: one device's numbers held against another's on equal
    /// inputs (the wgpu tests against flex). A batch read as segments is refused: its
    /// segment layout is built for one device (`in_segments` builds it again on another).
    pub fn to_device(&self, device: &Device) -> Result<Self> {
        if self.sequences.is_some() || self.layout.is_some() {
            return Err(ModelError::Data(
                "a batch read as segments moves by reading its segments again on the device".into(),
            ));
        }
        let labels = &self.labels;
        Ok(Batch {
            images: self.images.clone().to_device(device),
            views: self.views.clone().to_device(device),
            target: self.target.clone().to_device(device),
            next: self.next.clone().to_device(device),
            next_only_from: self.next_only_from,
            previous: self.previous.clone().to_device(device),
            label_onehot: self.label_onehot.clone().to_device(device),
            labels: Labels {
                action: labels.action.clone().to_device(device),
                collision: labels.collision.clone().to_device(device),
                stop: labels.stop.clone().to_device(device),
                row_weights: labels.row_weights.clone().map(|w| w.to_device(device)),
            },
            size: self.size,
            sequences: None,
            layout: None,
        })
    }

    /// The segments the rows form, when read as segments.
    pub fn sequences(&self) -> Option<&Sequences> {
        self.sequences.as_ref()
    }

    /// The segments' steps, when read as segments.
    pub fn layout(&self) -> Option<&SegmentLayout> {
        self.layout.as_ref()
    }

    /// The batch with its rows read as segments of `lengths` consecutive steps (in row
    /// order, as `steps` are); with a recurrent state's `memory_width`, each unrolled from
    /// its first step's stored state.
    ///
    /// With `burn_in` > 0 the first `burn_in` steps of each segment whose state was carried
    /// in, up to an episode start, weigh 0 in the loss (`burn_in_weights`).
    pub fn in_segments(
        mut self,
        steps: &[&Step],
        lengths: &[usize],
        memory_width: Option<usize>,
        burn_in: usize,
        device: &Device,
    ) -> Result<Self> {
        if lengths.iter().sum::<usize>() != steps.len() {
            return Err(ModelError::Data(format!(
                "segments of {} steps in all for a batch of {}",
                lengths.iter().sum::<usize>(),
                steps.len()
            )));
        }
        let starts: Vec<bool> = steps.iter().map(|s| s.episode_start).collect();
        let mut continues = Vec::with_capacity(steps.len());
        let mut segments = Vec::with_capacity(lengths.len());
        let mut first = 0;
        for &len in lengths {
            segments.push(SegmentRows {
                initial: steps.get(first).and_then(|s| s.memory.as_deref()),
                episode_starts: &starts[first..first + len],
            });
            continues
                .extend((first..first + len).map(|row| row + 1 < first + len && !starts[row + 1]));
            first += len;
        }
        if let Some(width) = memory_width {
            self.sequences = Some(Sequences::new(&segments, width, device)?);
        }
        if burn_in > 0 {
            let weights = burn_in_weights(&starts, lengths, burn_in);
            let n = weights.len();
            self.labels.row_weights =
                Some(Tensor::from_data(TensorData::new(weights, [n]), device));
        }
        self.layout = Some(SegmentLayout {
            lengths: lengths.to_vec(),
            outcomes: steps.iter().map(|s| s.outcome()).collect(),
            continues,
            behaviour: steps.iter().map(|s| s.behaviour).collect(),
            executed: steps.iter().map(|s| s.executed.id()).collect(),
        });
        Ok(self)
    }
}

impl Batch {
    /// The batch's rows read as segments of `lengths` steps, each unrolled from a zero
    /// state with no episode beginning inside: the shape of a recurrent update without the
    /// steps `in_segments` reads it from, for timing one (`bench train --recipe`).
    pub fn in_fresh_segments(
        mut self,
        lengths: &[usize],
        memory_width: usize,
        device: &Device,
    ) -> Result<Self> {
        if lengths.iter().sum::<usize>() != self.size {
            return Err(ModelError::Data(format!(
                "segments of {} steps in all for a batch of {}",
                lengths.iter().sum::<usize>(),
                self.size
            )));
        }
        let starts = vec![false; self.size];
        let mut segments = Vec::with_capacity(lengths.len());
        let mut first = 0;
        for &len in lengths {
            segments.push(SegmentRows {
                initial: None,
                episode_starts: &starts[first..first + len],
            });
            first += len;
        }
        self.sequences = Some(Sequences::new(&segments, memory_width, device)?);
        Ok(self)
    }
}

/// Each row's loss weight under a burn-in of `burn_in` steps: 0 for the first `burn_in`
/// rows of a segment, unless an episode starts at or before the row within the segment
/// (its state was then reset, not carried in, and needs no refreshing); 1 otherwise.
/// `episode_starts` has one entry per row, the segments of `lengths` in row order.
pub fn burn_in_weights(episode_starts: &[bool], lengths: &[usize], burn_in: usize) -> Vec<f32> {
    let mut weights = Vec::with_capacity(episode_starts.len());
    let mut first = 0;
    for &len in lengths {
        let mut reset = false;
        for (offset, &start) in episode_starts[first..first + len].iter().enumerate() {
            reset |= start;
            weights.push(if reset || offset >= burn_in { 1.0 } else { 0.0 });
        }
        first += len;
    }
    weights
}

pub fn one_hot(actions: impl Iterator<Item = Option<usize>>, device: &Device) -> Tensor<2> {
    let mut data = Vec::new();
    let mut n = 0;
    for a in actions {
        let mut row = [0f32; NUM_ACTIONS];
        if let Some(a) = a {
            row[a] = 1.0;
        }
        data.extend_from_slice(&row);
        n += 1;
    }
    Tensor::from_data(TensorData::new(data, [n, NUM_ACTIONS]), device)
}

/// Where a batch's images come from: a scene's views, or the observations a trajectory
/// shard carries. Steps name a source by index (`Step::scene`) and an image in it.
pub trait ImageSource {
    fn name(&self) -> &str;
    fn resolution(&self) -> Resolution;
    /// Channels of each image as `modality` reads it (a cache of encoder inputs may hold
    /// other than the modality's own).
    fn channels(&self, modality: Modality) -> usize {
        modality.channels()
    }
    /// Appends image `index`'s network input; `None` when it lacks the modality.
    fn model_input_into(&self, index: u32, modality: Modality, out: &mut Vec<f32>) -> Option<()>;
}

impl ImageSource for Scene {
    fn name(&self) -> &str {
        Scene::name(self)
    }
    fn resolution(&self) -> Resolution {
        self.observations.resolution
    }
    fn model_input_into(&self, index: u32, modality: Modality, out: &mut Vec<f32>) -> Option<()> {
        Scene::model_input_into(self, index, modality, out)
    }
}

/// Collects distinct images and hands out their row numbers.
struct ImageTable<'a, S: ImageSource> {
    scenes: &'a [&'a S],
    modality: Modality,
    rows: HashMap<(usize, u32), i64>,
    pixels: Vec<f32>,
}

impl<S: ImageSource> ImageTable<'_, S> {
    fn row(&mut self, scene: usize, view: u32) -> Result<i64> {
        if let Some(&r) = self.rows.get(&(scene, view)) {
            return Ok(r);
        }
        let s = self
            .scenes
            .get(scene)
            .ok_or_else(|| ModelError::Data(format!("scene index {scene} out of range")))?;
        s.model_input_into(view, self.modality, &mut self.pixels)
            .ok_or_else(|| {
                ModelError::Data(format!(
                    "scene {} has no images for modality {:?}",
                    s.name(),
                    self.modality
                ))
            })?;
        let r = self.rows.len() as i64;
        self.rows.insert((scene, view), r);
        Ok(r)
    }
}

pub fn make_batch<S: ImageSource>(
    steps: &[&Step],
    scenes: &[&S],
    modality: Modality,
    device: &Device,
) -> Result<Batch> {
    let first = scenes
        .first()
        .ok_or_else(|| ModelError::Data("no scenes".into()))?;
    let res = first.resolution();
    if res.width != res.height {
        return Err(ModelError::Data(format!(
            "images must be square, found {}×{}",
            res.width, res.height
        )));
    }
    let c = first.channels(modality);
    if scenes
        .iter()
        .any(|s| s.resolution() != res || s.channels(modality) != c)
    {
        return Err(ModelError::Data(
            "all scenes of a batch must share one resolution and channel count".into(),
        ));
    }
    let side = res.width as usize;
    let mut table = ImageTable {
        scenes,
        modality,
        rows: HashMap::new(),
        pixels: Vec::new(),
    };
    let (mut views, mut target) = (Vec::new(), Vec::new());
    for s in steps {
        for &v in &s.panorama {
            views.push(table.row(s.scene, v)?);
        }
        target.push(table.row(s.scene, s.target_view)?);
    }
    // Next views come last, so that the rows a non-generative variant encodes are a prefix.
    let next_only_from = table.rows.len();
    let next = steps
        .iter()
        .map(|s| table.row(s.scene, s.next_view))
        .collect::<Result<Vec<_>>>()?;
    let u = table.rows.len();
    let b = steps.len();
    let ints =
        |v: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(v.clone(), [v.len()]), device);
    let collision: Vec<f32> = steps
        .iter()
        .flat_map(|s| s.collision.map(|c| c as u8 as f32))
        .collect();
    Ok(Batch {
        images: Tensor::from_data(TensorData::new(table.pixels, [u, c, side, side]), device),
        views: ints(views),
        target: ints(target),
        next: ints(next),
        next_only_from,
        previous: one_hot(steps.iter().map(|s| s.previous.map(|a| a.id())), device),
        label_onehot: one_hot(steps.iter().map(|s| Some(s.label.id())), device),
        labels: Labels {
            row_weights: None,
            action: ints(steps.iter().map(|s| s.label.id() as i64).collect()),
            collision: Tensor::from_data(TensorData::new(collision, [b, NUM_ACTIONS]), device),
            stop: Tensor::from_data(
                TensorData::new(
                    steps
                        .iter()
                        .map(|s| s.stop as u8 as f32)
                        .collect::<Vec<_>>(),
                    [b],
                ),
                device,
            ),
        },
        size: b,
        sequences: None,
        layout: None,
    })
}

/// A batch of random inputs shaped like a training batch with 6 distinct images per sample
/// (4 views, target, next view) and fixed pseudo-random labels, as the PyTorch reference
/// benchmark builds one. For benchmarks and tests.
pub fn random_batch(cfg: &NetworkConfig, b: usize, device: &Device) -> Batch {
    random_batch_of_images(cfg.in_channels(), cfg.image_size, b, device)
}

/// `random_batch` with images of `channels` × `side` × `side`: for a pooled encoder's cached
/// inputs, `Encoder::frozen_width` channels of 1×1.
pub fn random_batch_of_images(channels: usize, side: usize, b: usize, device: &Device) -> Batch {
    let s = side;
    let ints =
        |v: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(v.clone(), [v.len()]), device);
    let labels: Vec<usize> = (0..b).map(|i| (i * 5 + 3) % NUM_ACTIONS).collect();
    let b64 = b as i64;
    Batch {
        images: Tensor::random([6 * b, channels, s, s], Distribution::Default, device),
        views: ints((0..4 * b64).collect()),
        target: ints((4 * b64..5 * b64).collect()),
        next: ints((5 * b64..6 * b64).collect()),
        next_only_from: 5 * b,
        previous: one_hot((0..b).map(|i| Some((i * 3) % NUM_ACTIONS)), device),
        label_onehot: one_hot(labels.iter().map(|&l| Some(l)), device),
        labels: Labels {
            row_weights: None,
            action: ints(labels.iter().map(|&l| l as i64).collect()),
            collision: Tensor::random([b, NUM_ACTIONS], Distribution::Bernoulli(0.3), device),
            stop: Tensor::from_data(
                TensorData::new(
                    labels
                        .iter()
                        .map(|&l| (l == NUM_ACTIONS - 1) as u8 as f32)
                        .collect::<Vec<_>>(),
                    [b],
                ),
                device,
            ),
        },
        size: b,
        sequences: None,
        layout: None,
    }
}
