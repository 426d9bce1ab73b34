//! The packed decision plan against the network's own heads: same logits and target-checker
//! outputs for every variant, with and without a previous action, on layers small enough
//! for one thread and large enough to be split over the threads; from fresh CNN features
//! (`FeatureHeads`), the collision head too.

mod common;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use neonav_model::acting::agent::Agent;
use neonav_model::acting::decision::{DecisionPlan, FeatureHeads};
use neonav_model::config::{LatentStd, NetworkConfig, Variant};
use neonav_model::network::NeoNav;
use neonav_model::training::batch::one_hot;

use common::{Perturb, assert_close, values};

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
    assert_same_head(
        decision.target_check,
        target_check,
        &format!("{what} target check"),
    );
}

/// Seeds the backend's generator and holds it while the caller draws. The same weights and
/// inputs every run: unseeded, about one run in thirty landed a sum of hundreds of products
/// just past the tolerance, a failure no one could reproduce. The generator is one for the
/// process and these tests run on threads side by side, hence the lock.
fn seeded(dev: &Device, seed: u64) -> std::sync::MutexGuard<'static, ()> {
    static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let held = GENERATOR.lock().unwrap_or_else(|e| e.into_inner());
    dev.seed(seed);
    held
}

#[test]
fn the_plan_decides_as_the_heads_do_for_every_variant() {
    let dev = Device::flex();
    let _draws = seeded(&dev, 0);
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

fn assert_same_head(planned: Option<Vec<f32>>, reference: Option<Tensor<2>>, what: &str) {
    match (planned, reference) {
        (Some(planned), Some(reference)) => assert_close(&planned, &values(reference), what),
        (None, None) => {}
        (planned, reference) => panic!(
            "{what}: plan has it {}, heads {}",
            planned.is_some(),
            reference.is_some()
        ),
    }
}

#[test]
fn a_decision_from_features_gives_what_every_head_gives() {
    let dev = Device::flex();
    let _draws = seeded(&dev, 1);
    for feature in [16, 192] {
        for variant in Variant::ALL.into_iter().filter(|v| *v != Variant::Random) {
            let cfg = NetworkConfig::preset("tiny")
                .unwrap()
                .with_feature(feature)
                .with_variant(variant);
            let model = cfg.init(&dev).unwrap().map(&mut Perturb);
            let plan = DecisionPlan::new(&model).unwrap();
            let heads = FeatureHeads::new(&model).unwrap();
            let f = feature;
            let views = Tensor::<2>::random([4, f], Distribution::Normal(0.0, 1.0), &dev);
            let target = Tensor::<2>::random([1, f], Distribution::Normal(0.0, 1.0), &dev);
            let eps = Tensor::<2>::random([1, f], Distribution::Normal(0.0, 1.0), &dev);
            for previous in [None, Some(3)] {
                let out = model.heads(
                    views.clone().reshape([1, 4, f]),
                    target.clone(),
                    one_hot(std::iter::once(previous), &dev),
                    eps.clone(),
                    None,
                );
                let full = heads
                    .decide(
                        &plan,
                        &values(views.clone()),
                        &values(target.clone()),
                        previous,
                        &values(eps.clone()),
                    )
                    .unwrap();
                let what = format!("{variant} (F = {f}, previous {previous:?})");
                assert_close(
                    &full.decision.logits,
                    &values(out.logits),
                    &format!("{what} logits"),
                );
                assert_same_head(
                    full.decision.target_check,
                    out.target_check,
                    &format!("{what} target check"),
                );
                assert_same_head(full.collision, out.collision, &format!("{what} collision"));
            }
            let short = heads.decide(&plan, &vec![0.0; 3 * f], &vec![0.0; f], None, &vec![0.0; f]);
            assert!(short.is_err(), "{variant}: three views refused");
        }
    }
}

#[test]
fn a_decision_with_inputs_of_the_wrong_size_is_refused() {
    let dev = Device::flex();
    let _draws = seeded(&dev, 2);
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
    let _draws = seeded(&dev, 3);
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    assert!(Agent::plan_for(&model, &dev).unwrap().is_some());
    // A training run's inference device is its autodiff device without autodiff.
    let inference = dev.clone().autodiff().without_autodiff();
    assert!(Agent::plan_for(&model, &inference).unwrap().is_some());
    assert!(Agent::plan_for(&model, &dev.autodiff()).unwrap().is_none());
}
