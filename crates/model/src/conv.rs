//! The encoder's square-kernel convolution as one differentiable operation: on the flex
//! backend (plain, or under autodiff) it runs the im2col kernels of [`crate::im2col`] with a
//! handwritten backward pass; on any other backend, or for a dtype other than f32, burn's
//! `conv2d`. Both compute the same numbers (`tests/conv.rs` holds them to each other).
//!
//! The operation reaches flex through burn's `extension` feature: a tensor is downcast to the
//! concrete backend's primitive (`try_into_primitive`), and under autodiff the backward step
//! is registered the way burn registers its own operations.

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Tensor, TensorData};

use crate::im2col::{self, ConvShape};

type Differentiable = Autodiff<Flex, NoCheckpointing>;

/// conv(x, weight) without bias, stride and padding the same in both directions;
/// x [N, C, H, W], weight [O, C, k, k].
pub fn conv2d_square(x: Tensor<4>, weight: Tensor<4>, stride: usize, padding: usize) -> Tensor<4> {
    if let Some(y) = conv_shape(&x, &weight, stride, padding)
        .and_then(|shape| on_flex(x.clone(), weight.clone(), shape))
    {
        return y;
    }
    let options = ConvOptions::new([stride; 2], [padding; 2], [1, 1], 1);
    conv2d(x, weight, None, options)
}

fn conv_shape(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    stride: usize,
    padding: usize,
) -> Option<ConvShape> {
    let [batch, in_channels, height, width] = x.dims();
    let [out_channels, weight_channels, kernel, kernel_w] = weight.dims();
    let f32_inputs = x.dtype() == DType::F32 && weight.dtype() == DType::F32;
    if !f32_inputs || weight_channels != in_channels || kernel != kernel_w {
        return None;
    }
    ConvShape {
        batch,
        in_channels,
        height,
        width,
        out_channels,
        kernel,
        stride,
        padding,
    }
    .checked()
}

/// `None` when either tensor lives on another backend (or another autodiff strategy).
fn on_flex(x: Tensor<4>, weight: Tensor<4>, shape: ConvShape) -> Option<Tensor<4>> {
    if x.device().is_autodiff() {
        let x = x.try_into_primitive::<Differentiable>().ok()?;
        let weight = weight.try_into_primitive::<Differentiable>().ok()?;
        Some(Tensor::from_primitive::<Differentiable>(tracked_forward(
            x, weight, shape,
        )))
    } else {
        let x = x.try_into_primitive::<Flex>().ok()?;
        let weight = weight.try_into_primitive::<Flex>().ok()?;
        Some(Tensor::from_primitive::<Flex>(flex_forward(
            &x, &weight, shape,
        )))
    }
}

/// Runs `kernel` on the f32 contents of two tensors and wraps its result with `dims`.
fn with_slices(
    a: &FlexTensor,
    b: &FlexTensor,
    dims: [usize; 4],
    kernel: impl FnOnce(&[f32], &[f32]) -> Vec<f32>,
) -> FlexTensor {
    // Free for the contiguous tensors the encoder passes; a copy for a strided gradient.
    let (a, b) = (a.to_contiguous(), b.to_contiguous());
    // The dtype was checked before the operation was entered, and gradients keep it.
    let (Some(a_values), Some(b_values)) = (a.as_slice::<f32>(), b.as_slice::<f32>()) else {
        panic!("conv2d_square: f32 tensors expected");
    };
    FlexTensor::from_data(TensorData::new(kernel(a_values, b_values), dims))
}

fn flex_forward(x: &FlexTensor, weight: &FlexTensor, s: ConvShape) -> FlexTensor {
    let dims = [s.batch, s.out_channels, s.out_height(), s.out_width()];
    with_slices(x, weight, dims, |x, w| im2col::forward(&s, x, w))
}

#[derive(Debug)]
struct ConvSquareBackward;

impl Backward<Flex, 2> for ConvSquareBackward {
    type State = (NodeId, NodeId, ConvShape);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight] = ops.parents;
        let out_grad = grads.consume::<Flex>(&ops.node);
        let (x_state, weight_state, s) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(x_state);
        let weight: FlexTensor = checkpointer.retrieve_node_output(weight_state);
        if let Some(node) = node_x {
            let dims = [s.batch, s.in_channels, s.height, s.width];
            let grad = with_slices(&weight, &out_grad, dims, |w, g| {
                im2col::input_grad(&s, w, g)
            });
            grads.register::<Flex>(node.id, grad);
        }
        if let Some(node) = node_weight {
            let dims = [s.out_channels, s.in_channels, s.kernel, s.kernel];
            let grad = with_slices(&x, &out_grad, dims, |x, g| im2col::weight_grad(&s, x, g));
            grads.register::<Flex>(node.id, grad);
        }
    }
}

fn tracked_forward(
    x: FloatTensor<Differentiable>,
    weight: FloatTensor<Differentiable>,
    shape: ConvShape,
) -> FloatTensor<Differentiable> {
    let output = flex_forward(x.primitive(), weight.primitive(), shape);
    match ConvSquareBackward
        .prepare::<NoCheckpointing>([x.node(), weight.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(mut prep) => {
            let x_state = prep.checkpoint(&x);
            let weight_state = prep.checkpoint(&weight);
            prep.finish((x_state, weight_state, shape), output)
        }
        OpsKind::UnTracked(prep) => prep.finish(output),
    }
}
