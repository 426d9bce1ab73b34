//! The CNN φ shared by every image: stride-2 spectrally normalised convolutions down to
//! 4×4 (four of them for 64×64 images: 2→64→128→256→512 in the `paper` preset), each
//! followed by LeakyReLU(0.1); a plain 4×4 convolution to a 1×1 feature; Linear + ReLU.
//!
//! Optionally the input is centred first, by a per-pixel mean image of training views.
//! Depth images of rooms share most of their pixels (floor, ceiling, the validity mask), and
//! a fresh zero-bias, spectrally normalised CNN passes that shared part on at nearly full
//! strength while the part that tells views apart is a few per cent of its output; the
//! heads then see almost the same feature for every view, and learning starts slowly.
//! Subtracting the mean leaves only what differs between views.
//!
//! The `pooled` encoder has no convolutions: every input channel is averaged over blocks
//! to a small grid (8×8: for RGB-D input, the coarse layout of depth, free space and
//! colour), then two learned layers with ReLU. The pooling is fixed, so the pooled inputs
//! of every view can be computed once per scene (`pooled::PooledImages`) and a training
//! update is MLP work; trained on hundreds of homes it has too few weights to learn any one
//! of them by heart.
//!
//! A pooled encoder may also hold a **backbone**: a CNN pretrained on many homes' views
//! (`neonav encoder train`, `crate::backbone`) and frozen, whose features join the pooled
//! grid's values before the two learned layers. Block means keep the layout of depth and
//! colour but blur every shape; the backbone sees the full image. Frozen, its part of the
//! input is fixed per view like the pooling, so it is cached the same way
//! (`PooledImages::from_encoder`): a training update stays MLP work.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::config::BackboneConfig;
use crate::layers::conv::Activation;
use crate::layers::spectral_norm::{SnConv2d, SnConv2dConfig};

/// LeakyReLU's slope after each stride-2 convolution (the reference's 0.1).
const NEGATIVE_SLOPE: f32 = 0.1;

#[derive(Config, Debug)]
pub struct EncoderConfig {
    pub in_channels: usize,
    /// Number of stride-2 convolutions (log2(image_size) − 2).
    pub downsamplings: usize,
    pub width: usize,
    pub feature: usize,
    /// Side of the square input images (the mean image's size when centring).
    #[config(default = 64)]
    pub image_size: usize,
    /// Hold a mean image to subtract from every input (see the module doc).
    #[config(default = false)]
    pub center_input: bool,
    /// Average-pool to this grid instead of the convolutions (see the module doc).
    pub pooled_grid: Option<usize>,
    /// A frozen CNN whose features join the pooled grid (pooled encoders only).
    pub backbone: Option<BackboneConfig>,
}

#[derive(Module, Debug)]
pub struct Encoder {
    pub convs: Vec<SnConv2d>,
    /// The CNN's last convolution; `None` for a pooled encoder.
    pub last: Option<Conv2d>,
    /// A pooled encoder's first layer, from the pooled channels to F.
    pub stem: Option<Linear>,
    pub fc: Linear,
    /// The grid a pooled encoder averages to; 0 for the CNN.
    #[module(skip)]
    pub pooled_grid: usize,
    /// A pooled encoder's frozen, pretrained CNN (at most one; see the module doc). Its
    /// output is detached and its spectral-norm vectors are never refined, so training
    /// leaves it as it was loaded.
    pub backbone: Vec<Encoder>,
    /// Per-pixel mean of training images, [C, S, S], subtracted from every input. Not
    /// trained: a fresh run sets it from its first batch (`set_input_mean`), and it travels
    /// in checkpoints with the weights. Zero until set.
    pub input_mean: Option<Param<Tensor<3>>>,
}

impl EncoderConfig {
    pub fn init(&self, device: &Device) -> Encoder {
        if let Some(grid) = self.pooled_grid {
            let backbone: Vec<Encoder> = self
                .backbone
                .map(|b| {
                    EncoderConfig::new(self.in_channels, self.downsamplings, b.cnn_width, b.feature)
                        .with_image_size(self.image_size)
                        .with_center_input(true)
                        .init(device)
                })
                .into_iter()
                .collect();
            let frozen_width =
                self.in_channels * grid * grid + self.backbone.map_or(0, |b| b.feature);
            return Encoder {
                convs: Vec::new(),
                last: None,
                stem: Some(crate::layers::init::linear(
                    frozen_width,
                    self.feature,
                    device,
                )),
                fc: crate::layers::init::linear(self.feature, self.feature, device),
                pooled_grid: grid,
                backbone,
                input_mean: None,
            };
        }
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
            last: Some(crate::layers::init::conv2d(
                Conv2dConfig::new([channels, self.feature], [4, 4]),
                device,
            )),
            stem: None,
            fc: crate::layers::init::linear(self.feature, self.feature, device),
            pooled_grid: 0,
            backbone: Vec::new(),
            input_mean: self.center_input.then(|| {
                frozen(Tensor::zeros(
                    [self.in_channels, self.image_size, self.image_size],
                    device,
                ))
            }),
        }
    }
}

fn frozen(mean: Tensor<3>) -> Param<Tensor<3>> {
    Param::from_tensor(mean.detach()).set_require_grad(false)
}

impl Encoder {
    /// [N, C, S, S] → [N, F]. A pooled encoder takes full-size images or what
    /// `pooled::PooledImages` holds: images already pooled to its grid, or with a backbone
    /// its whole frozen input as 1×1 images of `frozen_width` channels.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        if let Some(stem) = &self.stem {
            let frozen = self.frozen_input(images);
            return relu(self.fc.forward(relu(stem.forward(frozen))));
        }
        let mut x = match &self.input_mean {
            Some(mean) => images - mean.val().unsqueeze::<4>(),
            None => images,
        };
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
        let Some(last) = &self.last else {
            unreachable!("only a CNN encoder reaches its last convolution");
        };
        let kernel = last.weight.val();
        let [f, kc, kh, kw] = kernel.dims();
        if (c, h, w) != (kc, kh, kw) {
            // Not reached with the presets (downsamplings = log2(size) − 2); kept exact.
            let y = last.forward(x);
            let [n, f, _, _] = y.dims();
            return y.reshape([n, f]);
        }
        let y = crate::layers::linear::matmul_transposed(
            x.reshape([n, c * h * w]),
            kernel.reshape([f, c * h * w]),
        );
        match &last.bias {
            Some(bias) => y + bias.val().unsqueeze(),
            None => y,
        }
    }

    /// Whether this is a pooled encoder (no convolutions).
    pub fn is_pooled(&self) -> bool {
        self.stem.is_some()
    }

    /// What a pooled encoder's learned layers read of a view: its pooled channels, then
    /// the backbone's features. 0 for the CNN.
    pub fn frozen_width(&self) -> usize {
        self.stem.as_ref().map_or(0, |stem| stem.weight.dims()[0])
    }

    /// A pooled encoder's fixed part, [N, C, S, S] → [N, frozen_width]: the pooling and
    /// the frozen backbone, neither of which training changes. Rows that already are it
    /// ([N, frozen_width, 1, 1], a cache's) pass through.
    pub fn frozen_input(&self, images: Tensor<4>) -> Tensor<2> {
        let [n, c, h, w] = images.dims();
        let width = self.frozen_width();
        if (h, w) == (1, 1) && c == width {
            return images.reshape([n, width]);
        }
        let pooled = pool_to_grid(images.clone(), self.pooled_grid);
        match self.backbone.first() {
            Some(backbone) => Tensor::cat(vec![pooled, backbone.forward(images).detach()], 1),
            None => pooled,
        }
    }

    /// Sets the mean image to the per-pixel mean of `images` [N, C, S, S]; does nothing
    /// for an encoder that does not centre. Returns whether it centres.
    pub fn set_input_mean(&mut self, images: &Tensor<4>) -> bool {
        let Some(mean) = &mut self.input_mean else {
            return false;
        };
        let [_, c, h, w] = images.dims();
        *mean = frozen(images.clone().mean_dim(0).reshape([c, h, w]));
        true
    }

    pub fn power_iteration(&mut self) {
        for conv in &mut self.convs {
            conv.power_iteration();
        }
    }
}

/// Block means of every channel down to a `grid`×`grid` image, flattened channel-major
/// (channel, row, column): [N, C, S, S] → [N, C·grid²]. Images already at the grid's size
/// pass through as they are.
pub fn pool_to_grid(images: Tensor<4>, grid: usize) -> Tensor<2> {
    let [n, c, h, w] = images.dims();
    if h == grid && w == grid {
        return images.reshape([n, c * grid * grid]);
    }
    let (kh, kw) = (h / grid, w / grid);
    images
        .reshape([n * c * grid, kh, grid, kw])
        .mean_dim(3)
        .mean_dim(1)
        .reshape([n, c * grid * grid])
}
