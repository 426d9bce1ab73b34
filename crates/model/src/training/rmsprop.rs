//! RMSprop as the trainer runs it (PyTorch's: no momentum, not centred), one pass over each
//! parameter on flex.
//!
//! Why: burn's `RmsProp` builds a step from whole-tensor operations (square, scale, add,
//! square root, add, divide, scale, subtract), each a pass over memory into a fresh buffer; for
//! the recurrent recipe's 3.8 million parameters that took 7-10 ms of an update of about
//! 65 ms. Here one loop, split over the threads, reads the parameter, its gradient and the
//! running average of squared gradients and writes the new parameter and average. The state
//! is burn's `RmsPropState` holding the same values, so a checkpoint's optimiser state reads
//! the same under either (`tests/training/rmsprop.rs` resumes each from the other's state). On
//! another backend, or for a dtype other than f32, the step runs as burn's operations.

use burn::backend::Flex;
use burn::optim::{CenteredState, LearningRate, Optimizer, RmsPropState, SquareAvgState};
use burn::tensor::{DType, Device, Tensor};
use rayon::prelude::*;

use crate::layers::{f32_values, flex_tensor};

/// Values a thread updates at a time: large enough that splitting costs nothing next to
/// the pass, small enough that a layer of a few hundred thousand weights uses both cores.
const CHUNK: usize = 1 << 15;

#[derive(Clone, Debug)]
pub struct FusedRmsProp {
    /// The average's decay (PyTorch's `alpha`).
    pub alpha: f32,
    /// Added to the root of the average.
    pub epsilon: f32,
}

impl Optimizer for FusedRmsProp {
    type State<const D: usize> = RmsPropState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let square_avg = state.map(|s| s.square_avg.square_avg);
        let lr = lr as f32;
        let (tensor, square_avg) = match self.on_flex(lr, &tensor, &grad, square_avg.as_ref()) {
            Some(updated) => updated,
            None => self.in_burn_ops(lr, tensor, grad, square_avg),
        };
        let state = RmsPropState::new(
            SquareAvgState::new(square_avg.clone()),
            CenteredState::new(None, square_avg),
            None,
        );
        (tensor, Some(state))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.square_avg = state.square_avg.to_device(device);
        state.centered = state.centered.to_device(device);
        state
    }
}

impl FusedRmsProp {
    /// burn's own formula: the same numbers on any backend.
    fn in_burn_ops<const D: usize>(
        &self,
        lr: f32,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        square_avg: Option<Tensor<D>>,
    ) -> (Tensor<D>, Tensor<D>) {
        let fresh = grad.clone().square().mul_scalar(1.0 - self.alpha);
        let square_avg = match square_avg {
            Some(average) => average.mul_scalar(self.alpha).add(fresh),
            None => fresh,
        };
        let step = grad.div(square_avg.clone().sqrt().add_scalar(self.epsilon));
        (tensor - step.mul_scalar(lr), square_avg)
    }

    /// The one-pass form, when every tensor is a plain flex f32 one of the same shape.
    fn on_flex<const D: usize>(
        &self,
        lr: f32,
        tensor: &Tensor<D>,
        grad: &Tensor<D>,
        square_avg: Option<&Tensor<D>>,
    ) -> Option<(Tensor<D>, Tensor<D>)> {
        let dims = tensor.dims();
        let tensors = std::iter::once(grad).chain(square_avg);
        let fits = tensor.dtype() == DType::F32
            && !tensor.device().is_autodiff()
            && tensors
                .clone()
                .all(|t| t.dtype() == DType::F32 && t.dims() == dims);
        if !fits {
            return None;
        }
        let flex = |t: &Tensor<D>| {
            t.clone()
                .try_into_primitive::<Flex>()
                .ok()
                .map(|t| t.to_contiguous())
        };
        let (param, grad) = (flex(tensor)?, flex(grad)?);
        let average = match square_avg {
            Some(t) => Some(flex(t)?),
            None => None,
        };
        let (param, grad) = (f32_values(&param), f32_values(&grad));
        let mut new_param = vec![0.0; param.len()];
        let mut new_average = vec![0.0; param.len()];
        let previous = average.as_ref().map(f32_values);
        let (alpha, epsilon) = (self.alpha, self.epsilon);
        new_param
            .par_chunks_mut(CHUNK)
            .zip(new_average.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(chunk, (new_param, new_average))| {
                let start = chunk * CHUNK;
                let range = start..start + new_param.len();
                update(
                    [alpha, epsilon, lr],
                    &param[range.clone()],
                    &grad[range.clone()],
                    previous.map(|p| &p[range]),
                    new_param,
                    new_average,
                );
            });
        let tensor = |values| Tensor::from_primitive::<Flex>(flex_tensor(values, dims.to_vec()));
        Some((tensor(new_param), tensor(new_average)))
    }
}

/// One chunk of the step; `previous` `None` is an average of zeros (the first step).
fn update(
    [alpha, epsilon, lr]: [f32; 3],
    param: &[f32],
    grad: &[f32],
    previous: Option<&[f32]>,
    new_param: &mut [f32],
    new_average: &mut [f32],
) {
    let zeros;
    let previous = match previous {
        Some(p) => p,
        None => {
            zeros = vec![0.0; param.len()];
            &zeros
        }
    };
    for i in 0..param.len() {
        let g = grad[i];
        let average = alpha * previous[i] + (1.0 - alpha) * (g * g);
        new_average[i] = average;
        new_param[i] = param[i] - lr * (g / (average.sqrt() + epsilon));
    }
}
