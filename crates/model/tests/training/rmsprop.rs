//! RMSprop in one pass: the same updates as burn's `RmsProp` with PyTorch's settings, and the
//! same optimiser state, so a state written by either continues under the other.

use burn::nn::{Linear, LinearConfig};
use burn::optim::{GradientsParams, ModuleOptimizer, RmsPropConfig};
use burn::tensor::{Distribution, Tensor};
use neonav_model::training::trainer::rmsprop;

use super::*;

fn burns_rmsprop(config: &OptimConfig) -> ModuleOptimizer {
    RmsPropConfig::new()
        .with_alpha(config.alpha as f32)
        .with_epsilon(config.epsilon as f32)
        .with_momentum(0.0)
        .init()
}

/// One update of `model` from the gradient of a fixed random objective at `seed`.
fn stepped(optim: &mut ModuleOptimizer, model: Linear, seed: u64, device: &Device) -> Linear {
    // Read before seeding: the first read initialises the (lazy) weights, which draws.
    let [inputs, outputs] = model.weight.dims();
    device.seed(seed);
    let x = Tensor::<2>::random([5, inputs], Distribution::Normal(0.0, 1.0), device);
    let weights = Tensor::<2>::random([5, outputs], Distribution::Normal(0.0, 1.0), device);
    let loss = (model.forward(x).tanh() * weights).sum();
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    optim.step(1e-2, model, grads)
}

fn parameters(model: &Linear) -> Vec<f32> {
    let mut values = common::values(model.weight.val());
    values.extend(common::values(model.bias.as_ref().unwrap().val()));
    values
}

/// On a small layer and on one of 75,250 values, which the one pass splits into chunks
/// over the threads (the last one shorter).
#[test]
fn one_pass_rmsprop_updates_as_burns_and_continues_from_its_state() {
    for (inputs, outputs) in [(6, 3), (300, 250)] {
        updates_as_burns_and_continues_from_its_state(inputs, outputs);
    }
}

fn updates_as_burns_and_continues_from_its_state(inputs: usize, outputs: usize) {
    let device = Device::flex().autodiff();
    let config = OptimConfig::default();
    let start = LinearConfig::new(inputs, outputs).init(&device);
    let (mut ours, mut burns) = (rmsprop(&config), burns_rmsprop(&config));
    let (mut a, mut b) = (start.clone(), start.clone());
    for seed in 0..4 {
        a = stepped(&mut ours, a, seed, &device);
        b = stepped(&mut burns, b, seed, &device);
        common::assert_close(
            &parameters(&a),
            &parameters(&b),
            &format!("{inputs}x{outputs} step {seed}"),
        );
    }
    // The parameters moved: the comparison is not between two untouched models.
    assert!(
        parameters(&a)
            .iter()
            .zip(parameters(&start))
            .any(|(x, y)| (x - y).abs() > 1e-3)
    );

    // Each one's state, loaded into the other, steps as the original would.
    let from_ours = burns_rmsprop(&config).from_bytes(ours.into_bytes().unwrap());
    let from_burns = rmsprop(&config).from_bytes(burns.into_bytes().unwrap());
    for (name, mut original, mut loaded) in [
        ("ours into burn's", ours, from_ours.unwrap()),
        ("burn's into ours", burns, from_burns.unwrap()),
    ] {
        let continued = stepped(&mut original, a.clone(), 9, &device);
        let resumed = stepped(&mut loaded, a.clone(), 9, &device);
        common::assert_close(&parameters(&resumed), &parameters(&continued), name);
        // A fresh state steps differently: the loaded one was really used.
        let fresh = stepped(&mut rmsprop(&config), a.clone(), 9, &device);
        assert!(
            parameters(&fresh)
                .iter()
                .zip(parameters(&continued))
                .any(|(x, y)| (x - y).abs() > 1e-5),
            "{name}"
        );
    }
}
