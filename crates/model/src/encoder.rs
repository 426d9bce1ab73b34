//! The CNN φ shared by every image: stride-2 spectrally normalised convolutions down to
//! 4×4 (four of them for 64×64 images: 2→64→128→256→512 in the `paper` preset), each
//! followed by LeakyReLU(0.1); a plain 4×4 convolution to a 1×1 feature; Linear + ReLU.

use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::conv::Activation;
use crate::spectral_norm::{SnConv2d, SnConv2dConfig};

/// LeakyReLU's slope after each stride-2 convolution (the reference's 0.1).
const NEGATIVE_SLOPE: f32 = 0.1;

#[derive(Config, Debug)]
pub struct EncoderConfig {
    pub in_channels: usize,
    /// Number of stride-2 convolutions (log2(image_size) − 2).
    pub downsamplings: usize,
    pub width: usize,
    pub feature: usize,
}

#[derive(Module, Debug)]
pub struct Encoder {
    pub convs: Vec<SnConv2d>,
    pub last: Conv2d,
    pub fc: Linear,
}

impl EncoderConfig {
    pub fn init(&self, device: &Device) -> Encoder {
        let mut channels = self.in_channels;
        let mut convs = Vec::with_capacity(self.downsamplings);
        for i in 0..self.downsamplings {
            let out = self.width << i;
            convs.push(
                SnConv2dConfig::new([channels, out], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            );
            channels = out;
        }
        Encoder {
            convs,
            last: crate::init::conv2d(Conv2dConfig::new([channels, self.feature], [4, 4]), device),
            fc: crate::init::linear(self.feature, self.feature, device),
        }
    }
}

impl Encoder {
    /// [N, C, S, S] → [N, F].
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        let mut x = images;
        for conv in &self.convs {
            x = conv.forward(x, Activation::LeakyRelu(NEGATIVE_SLOPE));
        }
        relu(self.fc.forward(self.last_as_matmul(x)))
    }

    /// The last convolution covers its whole 4×4 input (kernel 4, no padding), so it is one
    /// matrix product of the flattened input with the flattened kernel: the same numbers as
    /// `self.last.forward`, several times faster than the convolution routine on this shape.
    fn last_as_matmul(&self, x: Tensor<4>) -> Tensor<2> {
        let [n, c, h, w] = x.dims();
        let kernel = self.last.weight.val();
        let [f, kc, kh, kw] = kernel.dims();
        if (c, h, w) != (kc, kh, kw) {
            // Not reached with the presets (downsamplings = log2(size) − 2); kept exact.
            let y = self.last.forward(x);
            let [n, f, _, _] = y.dims();
            return y.reshape([n, f]);
        }
        let y = crate::linear::matmul_transposed(
            x.reshape([n, c * h * w]),
            kernel.reshape([f, c * h * w]),
        );
        match &self.last.bias {
            Some(bias) => y + bias.val().unsqueeze(),
            None => y,
        }
    }

    pub fn power_iteration(&mut self) {
        for conv in &mut self.convs {
            conv.power_iteration();
        }
    }
}
