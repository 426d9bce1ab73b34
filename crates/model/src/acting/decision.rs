//! A decision from cached features on the CPU, as an agent makes one at every step.
//!
//! Through burn a decision is some thirty tensor operations on one row each: every product
//! runs on one thread and each operation pays its own dispatch and allocation, while the
//! work itself is reading the heads' weights once (about 30 MB in the `paper` preset).
//! `DecisionPlan` holds those weights packed output-major (each output's weights
//! contiguous) and runs the heads as dot products over plain slices: large layers split
//! their outputs over the threads, and the target checker runs beside the controller's
//! chain. Two parts of the controller's first layer are taken out of the decision, as the
//! fusion's first layer is: the current view's (cached per view by the agent, see
//! `NeoNav::controller_view_part`) and the previous action's (one of eight rows, kept
//! here with the bias).
//!
//! The numbers are those of `NeoNav::act_from_parts` up to the order of additions (tested).

use burn::nn::Linear;
use burn::tensor::Tensor;
use neonav_env::NUM_ACTIONS;

use crate::config::{Fusion, LatentStd, Variant};
use crate::error::{ModelError, Result};
use crate::layers::linear::transposed_product;
use crate::network::{Mlp, NeoNav};

/// Layers with at least this many weights split their outputs over the threads; below it
/// waking a second thread costs more than reading the weights on one.
const PARALLEL_WEIGHTS: usize = 1 << 18;

/// A dense layer, weights [outputs][inputs].
#[derive(Debug, Clone)]
struct Dense {
    weight: Vec<f32>,
    bias: Vec<f32>,
    inputs: usize,
}

fn values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| ModelError::Data(format!("reading weights: {e:?}")))
}

impl Dense {
    /// Rows `inputs` of a burn `Linear`'s [in, out] weight, transposed; with its bias when
    /// `with_bias`.
    fn from_linear_rows(
        layer: &Linear,
        inputs: std::ops::Range<usize>,
        with_bias: bool,
    ) -> Result<Self> {
        let [_, outputs] = layer.weight.dims();
        let n = inputs.len();
        let w = values(layer.weight.val().narrow(0, inputs.start, n))?;
        let mut weight = vec![0.0f32; n * outputs];
        for (i, row) in w.chunks_exact(outputs).enumerate() {
            for (o, v) in row.iter().enumerate() {
                weight[o * n + i] = *v;
            }
        }
        let bias = match (&layer.bias, with_bias) {
            (Some(b), true) => values(b.val())?,
            _ => vec![0.0; outputs],
        };
        Ok(Self {
            weight,
            bias,
            inputs: n,
        })
    }

    fn from_linear(layer: &Linear) -> Result<Self> {
        let [inputs, _] = layer.weight.dims();
        Self::from_linear_rows(layer, 0..inputs, true)
    }

    fn outputs(&self) -> usize {
        self.bias.len()
    }

    /// x [rows, inputs] → [rows, outputs], with ReLU when `relu`.
    fn forward(&self, x: &[f32], relu: bool) -> Vec<f32> {
        let outputs = self.outputs();
        let rows = x.len() / self.inputs.max(1);
        let parallel = self.weight.len() >= PARALLEL_WEIGHTS && rayon::current_num_threads() > 1;
        let mut y = transposed_product(x, &self.weight, [rows, self.inputs, outputs], parallel);
        for row in y.chunks_exact_mut(outputs.max(1)) {
            for (v, b) in row.iter_mut().zip(&self.bias) {
                *v += b;
                if relu {
                    *v = v.max(0.0);
                }
            }
        }
        y
    }
}

/// Dense layers with ReLU between them (and after the last when `relu_last`), as `Mlp`.
#[derive(Debug, Clone)]
struct Chain {
    layers: Vec<Dense>,
    relu_last: bool,
}

impl Chain {
    fn from_layers(layers: &[Linear], relu_last: bool) -> Result<Self> {
        Ok(Self {
            layers: layers
                .iter()
                .map(Dense::from_linear)
                .collect::<Result<_>>()?,
            relu_last,
        })
    }

    fn from_mlp(mlp: &Mlp, relu_last: bool) -> Result<Self> {
        Self::from_layers(&mlp.layers, relu_last)
    }

    fn forward(&self, mut x: Vec<f32>) -> Vec<f32> {
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x, i + 1 < n || self.relu_last);
        }
        x
    }
}

/// The posterior's Gaussian head and the decoder: xx → x̂.
#[derive(Debug, Clone)]
struct Imagination {
    body: Chain,
    mu: Dense,
    s: Dense,
    decoder: Chain,
    latent_std: LatentStd,
}

/// What the controller's first layer takes besides the current view's part.
#[derive(Debug, Clone)]
enum ControllerMiddle {
    /// `ours` and the other generative variants: the imagined next feature x̂.
    Imagined(Imagination),
    /// `no-vg`: ReLU of a projection of the fused feature.
    Projected(Dense),
}

/// The controller's inputs as its first layer sees them.
#[derive(Debug, Clone)]
enum ControllerInput {
    /// [φ(current), middle, ReLU(embedding(previous))]: the middle part's weights, and per
    /// previous action (none, then the seven actions) its part plus the bias.
    Split {
        middle: Box<ControllerMiddle>,
        middle_weights: Dense,
        previous_rows: Vec<Vec<f32>>,
    },
    /// `td-a3c-il`: the fused feature xx alone, through the whole first layer.
    Fused,
}

/// The recurrent cell packed for one step at a time (see `crate::layers::gru`).
#[derive(Debug, Clone)]
struct MemoryPlan {
    /// [xx, one-hot previous] → the gates' input parts [r, z, n].
    input: Dense,
    /// h → the gates' hidden parts [r, z, n].
    hidden: Dense,
    /// The controller's first-layer rows that read the state (none for `td-a3c-il`, whose
    /// controller takes [xx, h] whole).
    controller_rows: Option<Dense>,
}

impl MemoryPlan {
    fn of(model: &NeoNav) -> Result<Option<Self>> {
        let Some(cell) = &model.memory else {
            return Ok(None);
        };
        let f = model.feature;
        let controller_rows = match model.variant {
            Variant::TdA3cIl => None,
            _ => Some(Dense::from_linear_rows(
                first_controller_layer(model)?,
                3 * f..4 * f,
                false,
            )?),
        };
        Ok(Some(Self {
            input: Dense::from_linear(&cell.input)?,
            hidden: Dense::from_linear(&cell.hidden)?,
            controller_rows,
        }))
    }

    fn size(&self) -> usize {
        self.hidden.inputs
    }

    /// The state after a step from `state` (`None`: zeros) with fused feature `xx` and the
    /// previous action.
    fn step(&self, xx: &[f32], previous: Option<usize>, state: Option<&[f32]>) -> Vec<f32> {
        let n = self.size();
        let zeros;
        let h = match state {
            Some(h) => h,
            None => {
                zeros = vec![0.0f32; n];
                &zeros
            }
        };
        let mut x = Vec::with_capacity(xx.len() + NUM_ACTIONS);
        x.extend_from_slice(xx);
        x.extend((0..NUM_ACTIONS).map(|a| (Some(a) == previous) as u8 as f32));
        let gi = self.input.forward(&x, false);
        let gh = self.hidden.forward(h, false);
        let sigmoid = |v: f32| 1.0 / (1.0 + (-v).exp());
        (0..n)
            .map(|k| {
                let r = sigmoid(gi[k] + gh[k]);
                let z = sigmoid(gi[n + k] + gh[n + k]);
                let candidate = (gi[2 * n + k] + r * gh[2 * n + k]).tanh();
                candidate + z * (h[k] - candidate)
            })
            .collect()
    }
}

/// The heads of one network, packed for decisions on the CPU.
#[derive(Debug, Clone)]
pub struct DecisionPlan {
    feature: usize,
    /// Weights of the largest layer.
    largest_layer: usize,
    fuse2: Dense,
    input: ControllerInput,
    /// The controller's layers after what `input` holds of its first one (all of them for
    /// `td-a3c-il`).
    controller: Chain,
    target_check: Option<Chain>,
    /// The fusion's whole first layer, for `Fusion::Compare`, which cannot be split into
    /// cached view and target parts (see `NeoNav::fuse_view_part`).
    compare_fuse1: Option<Dense>,
    /// The recurrent cell, for a network with memory.
    memory: Option<MemoryPlan>,
}

/// The fusion's first-layer input for each of `views` (φ, `feature` values each) against
/// `target`: [v, g] per view, or [v, g, |v − g|, v ⊙ g] with `Fusion::Compare`.
pub fn fusion_input(fusion: Fusion, views: &[f32], target: &[f32]) -> Vec<f32> {
    let f = target.len();
    let mut out = Vec::with_capacity(views.len() / f.max(1) * fusion.width() * f);
    for view in views.chunks_exact(f.max(1)) {
        out.extend_from_slice(view);
        out.extend_from_slice(target);
        if fusion == Fusion::Compare {
            out.extend(view.iter().zip(target).map(|(v, g)| (v - g).abs()));
            out.extend(view.iter().zip(target).map(|(v, g)| v * g));
        }
    }
    out
}

/// What one decision gives: controller logits [7] and target-checker logits [2].
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub logits: Vec<f32>,
    pub target_check: Option<Vec<f32>>,
    /// The recurrent state after this step, for a network with memory.
    pub memory: Option<Vec<f32>>,
}

/// The controller's first layer, which the plans split by the part of the input each
/// block of its rows reads.
fn first_controller_layer(model: &NeoNav) -> Result<&Linear> {
    model
        .controller
        .layers
        .first()
        .ok_or_else(|| ModelError::Config("the controller has no layers".into()))
}

impl ControllerInput {
    /// How the controller's first layer is fed: whole (`td-a3c-il`), or in parts whose
    /// previous-action rows are precomputed, one per action and one for none.
    fn of(model: &NeoNav) -> Result<Self> {
        let f = model.feature;
        Ok(match model.variant {
            Variant::TdA3cIl => ControllerInput::Fused,
            _ => {
                let first = first_controller_layer(model)?;
                let middle = match (&model.posterior, &model.decoder, &model.fused_projection) {
                    (Some(posterior), Some(decoder), _) => {
                        ControllerMiddle::Imagined(Imagination {
                            body: Chain::from_mlp(&posterior.body, true)?,
                            mu: Dense::from_linear(&posterior.mu)?,
                            s: Dense::from_linear(&posterior.s)?,
                            decoder: Chain::from_mlp(decoder, true)?,
                            latent_std: model.latent_std,
                        })
                    }
                    (_, _, Some(projection)) => {
                        ControllerMiddle::Projected(Dense::from_linear(projection)?)
                    }
                    _ => {
                        return Err(ModelError::Config(format!(
                            "variant {} has neither a generative module nor a projection",
                            model.variant
                        )));
                    }
                };
                let embedding = model.previous_embedding.as_ref().ok_or_else(|| {
                    ModelError::Config(format!(
                        "variant {} lacks the previous-action embedding",
                        model.variant
                    ))
                })?;
                let previous_weights = Dense::from_linear_rows(first, 2 * f..3 * f, true)?;
                let embedding = Dense::from_linear(embedding)?;
                let previous_rows = (0..=NUM_ACTIONS)
                    .map(|a| {
                        let mut one_hot = vec![0.0f32; NUM_ACTIONS];
                        if a > 0 {
                            one_hot[a - 1] = 1.0;
                        }
                        previous_weights.forward(&embedding.forward(&one_hot, true), false)
                    })
                    .collect();
                ControllerInput::Split {
                    middle: Box::new(middle),
                    middle_weights: Dense::from_linear_rows(first, f..2 * f, false)?,
                    previous_rows,
                }
            }
        })
    }
}

impl DecisionPlan {
    /// Packs `model`'s heads (weights read once; call again after they change).
    pub fn new(model: &NeoNav) -> Result<Self> {
        let f = model.feature;
        let input = ControllerInput::of(model)?;
        let controller_layers = match input {
            ControllerInput::Fused => &model.controller.layers[..],
            ControllerInput::Split { .. } => &model.controller.layers[1..],
        };
        let controller = Chain::from_layers(controller_layers, false)?;
        let target_check = model
            .target_check
            .as_ref()
            .map(|m| Chain::from_mlp(m, false))
            .transpose()?;
        let fuse2 = Dense::from_linear(&model.fuse2)?;
        let mut layers: Vec<&Dense> = vec![&fuse2];
        layers.extend(&controller.layers);
        layers.extend(target_check.iter().flat_map(|c| &c.layers));
        if let ControllerInput::Split {
            middle,
            middle_weights,
            ..
        } = &input
        {
            layers.push(middle_weights);
            match middle.as_ref() {
                ControllerMiddle::Imagined(im) => {
                    layers.extend(&im.body.layers);
                    layers.extend([&im.mu, &im.s]);
                    layers.extend(&im.decoder.layers);
                }
                ControllerMiddle::Projected(p) => layers.push(p),
            }
        }
        let compare_fuse1 = (model.fusion == Fusion::Compare)
            .then(|| Dense::from_linear(&model.fuse1))
            .transpose()?;
        layers.extend(&compare_fuse1);
        let memory = MemoryPlan::of(model)?;
        if let Some(m) = &memory {
            layers.extend([&m.input, &m.hidden]);
            layers.extend(&m.controller_rows);
        }
        let largest_layer = layers.iter().map(|l| l.weight.len()).max().unwrap_or(0);
        Ok(Self {
            feature: f,
            largest_layer,
            fuse2,
            input,
            controller,
            target_check,
            compare_fuse1,
            memory,
        })
    }

    /// The width of the recurrent state a step takes and gives (`None`: no memory).
    pub fn memory_size(&self) -> Option<usize> {
        self.memory.as_ref().map(MemoryPlan::size)
    }

    /// fc1's output for the four views [4F] against the target [F] (before its ReLU), for a
    /// plan of `Fusion::Compare`; `None` for the concatenation, whose parts an agent caches.
    pub fn compare_first_layer(&self, views: &[f32], target: &[f32]) -> Option<Vec<f32>> {
        let dense = self.compare_fuse1.as_ref()?;
        Some(dense.forward(&fusion_input(Fusion::Compare, views, target), false))
    }

    /// Whether the controller's first layer takes the current view's part from the agent's
    /// cache (`NeoNav::controller_view_part`).
    pub fn uses_controller_view_part(&self) -> bool {
        matches!(self.input, ControllerInput::Split { .. })
    }

    /// One decision. `fuse_first_layer` is fc1's output for the four views [4F] (before its
    /// ReLU), `controller_view_part` the current view's part of the controller's first layer
    /// [2F] (ignored by `td-a3c-il`), `eps` the posterior's noise [F].
    pub fn decide(
        &self,
        fuse_first_layer: &[f32],
        controller_view_part: &[f32],
        previous: Option<usize>,
        eps: &[f32],
    ) -> Result<Decision> {
        self.step(fuse_first_layer, controller_view_part, previous, eps, None)
    }

    /// `decide` for one step of an episode, the recurrent state continuing from `state`
    /// (`None`: an episode's first step, zeros); `Decision::memory` is the state after it.
    /// A plan without memory ignores `state`.
    pub fn step(
        &self,
        fuse_first_layer: &[f32],
        controller_view_part: &[f32],
        previous: Option<usize>,
        eps: &[f32],
        state: Option<&[f32]>,
    ) -> Result<Decision> {
        let f = self.feature;
        if fuse_first_layer.len() != 4 * f || eps.len() != f {
            return Err(ModelError::Data(format!(
                "a decision takes 4×{f} fusion values and {f} noise values, got {} and {}",
                fuse_first_layer.len(),
                eps.len()
            )));
        }
        if let (Some(memory), Some(state)) = (&self.memory, state)
            && state.len() != memory.size()
        {
            return Err(ModelError::Data(format!(
                "a recurrent state of {} values for a memory of {}",
                state.len(),
                memory.size()
            )));
        }
        let body = || {
            let relu_first: Vec<f32> = fuse_first_layer.iter().map(|v| v.max(0.0)).collect();
            let h = self.fuse2.forward(&relu_first, true);
            // xx = [h_90, h_180, h_270, h_0].
            let mut xx = Vec::with_capacity(4 * f);
            xx.extend_from_slice(&h[f..]);
            xx.extend_from_slice(&h[..f]);
            let target_check = || {
                self.target_check
                    .as_ref()
                    .map(|chain| chain.forward(xx.clone()))
            };
            let memory = self.memory.as_ref().map(|m| m.step(&xx, previous, state));
            let logits = || {
                self.controller_logits(&xx, controller_view_part, previous, eps, memory.as_deref())
            };
            let (target_check, logits) = both(self.parallel(), target_check, logits);
            Ok(Decision {
                logits: logits?,
                target_check,
                memory,
            })
        };
        // With threads the whole decision runs on the pool: a caller outside it hands over
        // once, not once per layer (each hand-over wakes a thread, tens of microseconds).
        if self.parallel() {
            rayon::scope(|_| body())
        } else {
            body()
        }
    }

    /// Whether some layer is large enough to split over the threads.
    fn parallel(&self) -> bool {
        self.largest_layer >= PARALLEL_WEIGHTS && rayon::current_num_threads() > 1
    }

    fn controller_logits(
        &self,
        xx: &[f32],
        view_part: &[f32],
        previous: Option<usize>,
        eps: &[f32],
        memory: Option<&[f32]>,
    ) -> Result<Vec<f32>> {
        let ControllerInput::Split {
            middle,
            middle_weights,
            previous_rows,
        } = &self.input
        else {
            let mut input = xx.to_vec();
            input.extend_from_slice(memory.unwrap_or_default());
            return Ok(self.controller.forward(input));
        };
        let middle = match middle.as_ref() {
            ControllerMiddle::Imagined(im) => {
                let q = im.body.forward(xx.to_vec());
                let mu = im.mu.forward(&q, false);
                let s = im.s.forward(&q, false);
                let z: Vec<f32> = mu
                    .iter()
                    .zip(&s)
                    .zip(eps)
                    .map(|((m, s), e)| m + im.latent_std.std(softplus(*s)) * e)
                    .collect();
                im.decoder.forward(z)
            }
            ControllerMiddle::Projected(projection) => projection.forward(xx, true),
        };
        let row = previous.map_or(0, |a| a + 1);
        let previous_part = previous_rows
            .get(row)
            .ok_or_else(|| ModelError::Data(format!("previous action {row} is out of range")))?;
        if view_part.len() != previous_part.len() {
            return Err(ModelError::Data(format!(
                "the controller's view part has {} values, expected {}",
                view_part.len(),
                previous_part.len()
            )));
        }
        let mut first = middle_weights.forward(&middle, false);
        let memory_part = self
            .memory
            .as_ref()
            .and_then(|m| m.controller_rows.as_ref())
            .zip(memory)
            .map(|(rows, state)| rows.forward(state, false));
        if let Some(part) = &memory_part {
            for (v, m) in first.iter_mut().zip(part) {
                *v += m;
            }
        }
        for ((v, c), p) in first.iter_mut().zip(view_part).zip(previous_part) {
            *v = (*v + c + p).max(0.0);
        }
        Ok(self.controller.forward(first))
    }
}

/// What a decision from fresh CNN features runs around a [`DecisionPlan`]: the fusion's
/// first layer over the four views and the target, the current view's part of the
/// controller's first layer, and the collision head. An agent with a cache has the first two
/// per view already and skips the collision head; a robot that sees new images at every
/// step has no cache, and the reference's forward (what `bench act` times as a full
/// decision) runs every head.
#[derive(Debug, Clone)]
pub struct FeatureHeads {
    feature: usize,
    fusion: Fusion,
    /// fc1 of the fusion, [φ(view), φ(target)] 2F → F (4F with `Fusion::Compare`), before
    /// its ReLU.
    fuse1: Dense,
    /// The controller's first layer on φ(current) F → 2F, without bias (none for
    /// `td-a3c-il`).
    controller_view: Option<Dense>,
    collision: Option<Chain>,
}

/// A decision from CNN features, with the collision head's logits [7] where the variant
/// has one.
#[derive(Debug, Clone, PartialEq)]
pub struct FullDecision {
    pub decision: Decision,
    pub collision: Option<Vec<f32>>,
}

impl FeatureHeads {
    /// Packs `model`'s layers that `DecisionPlan` leaves to an agent's cache.
    pub fn new(model: &NeoNav) -> Result<Self> {
        let f = model.feature;
        let controller_view = match model.variant {
            Variant::TdA3cIl => None,
            _ => {
                let first = first_controller_layer(model)?;
                Some(Dense::from_linear_rows(first, 0..f, false)?)
            }
        };
        Ok(Self {
            feature: f,
            fusion: model.fusion,
            fuse1: Dense::from_linear(&model.fuse1)?,
            controller_view,
            collision: model
                .collision
                .as_ref()
                .map(|m| Chain::from_mlp(m, false))
                .transpose()?,
        })
    }

    /// One decision from φ of the four views [4F] (0°, 90°, 180°, 270°: the first is the
    /// current view) and of the target [F], through `plan` (packed from the same model).
    pub fn decide(
        &self,
        plan: &DecisionPlan,
        views: &[f32],
        target: &[f32],
        previous: Option<usize>,
        eps: &[f32],
    ) -> Result<FullDecision> {
        let f = self.feature;
        if views.len() != 4 * f || target.len() != f || plan.feature != f {
            return Err(ModelError::Data(format!(
                "a decision from features takes 4×{f} view values and {f} target values for a plan of F = {}, got {} and {}",
                plan.feature,
                views.len(),
                target.len()
            )));
        }
        let first_layer = self
            .fuse1
            .forward(&fusion_input(self.fusion, views, target), false);
        let controller_part = self
            .controller_view
            .as_ref()
            .map(|dense| dense.forward(&views[..f], false))
            .unwrap_or_default();
        let collision = || self.collision.as_ref().map(|c| c.forward(views.to_vec()));
        let decision = || plan.decide(&first_layer, &controller_part, previous, eps);
        let (collision, decision) = both(plan.parallel(), collision, decision);
        Ok(FullDecision {
            decision: decision?,
            collision,
        })
    }
}

/// Runs `a` and `b`, side by side on the pool when `parallel`.
fn both<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if parallel {
        rayon::join(a, b)
    } else {
        (a(), b())
    }
}

/// burn's softplus with β = 1: ln(1 + eˣ), linear above 20 as torch's.
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}
