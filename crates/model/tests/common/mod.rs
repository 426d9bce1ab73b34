//! Helpers the model's test files share.

use burn::module::{ModuleMapper, Param};
use burn::tensor::{Distribution, Tensor};

/// Adds noise to every float parameter, so that biases are not the initial zeros.
pub struct Perturb;

impl ModuleMapper for Perturb {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| {
            let noise = Tensor::random(t.dims(), Distribution::Normal(0.0, 0.05), &t.device());
            t + noise
        })
    }
}

pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

/// Equal within 1e-4, relative to the reference's size.
pub fn assert_close(got: &[f32], reference: &[f32], what: &str) {
    assert_eq!(got.len(), reference.len(), "{what}");
    for (i, (a, b)) in got.iter().zip(reference).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
            "{what}[{i}]: {a} against {b}"
        );
    }
}
