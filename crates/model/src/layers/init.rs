//! Initial weights. burn's (and PyTorch's) default draws weights *and biases* from
//! U(±1/√fan_in): each layer then passes on about 0.4× of its input's scale while adding a
//! bias of the same size. After φ's spectrally normalised (contractive) convolutions the
//! image's part of a feature was a few per cent of the bias's, so a fresh network was
//! nearly a constant function of what it sees, and training did not recover from it.
//! He-normal weights (gain √2, for ReLU) keep the scale through the layers and zero biases
//! leave the image as the whole signal.
//!
//! The zero bias is a new trainable parameter, not the drawn one mapped to zeros: a tensor
//! made by `zeros_like` is a constant to autodiff, and a parameter mapped onto it stays
//! inactive, so every bias of a fresh network stayed at zero through training (a network
//! loaded from a checkpoint trained them, its parameters being made afresh).

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

/// A trainable zero bias in place of `bias`.
fn zero_bias(bias: Param<Tensor<1>>) -> Param<Tensor<1>> {
    Param::from_tensor(bias.val().zeros_like())
}

fn he() -> Initializer {
    Initializer::KaimingNormal {
        gain: std::f64::consts::SQRT_2,
        fan_out_only: false,
    }
}

pub fn linear(d_input: usize, d_output: usize, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_input, d_output)
        .with_initializer(he())
        .init(device);
    layer.bias = layer.bias.map(zero_bias);
    layer
}

pub fn conv2d(config: Conv2dConfig, device: &Device) -> Conv2d {
    let mut layer = config.with_initializer(he()).init(device);
    layer.bias = layer.bias.map(zero_bias);
    layer
}
