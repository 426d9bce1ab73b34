//! What a run records of its recipe and what it refuses before it writes anything.

use super::*;

#[test]
fn a_run_takes_the_stop_weight_it_is_given_and_refuses_a_bad_one() {
    let (_data, run, mut o) = one_update_run();
    let dev = Device::flex().autodiff();
    o.recipe.loss = "balanced".parse().unwrap();
    o.recipe.stop_weight = Some(0.0);
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("stop_weight"), "{err}");
    o.recipe.stop_weight = Some(3.0);
    train(&o, &dev, |_| {}).unwrap();
    let (_, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.loss.stop_weight, 3.0);
    assert_eq!(
        LossConfig::named("balanced").unwrap().stop_weight,
        neonav_model::config::BALANCED_STOP_WEIGHT
    );
}

#[test]
fn a_run_records_its_gradient_clip_and_refuses_a_bad_one_before_writing_anything() {
    let (_data, run, mut o) = one_update_run();
    let dev = Device::flex().autodiff();
    o.recipe.optim.max_grad_norm = Some(-1.0);
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("max_grad_norm"), "{err}");
    assert!(!run.path().join("metrics.jsonl").exists());
    assert!(!checkpoints_dir(run.path()).exists());
    o.recipe.optim.max_grad_norm = None;
    train(&o, &dev, |_| {}).unwrap();
    let (_, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.optim.max_grad_norm, None);
    // Checkpoints written before the switch hold a number, which reads as that clip.
    let old: OptimConfig = serde_json::from_str(
        r#"{"learning_rate":0.0001,"alpha":0.99,"epsilon":1e-5,"max_grad_norm":0.5}"#,
    )
    .unwrap();
    assert_eq!(old, OptimConfig::default());
}

#[test]
fn a_run_keeps_its_latent_std_and_older_checkpoints_read_as_the_reference() {
    let (_data, run, mut o) = one_update_run();
    let dev = Device::flex().autodiff();
    o.recipe.latent_std = LatentStd::Softplus;
    train(&o, &dev, |_| {}).unwrap();
    let (dir, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.network.latent_std, Some(LatentStd::Softplus));
    let (model, _) = checkpoint::load_model(&dir, &dev).unwrap();
    assert_eq!(model.latent_std, LatentStd::Softplus);
    // Resuming with the other sampling is another network.
    o.resume = true;
    o.steps = 2;
    o.recipe.latent_std = LatentStd::ExpHalf;
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("--latent-std"), "{err}");
    o.recipe.latent_std = LatentStd::Softplus;
    assert_eq!(train(&o, &dev, |_| {}).unwrap().step, 2);

    // A network config written before the switch existed has no such field.
    let mut json = serde_json::to_value(NetworkConfig::preset("small").unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("latent_std");
    let old: NetworkConfig = serde_json::from_value(json).unwrap();
    assert_eq!(old.latent_std, None);
    assert_eq!(
        old.init(&Device::flex()).unwrap().latent_std,
        LatentStd::ExpHalf
    );
}

#[test]
fn a_centring_run_keeps_its_mean_image_in_checkpoints_and_refuses_to_resume_without_it() {
    let (_data, run, mut o) = one_update_run();
    let dev = Device::flex().autodiff();
    o.recipe.center_input = true;
    train(&o, &dev, |_| {}).unwrap();
    let (dir, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.network.center_input, Some(true));
    let (model, _) = checkpoint::load_model(&dir, &dev).unwrap();
    let mean_of = |m: &neonav_model::NeoNav| {
        m.phi
            .input_mean
            .as_ref()
            .expect("a centring network holds a mean image")
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let mean = mean_of(&model);
    // Depth over its range and the validity mask both lie in [0, 1], and so does their mean.
    assert!(mean.iter().all(|v| (0.0..=1.0).contains(v)), "{mean:?}");
    assert!(
        mean.iter().any(|&v| v > 0.0),
        "the mean image was never set"
    );
    // A resumed run keeps the mean it was started with.
    o.resume = true;
    o.steps = 2;
    let resumed = train(&o, &dev, |_| {}).unwrap();
    assert_eq!(resumed.step, 2);
    assert_eq!(mean_of(&resumed.model), mean);
    // Without the switch it is another network.
    o.recipe.center_input = false;
    o.steps = 3;
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("--center-input"), "{err}");
    // A network config written before the switch existed has no such field.
    let mut json = serde_json::to_value(NetworkConfig::preset("small").unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("center_input");
    let old: NetworkConfig = serde_json::from_value(json).unwrap();
    assert!(!old.centers_input());
    assert!(old.init(&Device::flex()).unwrap().phi.input_mean.is_none());
}

#[test]
fn training_refuses_a_modality_the_scenes_lack() {
    use neonav_env::Modality;
    use neonav_model::training::run::check_modality;
    let with_rgb = corridor_with_images(3, 16);
    let mut depth_only = corridor_with_images(3, 16);
    depth_only.observations.rgb = None;
    for modality in [Modality::Depth, Modality::Rgb, Modality::RgbD] {
        check_modality([&with_rgb], modality).unwrap();
    }
    check_modality([&with_rgb, &depth_only], Modality::Depth).unwrap();
    for modality in [Modality::Rgb, Modality::RgbD] {
        let err = check_modality([&with_rgb, &depth_only], modality)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("corridor") && err.contains("modality"),
            "{err}"
        );
    }
}
