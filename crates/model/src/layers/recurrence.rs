//! The GRU's recurrence through a batch's segments as one differentiable operation.
//!
//! Why: unrolled in burn's operations, each of a segment's steps is some twenty small
//! operations forward and thirty backward (gate slices, sigmoids, products, the state's
//! concatenation), each dispatched, allocated and recorded in the autodiff graph on its own.
//! The recurrent recipe's update took about twice the time of the same network without
//! memory, for a fifth more arithmetic. Here, on flex (plain or under autodiff), the whole
//! unroll is one operation: per step one small matrix product (the hidden projection) and one
//! loop over the gates; backward the same in reverse, then one product over every row at once
//! for the hidden weight's gradient. The input projection is not part of it: the caller
//! applies it to every row at once beforehand, as cuDNN and PyTorch's `nn.GRU` do.
//!
//! On another backend, or for a dtype other than f32, `memory::unroll` steps burn's own
//! operations instead; `tests/training/memory.rs` holds the two to each other, values and
//! gradients.

use std::sync::Arc;

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::nn::Linear;
use burn::tensor::{DType, Tensor};

use crate::layers::matrix::{MatRef, matmul_into, parallelism};
use crate::layers::{Differentiable, f32_values, flex_tensor};

/// How a batch's rows form segments, as plain indices (`memory::Sequences` builds it).
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// The state's width H.
    pub width: usize,
    /// Rows of the batch, N.
    pub rows: usize,
    /// The state before each segment's first step, longest segment first, [S, H].
    pub initial: Vec<f32>,
    /// Per time step, for each segment still running (a prefix of the state's rows): its
    /// batch row, and 1 where its state carries or 0 where an episode begins there.
    pub steps: Vec<Vec<(usize, f32)>>,
}

impl Schedule {
    fn segments(&self) -> usize {
        self.initial.len() / self.width.max(1)
    }
}

/// What the forward pass keeps for the backward one, every array in the order the steps
/// visit the rows (step by step, running segments in state order).
#[derive(Debug)]
struct Saved {
    /// The state each step read (after its reset), [N, H].
    previous: Vec<f32>,
    /// The hidden projection with its bias, [N, 3H] ([r, z, n] blocks).
    hidden_gates: Vec<f32>,
    /// The reset gate, the update gate and the candidate, [N, 3H].
    gates: Vec<f32>,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The state after every row's step, [N, H] in batch order, from the input projection
/// (with its bias) of every row [N, 3H], the hidden layer (weight [H, 3H], bias [3H]) and the
/// layout. `None` where the operation does not apply (not flex, not f32, shapes that do not
/// match): the caller steps burn's operations then.
pub fn recurrence(
    projected: Tensor<2>,
    hidden: &Linear,
    schedule: &Arc<Schedule>,
) -> Option<Tensor<2>> {
    let h = schedule.width;
    let weight = hidden.weight.val();
    let device = projected.device();
    let bias = match &hidden.bias {
        Some(bias) => bias.val(),
        None => Tensor::zeros([3 * h], &device),
    };
    let fits = projected.dims() == [schedule.rows, 3 * h]
        && weight.dims() == [h, 3 * h]
        && bias.dims() == [3 * h]
        && [projected.dtype(), weight.dtype(), bias.dtype()] == [DType::F32; 3]
        && schedule.initial.len() == schedule.segments() * h;
    if !fits {
        return None;
    }
    if device.is_autodiff() {
        let projected = projected.try_into_primitive::<Differentiable>().ok()?;
        let weight = weight.try_into_primitive::<Differentiable>().ok()?;
        let bias = bias.try_into_primitive::<Differentiable>().ok()?;
        Some(Tensor::from_primitive::<Differentiable>(tracked(
            projected,
            weight,
            bias,
            schedule.clone(),
        )))
    } else {
        let projected = projected.try_into_primitive::<Flex>().ok()?.to_contiguous();
        let weight = weight.try_into_primitive::<Flex>().ok()?.to_contiguous();
        let bias = bias.try_into_primitive::<Flex>().ok()?.to_contiguous();
        let (states, _) = forward(
            schedule,
            f32_values(&projected),
            f32_values(&weight),
            f32_values(&bias),
        );
        Some(Tensor::from_primitive::<Flex>(flex_tensor(
            states,
            [schedule.rows, h],
        )))
    }
}

/// The forward pass on slices: the states [N, H] in batch order, and what backward needs.
fn forward(s: &Schedule, projected: &[f32], weight: &[f32], bias: &[f32]) -> (Vec<f32>, Saved) {
    let (h, n_rows) = (s.width, s.rows);
    let g3 = 3 * h;
    let mut state = s.initial.clone();
    let mut saved = Saved {
        previous: vec![0.0; n_rows * h],
        hidden_gates: vec![0.0; n_rows * g3],
        gates: vec![0.0; n_rows * g3],
    };
    let mut states = vec![0.0; n_rows * h];
    let mut first = 0;
    for step in &s.steps {
        let running = step.len();
        let visited = first..first + running;
        let previous = &mut saved.previous[visited.start * h..visited.end * h];
        for ((carried, state), &(_, keep)) in previous
            .chunks_exact_mut(h)
            .zip(state.chunks_exact(h))
            .zip(step)
        {
            for (c, v) in carried.iter_mut().zip(state) {
                *c = v * keep;
            }
        }
        let hidden_gates = &mut saved.hidden_gates[visited.start * g3..visited.end * g3];
        for row in hidden_gates.chunks_exact_mut(g3) {
            row.copy_from_slice(bias);
        }
        matmul_into(
            hidden_gates,
            MatRef::new(previous, running, h),
            MatRef::new(weight, h, g3),
            true,
            parallelism(running, h, g3),
        );
        let gates = &mut saved.gates[visited.start * g3..visited.end * g3];
        for (i, &(row, _)) in step.iter().enumerate() {
            let x = &projected[row * g3..][..g3];
            let gh = &hidden_gates[i * g3..][..g3];
            let carried = &previous[i * h..][..h];
            let gate = &mut gates[i * g3..][..g3];
            let next_state = &mut state[i * h..][..h];
            for j in 0..h {
                let reset = sigmoid(x[j] + gh[j]);
                let update = sigmoid(x[h + j] + gh[h + j]);
                let candidate = (x[2 * h + j] + reset * gh[2 * h + j]).tanh();
                gate[j] = reset;
                gate[h + j] = update;
                gate[2 * h + j] = candidate;
                next_state[j] = candidate + update * (carried[j] - candidate);
            }
            states[row * h..][..h].copy_from_slice(next_state);
        }
        first = visited.end;
    }
    (states, saved)
}

/// Gradients of the projection [N, 3H] (batch order), the hidden weight [H, 3H] and its bias
/// [3H] from the states' gradient [N, H] (batch order).
fn backward(
    s: &Schedule,
    saved: &Saved,
    weight: &[f32],
    d_states: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (h, n_rows) = (s.width, s.rows);
    let g3 = 3 * h;
    // The gradient reaching each segment's state from the steps after the one at hand.
    let mut carry = vec![0.0; s.segments() * h];
    let mut d_projected = vec![0.0; n_rows * g3];
    let mut d_hidden_gates = vec![0.0; n_rows * g3];
    let mut end = n_rows;
    for step in s.steps.iter().rev() {
        let running = step.len();
        let first = end - running;
        for (i, &(row, _)) in step.iter().enumerate() {
            let at = first + i;
            let gate = &saved.gates[at * g3..][..g3];
            let gh = &saved.hidden_gates[at * g3..][..g3];
            let carried = &saved.previous[at * h..][..h];
            let d_state = &d_states[row * h..][..h];
            let d_x = &mut d_projected[row * g3..][..g3];
            let d_gh = &mut d_hidden_gates[at * g3..][..g3];
            let carry = &mut carry[i * h..][..h];
            for j in 0..h {
                let (reset, update, candidate) = (gate[j], gate[h + j], gate[2 * h + j]);
                let d_next = d_state[j] + carry[j];
                let d_candidate = d_next * (1.0 - update) * (1.0 - candidate * candidate);
                let d_update = d_next * (carried[j] - candidate) * update * (1.0 - update);
                let d_reset = d_candidate * gh[2 * h + j] * reset * (1.0 - reset);
                d_x[j] = d_reset;
                d_x[h + j] = d_update;
                d_x[2 * h + j] = d_candidate;
                d_gh[j] = d_reset;
                d_gh[h + j] = d_update;
                d_gh[2 * h + j] = d_candidate * reset;
                carry[j] = d_next * update;
            }
        }
        matmul_into(
            &mut carry[..running * h],
            MatRef::new(&d_hidden_gates[first * g3..end * g3], running, g3),
            MatRef::new(weight, h, g3).transposed(),
            true,
            parallelism(running, g3, h),
        );
        for (carry, &(_, keep)) in carry.chunks_exact_mut(h).zip(step) {
            carry.iter_mut().for_each(|c| *c *= keep);
        }
        end = first;
    }
    let mut d_weight = vec![0.0; h * g3];
    matmul_into(
        &mut d_weight,
        MatRef::new(&saved.previous, n_rows, h).transposed(),
        MatRef::new(&d_hidden_gates, n_rows, g3),
        false,
        parallelism(h, n_rows, g3),
    );
    let mut d_bias = vec![0.0; g3];
    for row in d_hidden_gates.chunks_exact(g3) {
        for (acc, v) in d_bias.iter_mut().zip(row) {
            *acc += v;
        }
    }
    (d_projected, d_weight, d_bias)
}

#[derive(Debug)]
struct RecurrenceBackward;

/// The hidden weight (shared with the parameter: flex tensors are reference counted), the
/// layout and what the forward pass kept.
type BackwardState = (FlexTensor, Arc<Schedule>, Arc<Saved>);

impl Backward<Flex, 3> for RecurrenceBackward {
    type State = BackwardState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_projected, node_weight, node_bias] = ops.parents;
        let d_states = grads.consume::<Flex>(&ops.node).to_contiguous();
        let (weight, schedule, saved) = ops.state;
        let weight = weight.to_contiguous();
        let (d_projected, d_weight, d_bias) = backward(
            &schedule,
            &saved,
            f32_values(&weight),
            f32_values(&d_states),
        );
        let h = schedule.width;
        if let Some(node) = node_projected {
            grads.register::<Flex>(node.id, flex_tensor(d_projected, [schedule.rows, 3 * h]));
        }
        if let Some(node) = node_weight {
            grads.register::<Flex>(node.id, flex_tensor(d_weight, [h, 3 * h]));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex_tensor(d_bias, [3 * h]));
        }
    }
}

fn tracked(
    projected: FloatTensor<Differentiable>,
    weight: FloatTensor<Differentiable>,
    bias: FloatTensor<Differentiable>,
    schedule: Arc<Schedule>,
) -> FloatTensor<Differentiable> {
    let plain_weight = weight.primitive().to_contiguous();
    let (states, saved) = forward(
        &schedule,
        f32_values(&projected.primitive().to_contiguous()),
        f32_values(&plain_weight),
        f32_values(&bias.primitive().to_contiguous()),
    );
    let output = flex_tensor(states, [schedule.rows, schedule.width]);
    match RecurrenceBackward
        .prepare::<NoCheckpointing>([projected.node(), weight.node(), bias.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish((plain_weight, schedule, Arc::new(saved)), output),
        OpsKind::UnTracked(prep) => prep.finish(output),
    }
}
