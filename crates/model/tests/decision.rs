//! The packed decision plan against the network's own heads: same logits and target-checker
//! outputs for every variant, with and without a previous action, on layers small enough
//! for one thread and large enough to be split over the threads.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Distribution, Tensor};
use neonav_model::batch::one_hot;
use neonav_model::config::{LatentStd, NetworkConfig, Variant};
use neonav_model::decision::DecisionPlan;
use neonav_model::network::NeoNav;
use neonav_model::policy::Agent;

/// Adds noise to every float parameter, so that biases are not the initial zeros.
struct Perturb;

impl ModuleMapper for Perturb {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| {
            let noise = Tensor::random(t.dims(), Distribution::Normal(0.0, 0.05), &t.device());
            t + noise
        })
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn assert_close(planned: &[f32], reference: &[f32], what: &str) {
    assert_eq!(planned.len(), reference.len(), "{what}");
    for (i, (a, b)) in planned.iter().zip(reference).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
            "{what}[{i}]: plan {a}, heads {b}"
        );
    }
}

fn compare(model: &NeoNav, dev: &Device, previous: Option<usize>) {
    let f = model.feature;
    let views = Tensor::<2>::random([4, f], Distribution::Normal(0.0, 1.0), dev);
    let target = Tensor::<2>::random([1, f], Distribution::Normal(0.0, 1.0), dev);
    let first_layer =
        (model.fuse_view_part(views.clone()) + model.fuse_target_part(target)).reshape([1, 4, f]);
    let current = views.narrow(0, 0, 1);
    let eps = Tensor::<2>::random([1, f], Distribution::Normal(0.0, 1.0), dev);
    let prev = one_hot(std::iter::once(previous), dev);
    let (logits, target_check) =
        model.act_from_parts(current.clone(), first_layer.clone(), prev, eps.clone());

    let plan = DecisionPlan::new(model).unwrap();
    let view_part = model
        .controller_view_part(current)
        .map(values)
        .unwrap_or_default();
    assert_eq!(
        plan.uses_controller_view_part(),
        model.variant != Variant::TdA3cIl
    );
    let decision = plan
        .decide(&values(first_layer), &view_part, previous, &values(eps))
        .unwrap();
    let what = format!(
        "{} (F = {f}, previous {previous:?}, latent {:?})",
        model.variant, model.latent_std
    );
    assert_close(&decision.logits, &values(logits), &format!("{what} logits"));
    match (decision.target_check, target_check) {
        (Some(planned), Some(reference)) => assert_close(
            &planned,
            &values(reference),
            &format!("{what} target check"),
        ),
        (None, None) => {}
        (planned, reference) => panic!(
            "{what}: plan has a target checker {}, heads {}",
            planned.is_some(),
            reference.is_some()
        ),
    }
}

#[test]
fn the_plan_decides_as_the_heads_do_for_every_variant() {
    let dev = Device::flex();
    // 16: every layer on one thread; 192: the posterior's and the target checker's first
    // layers (768 × 384) split over the threads.
    for feature in [16, 192] {
        for variant in Variant::ALL.into_iter().filter(|v| *v != Variant::Random) {
            for latent_std in [None, Some(LatentStd::Softplus)] {
                let cfg = NetworkConfig::preset("tiny")
                    .unwrap()
                    .with_feature(feature)
                    .with_variant(variant)
                    .with_latent_std(latent_std);
                let model = cfg.init(&dev).unwrap().map(&mut Perturb);
                for previous in [None, Some(0), Some(6)] {
                    compare(&model, &dev, previous);
                }
            }
        }
    }
}

#[test]
fn a_decision_with_inputs_of_the_wrong_size_is_refused() {
    let dev = Device::flex();
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let plan = DecisionPlan::new(&model).unwrap();
    let f = model.feature;
    let view_part = vec![0.0; 2 * f];
    assert!(
        plan.decide(&vec![0.0; 3 * f], &view_part, None, &vec![0.0; f])
            .is_err()
    );
    assert!(
        plan.decide(&vec![0.0; 4 * f], &view_part, None, &vec![0.0; f - 1])
            .is_err()
    );
    assert!(
        plan.decide(&vec![0.0; 4 * f], &view_part[1..], None, &vec![0.0; f])
            .is_err()
    );
    assert!(
        plan.decide(&vec![0.0; 4 * f], &view_part, Some(7), &vec![0.0; f])
            .is_err()
    );
    assert!(
        plan.decide(&vec![0.0; 4 * f], &view_part, Some(6), &vec![0.0; f])
            .is_ok()
    );
}

#[test]
fn an_agent_plans_on_flex_and_nowhere_else() {
    let dev = Device::flex();
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    assert!(Agent::plan_for(&model, &dev).unwrap().is_some());
    // A training run's inference device is its autodiff device without autodiff.
    let inference = dev.clone().autodiff().without_autodiff();
    assert!(Agent::plan_for(&model, &inference).unwrap().is_some());
    assert!(Agent::plan_for(&model, &dev.autodiff()).unwrap().is_none());
}
