//! The encoder's square-kernel convolution, with its bias and activation, as one
//! differentiable operation: on the flex backend (plain, or under autodiff) it runs the im2col
//! kernels of [`crate::layers::im2col`] with a handwritten backward pass; on any other backend, or for
//! a dtype other than f32, burn's `conv2d` and activation. Both compute the same numbers
//! (`tests/conv.rs` holds them to each other).
//!
//! The operation reaches flex through burn's `extension` feature: a tensor is downcast to the
//! concrete backend's primitive (`try_into_primitive`), and under autodiff the backward step
//! is registered the way burn registers its own operations.

use burn::backend::Flex;
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::tensor::activation::leaky_relu;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Tensor};

use crate::layers::im2col::{self, ConvShape, Epilogue};
use crate::layers::{Differentiable, f32_values as values, flex_tensor as tensor};

/// What follows the convolution and its bias.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    Identity,
    /// max(v, 0) + slope · min(v, 0).
    LeakyRelu(f32),
}

impl Activation {
    /// The activation as burn's own tensor operations.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Identity => x,
            Activation::LeakyRelu(slope) => leaky_relu(x, f64::from(slope)),
        }
    }

    /// The slope the fused kernels take: they read the derivative off the output's sign,
    /// which only a positive slope keeps; `Err` for an activation they cannot fuse.
    fn fused_slope(self) -> Result<Option<f32>, ()> {
        match self {
            Activation::Identity => Ok(None),
            Activation::LeakyRelu(slope) if slope > 0.0 && slope.is_finite() => Ok(Some(slope)),
            Activation::LeakyRelu(_) => Err(()),
        }
    }
}

/// activation(conv(x, weight) + bias), stride and padding the same in both directions;
/// x [N, C, H, W], weight [O, C, k, k], bias [O].
pub fn conv2d_square(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    stride: usize,
    padding: usize,
    activation: Activation,
) -> Tensor<4> {
    if let Some(y) = conv_shape(&x, &weight, bias.as_ref(), stride, padding).and_then(|shape| {
        let slope = activation.fused_slope().ok()?;
        on_flex(x.clone(), weight.clone(), bias.clone(), shape, slope)
    }) {
        return y;
    }
    let options = ConvOptions::new([stride; 2], [padding; 2], [1, 1], 1);
    activation.apply(conv2d(x, weight, bias, options))
}

fn conv_shape(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    bias: Option<&Tensor<1>>,
    stride: usize,
    padding: usize,
) -> Option<ConvShape> {
    let [batch, in_channels, height, width] = x.dims();
    let [out_channels, weight_channels, kernel, kernel_w] = weight.dims();
    let f32_inputs = x.dtype() == DType::F32
        && weight.dtype() == DType::F32
        && bias.is_none_or(|b| b.dtype() == DType::F32);
    let bias_fits = bias.is_none_or(|b| b.dims() == [out_channels]);
    if !f32_inputs || !bias_fits || weight_channels != in_channels || kernel != kernel_w {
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

/// `None` when a tensor lives on another backend (or another autodiff strategy).
fn on_flex(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    shape: ConvShape,
    slope: Option<f32>,
) -> Option<Tensor<4>> {
    // A missing bias is a zero one that nothing tracks: one code path, and adding zeros
    // while the product is in cache costs next to nothing.
    let bias = bias.unwrap_or_else(|| Tensor::zeros([shape.out_channels], &x.device()));
    if x.device().is_autodiff() {
        let x = x.try_into_primitive::<Differentiable>().ok()?;
        let weight = weight.try_into_primitive::<Differentiable>().ok()?;
        let bias = bias.try_into_primitive::<Differentiable>().ok()?;
        Some(Tensor::from_primitive::<Differentiable>(tracked_forward(
            x, weight, bias, shape, slope,
        )))
    } else {
        let x = x.try_into_primitive::<Flex>().ok()?;
        let weight = weight.try_into_primitive::<Flex>().ok()?;
        let bias = bias.try_into_primitive::<Flex>().ok()?;
        Some(Tensor::from_primitive::<Flex>(flex_forward(
            &x, &weight, &bias, shape, slope,
        )))
    }
}

fn flex_forward(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    s: ConvShape,
    slope: Option<f32>,
) -> FlexTensor {
    let (x, weight, bias) = (
        x.to_contiguous(),
        weight.to_contiguous(),
        bias.to_contiguous(),
    );
    let epilogue = Epilogue {
        bias: Some(values(&bias)),
        negative_slope: slope,
    };
    let y = im2col::forward(&s, values(&x), values(&weight), epilogue);
    tensor(y, [s.batch, s.out_channels, s.out_height(), s.out_width()])
}

#[derive(Debug)]
struct ConvSquareBackward;

/// The inputs as checkpointed nodes, the output when the activation's derivative is read
/// off it, the shape and the slope.
type BackwardState = (NodeId, NodeId, Option<FlexTensor>, ConvShape, Option<f32>);

impl Backward<Flex, 3> for ConvSquareBackward {
    type State = BackwardState;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let out_grad = grads.consume::<Flex>(&ops.node).to_contiguous();
        let (x_state, weight_state, output, s, slope) = ops.state;
        let output = output.as_ref().map(FlexTensor::to_contiguous);
        let activation = output
            .as_ref()
            .zip(slope)
            .map(|(y, slope)| (values(y), slope));
        let (pre_activation, bias_grad) = im2col::epilogue_grad(&s, values(&out_grad), activation);
        let grad = pre_activation.as_deref().unwrap_or(values(&out_grad));
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, tensor(bias_grad, [s.out_channels]));
        }
        if let Some(node) = node_x {
            let weight = checkpointer
                .retrieve_node_output::<FlexTensor>(weight_state)
                .to_contiguous();
            let dx = im2col::input_grad(&s, values(&weight), grad);
            let dims = [s.batch, s.in_channels, s.height, s.width];
            grads.register::<Flex>(node.id, tensor(dx, dims));
        }
        if let Some(node) = node_weight {
            let x = checkpointer
                .retrieve_node_output::<FlexTensor>(x_state)
                .to_contiguous();
            let dw = im2col::weight_grad(&s, values(&x), grad);
            let dims = [s.out_channels, s.in_channels, s.kernel, s.kernel];
            grads.register::<Flex>(node.id, tensor(dw, dims));
        }
    }
}

fn tracked_forward(
    x: FloatTensor<Differentiable>,
    weight: FloatTensor<Differentiable>,
    bias: FloatTensor<Differentiable>,
    shape: ConvShape,
    slope: Option<f32>,
) -> FloatTensor<Differentiable> {
    let output = flex_forward(
        x.primitive(),
        weight.primitive(),
        bias.primitive(),
        shape,
        slope,
    );
    match ConvSquareBackward
        .prepare::<NoCheckpointing>([x.node(), weight.node(), bias.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(mut prep) => {
            let x_state = prep.checkpoint(&x);
            let weight_state = prep.checkpoint(&weight);
            // Shares the output's buffer (flex tensors are reference counted).
            let kept_output = slope.map(|_| output.clone());
            prep.finish((x_state, weight_state, kept_output, shape, slope), output)
        }
        OpsKind::UnTracked(prep) => prep.finish(output),
    }
}
