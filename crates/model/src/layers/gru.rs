//! A gated recurrent unit cell, one step at a time, with PyTorch's `GRUCell` equations:
//!
//! r = σ(W_ir x + b_ir + W_hr h + b_hr), z = σ(W_iz x + b_iz + W_hz h + b_hz),
//! n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)), h' = (1 − z) ⊙ n + z ⊙ h.
//!
//! Written as a cell rather than burn's whole-sequence `Gru` because the state is reset
//! inside a sequence wherever an episode begins, and because an agent steps it one decision
//! at a time (`crate::acting::decision` packs the same weights for that). The gates are
//! stacked [r, z, n] along the output of one input and one hidden projection, as PyTorch
//! stacks them.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Device, Tensor};

#[derive(Module, Debug)]
pub struct GruCell {
    /// x → [r, z, n] pre-activations, [I, 3H].
    pub input: Linear,
    /// h → [r, z, n] pre-activations, [H, 3H].
    pub hidden: Linear,
    #[module(skip)]
    pub size: usize,
}

/// A cell taking `inputs` values to a state of `size`. Weights and biases are drawn from
/// U(±1/√size), as PyTorch's recurrent layers draw theirs: gates start near one half, so
/// the state neither saturates nor forgets everything at the first steps.
pub fn gru_cell(inputs: usize, size: usize, device: &Device) -> GruCell {
    let bound = 1.0 / (size as f64).sqrt();
    let init = burn::nn::Initializer::Uniform {
        min: -bound,
        max: bound,
    };
    GruCell {
        input: LinearConfig::new(inputs, 3 * size)
            .with_initializer(init.clone())
            .init(device),
        hidden: LinearConfig::new(size, 3 * size)
            .with_initializer(init)
            .init(device),
        size,
    }
}

impl GruCell {
    /// One step: x [B, I] and h [B, H] → h' [B, H].
    pub fn forward(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.forward_projected(self.input.forward(x), h)
    }

    /// One step from the input's projection `gi` = input(x) [B, 3H], computed beforehand.
    pub fn forward_projected(&self, gi: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let n = self.size;
        let gh = self.hidden.forward(h.clone());
        let gate = |t: &Tensor<2>, k: usize| t.clone().narrow(1, k * n, n);
        let r = sigmoid(gate(&gi, 0) + gate(&gh, 0));
        let z = sigmoid(gate(&gi, 1) + gate(&gh, 1));
        let candidate = tanh(gate(&gi, 2) + r * gate(&gh, 2));
        candidate.clone() + z * (h - candidate)
    }
}
