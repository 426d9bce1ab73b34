//! The learned encoder: its pre-training targets, the cache of its frozen part, and a
//! pre-trained backbone that stays frozen while the navigator trains around it.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use neonav_env::scene::Modality;
use neonav_env::testing::corridor_with_images;
use neonav_model::backbone;
use neonav_model::config::{BackboneConfig, Fusion, NetworkConfig, Variant};
use neonav_model::recipe::BackboneRecipe;
use neonav_model::training::pooled::PooledImages;
use neonav_model::training::pretrain::{
    BANDS, PretrainOptions, band_shares, distance_bucket, pretrain,
};
use neonav_model::training::run::{checkpoints_dir, train};

use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_model::config::LossConfig;
use neonav_model::training::batch::make_batch;
use neonav_model::training::rollouts::RolloutConfig;
use neonav_model::training::trainer::{OptimConfig, Trainer};

use super::common::{Perturb, assert_close, values};
use super::{collector_on, tiny_run};

/// The weights of a CNN encoder's first convolution and last layer, for comparing.
fn cnn_weights(e: &neonav_model::layers::encoder::Encoder) -> Vec<f32> {
    let mut all = values(e.fc.weight.val());
    all.extend(values(e.convs[0].weight.val()));
    all
}

fn tiny_backbone() -> BackboneConfig {
    BackboneConfig::new().with_cnn_width(4).with_feature(8)
}

#[test]
fn distance_classes_and_band_shares_match_a_hand_computation() {
    let classes: Vec<usize> = [0, 1, 2, 3, 5, 6, 10, 11, 20, 21, 400]
        .iter()
        .map(|&d| distance_bucket(d))
        .collect();
    assert_eq!(classes, [0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]);
    // A 4×4 mask: column c holds class c in rows 0–1 and class 0 below; ids past the
    // class count (9) fold into the last class.
    let mut mask = vec![0u8; 16];
    for c in 0..4 {
        mask[c] = c as u8;
        mask[4 + c] = if c == 3 { 9 } else { c as u8 };
    }
    let shares = band_shares(&mask, 4, 4);
    assert_eq!(shares.len(), BANDS * 4);
    // Band 0: all class 0. Band 1: half class 1, half class 0. Band 3: half class 3.
    assert_eq!(&shares[0..4], &[1.0, 0.0, 0.0, 0.0]);
    assert_eq!(&shares[4..8], &[0.5, 0.5, 0.0, 0.0]);
    assert_eq!(&shares[12..16], &[0.5, 0.0, 0.0, 0.5]);
}

#[test]
fn cached_backbone_inputs_equal_the_live_encoders() {
    let dev = Device::flex();
    let scene = corridor_with_images(3, 16);
    let model = NetworkConfig::preset("tiny-pooled")
        .unwrap()
        .with_variant(Variant::NoVg)
        .with_fusion(Fusion::recorded(Fusion::Compare))
        .with_backbone(Some(tiny_backbone()))
        .init(&dev)
        .unwrap()
        .map(&mut Perturb);
    // The pooled 4×4 grid of 2 depth channels, then the backbone's 8 features.
    assert_eq!(model.phi.frozen_width(), 2 * 16 + 8);
    let cache = PooledImages::from_encoder(&scene, Modality::Depth, &model.phi, &dev).unwrap();
    let n = scene.num_views();
    assert_eq!(cache.num_views(), n);
    let mut full = Vec::new();
    let mut cached = Vec::new();
    for v in 0..n as u32 {
        scene
            .model_input_into(v, Modality::Depth, &mut full)
            .unwrap();
        cached.extend_from_slice(cache.view(v).unwrap());
    }
    let live = model.phi.forward(Tensor::from_data(
        TensorData::new(full, [n, 2, 16, 16]),
        &dev,
    ));
    let from_cache = model.phi.forward(Tensor::from_data(
        TensorData::new(cached, [n, 2 * 16 + 8, 1, 1]),
        &dev,
    ));
    assert_close(
        &values(from_cache),
        &values(live),
        "features from the cache",
    );
    // The backbone is part of the input: different backbone weights, different features.
    let other = model.clone().map(&mut Perturb);
    let moved = PooledImages::from_encoder(&scene, Modality::Depth, &other.phi, &dev).unwrap();
    assert_ne!(moved.view(0), cache.view(0));
    // Which is how a worker tells a cache made under another backbone.
    assert!(
        cache
            .encoded_by(&scene, Modality::Depth, &model.phi, &dev)
            .unwrap()
    );
    assert!(
        !cache
            .encoded_by(&scene, Modality::Depth, &other.phi, &dev)
            .unwrap()
    );
}

#[test]
fn a_pretrained_backbone_stays_frozen_while_the_navigator_trains() {
    let (data, run, mut o) = tiny_run(10);
    let encoder_dir = run.path().join("encoder");
    let mut p = PretrainOptions::new(data.path().to_path_buf(), encoder_dir.clone());
    p.eval_data = Some(data.path().to_path_buf());
    p.modality = Modality::Depth;
    p.backbone = tiny_backbone();
    p.steps = 3;
    p.batch = 8;
    p.eval_pairs = 20;
    let dev = Device::flex().autodiff();
    let mut seen = Vec::new();
    let report = pretrain(&p, &dev, |line| seen.push(line.step)).unwrap();
    assert_eq!(seen, [1, 2, 3]);
    let scores = report.held_out.expect("held-out pairs were scored");
    assert_eq!(scores.pairs, 20);
    assert!((0.0..=1.0).contains(&scores.accuracy) && scores.within_one >= scores.accuracy);
    // Nothing trained is overwritten.
    let again = pretrain(&p, &dev, |_| {}).unwrap_err().to_string();
    assert!(again.contains("already holds a backbone"), "{again}");

    o.recipe.preset = "tiny-pooled".parse().unwrap();
    o.recipe.variant = Variant::NoVg;
    o.recipe.rollout.expert_states = true;
    o.recipe.rollout.segments = 4;
    o.recipe.rollout.segment_len = 1;
    o.recipe.backbone = Some(BackboneRecipe {
        weights: encoder_dir.display().to_string(),
        cnn_width: 4,
        feature: 8,
    });
    o.steps = 2;
    o.checkpoint_every = 2;
    o.eval_every = 0;
    let trainer = train(&o, &dev, |_| {}).unwrap();
    assert_eq!(trainer.step, 2);
    let (file, _) = backbone::load(&encoder_dir, &Device::flex()).unwrap();
    let trained = &trainer.model.valid().phi.backbone[0];
    assert_eq!(
        cnn_weights(trained),
        cnn_weights(&file),
        "the backbone moved in training"
    );
    assert!(checkpoints_dir(run.path()).join("step-0000000002").exists());

    // A recipe whose backbone is not the file's is refused, naming what differs.
    let run2 = tempfile::tempdir().unwrap();
    let mut o2 = o.clone();
    o2.run = run2.path().to_path_buf();
    o2.steps = 1;
    o2.recipe.backbone.as_mut().unwrap().feature = 16;
    let Err(err) = train(&o2, &dev, |_| {}) else {
        panic!("a backbone of another shape trained");
    };
    let err = err.to_string();
    assert!(err.contains("backbone"), "{err}");
    // A CNN preset has no pooled grid for a backbone to join.
    o2.recipe.preset = "tiny".parse().unwrap();
    let err = o2.recipe.check().unwrap_err().to_string();
    assert!(err.contains("preset pooled"), "{err}");
}

#[test]
fn an_update_from_full_images_leaves_the_backbone_as_it_was() {
    // The learner trains from shards' images, not from a cache: the backbone runs inside
    // the update there, and only the learned layers may move.
    let dev = Device::flex().autodiff();
    let network = NetworkConfig::preset("tiny-pooled")
        .unwrap()
        .with_variant(Variant::NoVg)
        .with_backbone(Some(tiny_backbone()));
    let mut trainer = Trainer::new(
        network,
        LossConfig::reference(),
        OptimConfig::default(),
        &dev,
    )
    .unwrap();
    let scene = corridor_with_images(4, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments: 8,
        segment_len: 1,
        expert_states: true,
        ..RolloutConfig::default()
    };
    let steps: Vec<_> = collector_on(&scene, &experts, config, 3)
        .collect_states()
        .unwrap()
        .into_iter()
        .flat_map(|s| s.steps)
        .collect();
    let refs: Vec<_> = steps.iter().collect();
    let batch = make_batch(&refs, &[&scene], Modality::Depth, &dev).unwrap();
    let before = trainer.model.valid();
    for _ in 0..3 {
        trainer.update(&batch).unwrap();
    }
    let after = trainer.model.valid();
    assert_eq!(
        cnn_weights(&after.phi.backbone[0]),
        cnn_weights(&before.phi.backbone[0]),
        "the backbone moved"
    );
    assert_ne!(
        values(after.phi.fc.weight.val()),
        values(before.phi.fc.weight.val()),
        "the learned layers did not train"
    );
}
