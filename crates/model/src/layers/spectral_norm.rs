//! A 2-D convolution with spectral normalisation (Miyato et al.), as PyTorch's
//! `spectral_norm` wraps a convolution: the kernel is divided by an estimate σ of the
//! largest singular value of the kernel viewed as a matrix [out, in·k·k]. σ = uᵀ W v with u,
//! v refined by one power iteration per training forward; u and v are non-trainable state
//! and travel with the weights in checkpoints.
//!
//! burn has no spectral norm layer, so it lives here. The power iteration is a separate,
//! explicit step ([`SnConv2d::power_iteration`]) that the trainer runs before each training
//! forward, which keeps `forward` a pure function of the module.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Tensor};

use crate::layers::conv::{Activation, conv2d_square};

/// Power iterations run once at initialisation.
pub const INIT_POWER_ITERATIONS: usize = 15;

#[derive(Config, Debug)]
pub struct SnConv2dConfig {
    pub channels: [usize; 2],
    pub kernel: usize,
    #[config(default = 1)]
    pub stride: usize,
    #[config(default = 0)]
    pub padding: usize,
    /// Floor of a vector's norm in the power iteration (PyTorch's `F.normalize` eps).
    #[config(default = 1e-12)]
    pub eps: f64,
}

#[derive(Module, Debug)]
pub struct SnConv2d {
    /// The unnormalised kernel [out, in, k, k]: what the optimiser trains.
    pub weight: Param<Tensor<4>>,
    pub bias: Param<Tensor<1>>,
    /// Estimate of the left singular vector, [out]; not trained.
    pub u: Param<Tensor<1>>,
    /// Estimate of the right singular vector, [in·k·k]; not trained.
    pub v: Param<Tensor<1>>,
    #[module(skip)]
    stride: usize,
    #[module(skip)]
    padding: usize,
    #[module(skip)]
    eps: f64,
}

fn normalize(x: Tensor<1>, eps: f64) -> Tensor<1> {
    let norm = x.clone().powf_scalar(2.0).sum().sqrt().clamp_min(eps);
    x / norm
}

fn frozen(t: Tensor<1>) -> Param<Tensor<1>> {
    Param::from_tensor(t.detach()).set_require_grad(false)
}

impl SnConv2dConfig {
    pub fn init(&self, device: &Device) -> SnConv2d {
        let [cin, cout] = self.channels;
        let k = self.kernel;
        let fan_in = (cin * k * k) as f64;
        // PyTorch's default initialisation for convolutions.
        let bound = 1.0 / fan_in.sqrt();
        let weight = Tensor::<4>::random(
            [cout, cin, k, k],
            Distribution::Uniform(-bound, bound),
            device,
        );
        // Zero, as every bias of the network starts (see `init`).
        let bias = Tensor::<1>::zeros([cout], device);
        let u = normalize(
            Tensor::random([cout], Distribution::Normal(0.0, 1.0), device),
            self.eps,
        );
        let v = normalize(
            Tensor::random([cin * k * k], Distribution::Normal(0.0, 1.0), device),
            self.eps,
        );
        let mut conv = SnConv2d {
            weight: Param::from_tensor(weight),
            bias: Param::from_tensor(bias),
            u: frozen(u),
            v: frozen(v),
            stride: self.stride,
            padding: self.padding,
            eps: self.eps,
        };
        // Random u and v give a far too small σ (a fresh model's features then reach 1e5);
        // like PyTorch's parametrised spectral norm, start from a converged estimate.
        for _ in 0..INIT_POWER_ITERATIONS {
            conv.power_iteration();
        }
        conv
    }
}

impl SnConv2d {
    /// The kernel as the matrix whose spectral norm is estimated.
    fn matrix(&self) -> Tensor<2> {
        let [o, i, kh, kw] = self.weight.val().dims();
        self.weight.val().reshape([o, i * kh * kw])
    }

    /// One step of the power iteration: v ← normalize(Wᵀu), u ← normalize(Wv), without
    /// gradients (as PyTorch does in training mode).
    pub fn power_iteration(&mut self) {
        let w = self.matrix().detach();
        let [o, n] = w.dims();
        let u = self.u.val().detach().reshape([1, o]);
        let v = normalize(u.matmul(w.clone()).reshape([n]), self.eps);
        let u = normalize(w.matmul(v.clone().reshape([n, 1])).reshape([o]), self.eps);
        self.u = frozen(u);
        self.v = frozen(v);
    }

    /// σ = uᵀ W v, differentiable in W.
    pub fn sigma(&self) -> Tensor<1> {
        let w = self.matrix();
        let [o, n] = w.dims();
        let u = self.u.val().detach().reshape([1, o]);
        let v = self.v.val().detach().reshape([1, n]);
        // uᵀW is one row times the kernel: the few-row product when acting.
        (crate::layers::linear::matmul(u, w) * v).sum()
    }

    /// activation(conv(x, W / σ) + b). Convolution is linear in W, so this equals
    /// activation(conv(x, W) / σ + b): the division goes wherever it touches fewer numbers
    /// (the kernel for large batches, where bias and activation run fused into the
    /// convolution; the output for a decision's handful of images, where copying a
    /// 2-million-entry kernel every call cost more than the convolution).
    pub fn forward(&self, x: Tensor<4>, activation: Activation) -> Tensor<4> {
        let sigma = self.sigma().reshape([1, 1, 1, 1]);
        let [n, _, h, w] = x.dims();
        let [o, _, kh, kw] = self.weight.val().dims();
        let out_side =
            |size: usize, k: usize| (size + 2 * self.padding).saturating_sub(k) / self.stride + 1;
        let output_len = n * o * out_side(h, kh) * out_side(w, kw);
        if output_len < self.weight.val().shape().num_elements() {
            let y = conv2d_square(
                x,
                self.weight.val(),
                None,
                self.stride,
                self.padding,
                Activation::Identity,
            );
            activation.apply(y / sigma + self.bias.val().reshape([1, o, 1, 1]))
        } else {
            conv2d_square(
                x,
                self.weight.val() / sigma,
                Some(self.bias.val()),
                self.stride,
                self.padding,
                activation,
            )
        }
    }
}
