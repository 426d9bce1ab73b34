//! The transfer recipe's parts: the pooled encoder and its per-scene cache, the comparison
//! fusion, expert-labelled state sampling, weights-only export, fine-tuning, and resumes
//! refused when a switch differs.

mod common;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use neonav_env::Action;
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::scene::Modality;
use neonav_env::tasks::SamplerConfig;
use neonav_env::testing::corridor_with_images;
use neonav_model::acting::agent::Agent;
use neonav_model::acting::decision::fusion_input;
use neonav_model::checkpoint::{self, OPTIMIZER, WEIGHTS};
use neonav_model::config::{Fusion, NetworkConfig, Variant};
use neonav_model::recipe::{Preset, Recipe};
use neonav_model::training::pooled::{PooledImages, pool_into};
use neonav_model::training::rollouts::{
    Collector, MAX_STATE_ACTIONS, NEAR_STATE_ACTIONS, RolloutConfig,
};
use neonav_model::training::run::{RECIPE_KEY, TrainOptions, checkpoints_dir, train};

use common::{Perturb, assert_close, values};

fn compare_network(variant: Variant) -> NetworkConfig {
    NetworkConfig::preset("tiny-pooled")
        .unwrap()
        .with_variant(variant)
        .with_fusion(Fusion::recorded(Fusion::Compare))
}

#[test]
fn pooling_takes_block_means_channel_by_channel() {
    // Two 4×4 channels holding 0..16 and 100..116, pooled to 2×2.
    let pixels: Vec<f32> = (0..16).chain(100..116).map(|v| v as f32).collect();
    let mut out = Vec::new();
    pool_into(&pixels, 2, 4, 2, &mut out);
    // The top-left block of the first channel is 0, 1, 4, 5.
    let want = [2.5, 4.5, 10.5, 12.5, 102.5, 104.5, 110.5, 112.5];
    assert_eq!(out, want);
}

#[test]
fn cached_pooled_features_equal_the_live_encoders() {
    let dev = Device::flex();
    let scene = corridor_with_images(3, 16);
    let model = compare_network(Variant::NoVg)
        .init(&dev)
        .unwrap()
        .map(&mut Perturb);
    let cache = PooledImages::from_scene(&scene, Modality::Depth, 4).unwrap();
    assert_eq!(cache.num_views(), scene.num_views());
    let n = scene.num_views();
    let mut full = Vec::new();
    let mut pooled = Vec::new();
    for v in 0..n as u32 {
        scene
            .model_input_into(v, Modality::Depth, &mut full)
            .unwrap();
        pooled.extend_from_slice(cache.view(v).unwrap());
    }
    let live = model.phi.forward(Tensor::from_data(
        TensorData::new(full, [n, 2, 16, 16]),
        &dev,
    ));
    let cached = model.phi.forward(Tensor::from_data(
        TensorData::new(pooled, [n, 2, 4, 4]),
        &dev,
    ));
    assert_close(&values(cached), &values(live), "features from the cache");
    // A grid that does not divide the images is refused, naming the scene.
    let err = PooledImages::from_scene(&scene, Modality::Depth, 5).unwrap_err();
    assert!(err.to_string().contains(scene.name()), "{err}");
}

#[test]
fn comparison_features_match_a_hand_computation() {
    let views = [1.0, -2.0, 0.5, 3.0];
    let target = [2.0, 1.0];
    let got = fusion_input(Fusion::Compare, &views, &target);
    #[rustfmt::skip]
    let want = [
        1.0, -2.0, 2.0, 1.0, 1.0, 3.0, 2.0, -2.0,
        0.5, 3.0, 2.0, 1.0, 1.5, 2.0, 1.0, 3.0,
    ];
    assert_eq!(got, want);
    assert_eq!(
        fusion_input(Fusion::Concat, &views, &target),
        [1.0, -2.0, 2.0, 1.0, 0.5, 3.0, 2.0, 1.0]
    );

    // The network's fusion layer reads the same features.
    let dev = Device::flex();
    let model = compare_network(Variant::NoVg)
        .init(&dev)
        .unwrap()
        .map(&mut Perturb);
    let f = model.feature;
    let views = Tensor::<2>::random([4, f], Distribution::Normal(0.0, 1.0), &dev);
    let target = Tensor::<2>::random([1, f], Distribution::Normal(0.0, 1.0), &dev);
    let first = model.fuse_first_layer(views.clone().reshape([1, 4, f]), target.clone());
    let input = fusion_input(Fusion::Compare, &values(views), &values(target));
    let weight = values(model.fuse1.weight.val());
    let bias = values(model.fuse1.bias.as_ref().unwrap().val());
    let mut want = Vec::new();
    for row in input.chunks_exact(4 * f) {
        for o in 0..f {
            let dot: f32 = row
                .iter()
                .enumerate()
                .map(|(i, x)| x * weight[i * f + o])
                .sum();
            want.push(dot + bias[o]);
        }
    }
    assert_close(&values(first), &want, "fc1 over comparison features");
}

#[test]
fn an_agent_with_comparison_fusion_decides_as_the_heads_do() {
    let scene = corridor_with_images(3, 16);
    let target_view = scene.target(0).view;
    for variant in [Variant::NoVg, Variant::Ours, Variant::TdA3cIl] {
        let dev = Device::flex();
        let model = compare_network(variant)
            .init(&dev)
            .unwrap()
            .map(&mut Perturb);
        let panorama = scene.panorama(1).unwrap();
        let mut images = Vec::new();
        for v in panorama.iter().chain([&target_view]) {
            scene
                .model_input_into(*v, Modality::Depth, &mut images)
                .unwrap();
        }
        let feats = model.phi.forward(Tensor::from_data(
            TensorData::new(images, [5, 2, 16, 16]),
            &dev,
        ));
        let f = model.feature;
        let views = feats.clone().narrow(0, 0, 4).reshape([1, 4, f]);
        let target = feats.narrow(0, 4, 1);
        let previous = neonav_model::training::batch::one_hot(std::iter::once(Some(2)), &dev);
        let eps = Tensor::<2>::zeros([1, f], &dev);
        let out = model.heads(views, target, previous, eps, None);
        // Greedy acting uses ε = 0, as above; on flex through the plan.
        let mut agent = Agent::new(&model, &dev, Modality::Depth, 0, true).unwrap();
        let (logits, stop) = agent
            .evaluate(&scene, panorama, target_view, Some(Action::Left))
            .unwrap();
        assert_close(&logits, &values(out.logits), &format!("{variant} logits"));
        if let Some(check) = out.target_check {
            let reached = values(check)[1];
            let want = 1.0 / (1.0 + (-reached).exp());
            assert!((stop.unwrap() - want).abs() < 1e-4, "{variant} stop");
        }
    }
}

#[test]
fn sampled_states_carry_an_optimal_label_and_lie_near_the_goal() {
    let scene = corridor_with_images(12, 4);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments: 40,
        segment_len: 5,
        expert_states: true,
        near_probability: Some(0.5),
        ..RolloutConfig::default()
    };
    let mut collector = Collector::new(
        vec![(&scene, &experts)],
        SamplerConfig::default(),
        config,
        3,
    )
    .unwrap();
    let segments = collector.collect_states().unwrap();
    assert_eq!(segments.len(), 40);
    let (mut near, mut stops, mut without_previous) = (0, 0, 0);
    for step in segments.iter().flat_map(|s| &s.steps) {
        let expert = experts.target(0);
        let view = step.panorama[0];
        let d = expert.distance(view).unwrap();
        assert_eq!(step.distance, d);
        assert!(d <= MAX_STATE_ACTIONS);
        assert!(
            expert.optimal_actions(view).contains(step.label),
            "{step:?}"
        );
        assert_eq!(step.stop, d == 0);
        assert_eq!(step.stop, step.label == Action::Stop);
        if step.label != Action::Stop {
            assert_eq!(Some(step.next_view), scene.next(view, step.label));
        }
        near += (d <= NEAR_STATE_ACTIONS) as usize;
        stops += step.stop as usize;
        without_previous += step.previous.is_none() as usize;
    }
    // Half the states are drawn within 3 actions of the goal, the rest anywhere within 40
    // of the corridor (11 positions, 3 of them within 3 actions).
    assert!((100..200).contains(&near), "{near} near states of 200");
    assert!(stops > 0 && without_previous > 0 && without_previous < 100);
}

/// A tiny dataset, a run directory and options for one update of the recipe on them.
fn recipe_run() -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), 10).unwrap();
    let run = tempfile::tempdir().unwrap();
    let mut o = TrainOptions::new(data.path().to_path_buf(), run.path().to_path_buf());
    o.recipe.preset = "tiny-pooled".parse().unwrap();
    o.recipe.variant = Variant::NoVg;
    o.recipe.modality = Modality::RgbD;
    o.recipe.fusion = Fusion::Compare;
    o.steps = 1;
    o.checkpoint_every = 1;
    o.eval_every = 1;
    o.eval_tasks = 2;
    o.recipe.rollout.expert_states = true;
    o.recipe.rollout.segments = 8;
    o.recipe.rollout.segment_len = 1;
    (data, run, o)
}

#[test]
fn the_recipe_trains_and_a_resume_with_another_fusion_is_refused() {
    let (_data, run, mut o) = recipe_run();
    let dev = Device::flex().autodiff();
    train(&o, &dev, |_| {}).unwrap();
    let (dir, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.network.fusion, Some(Fusion::Compare));
    assert_eq!(meta.network.pooled_grid, Some(4));
    // The checkpoint keeps the whole recipe.
    let kept: Recipe = serde_json::from_value(meta.extra[RECIPE_KEY].clone()).unwrap();
    assert_eq!(kept, o.recipe);
    assert!(
        checkpoint::load_model(&dir, &dev)
            .unwrap()
            .0
            .phi
            .is_pooled()
    );
    o.resume = true;
    o.steps = 2;
    o.recipe.fusion = Fusion::Concat;
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("fusion"), "{err}");
    o.recipe.fusion = Fusion::Compare;
    assert_eq!(train(&o, &dev, |_| {}).unwrap().step, 2);
}

#[test]
fn an_export_holds_the_weights_only_and_a_new_run_starts_from_it() {
    let (data, run, o) = recipe_run();
    let dev = Device::flex().autodiff();
    let trained = train(&o, &dev, |_| {}).unwrap();
    let (src, _) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    let out = tempfile::tempdir().unwrap();
    let export = out.path().join("model");
    checkpoint::export_weights(&src, &export, Default::default()).unwrap();
    let meta = checkpoint::verify(&export).unwrap();
    assert!(meta.files.contains_key(WEIGHTS) && !meta.files.contains_key(OPTIMIZER));
    assert!(!export.join(OPTIMIZER).exists());
    assert_eq!(meta.step, 1);
    // Exporting over an existing directory is refused.
    assert!(checkpoint::export_weights(&src, &export, Default::default()).is_err());
    // A learner's resend table stays with its run; the rest of `extra` goes along.
    let learner_dir = out.path().join("learner");
    let learner_src = checkpoint::save(
        &learner_dir,
        &trained,
        "tiny",
        serde_json::json!({ checkpoint::INGEST_DEDUP_KEY: {"w/1": {}}, "run_id": "r" }),
    )
    .unwrap();
    let learner_export = out.path().join("from-learner");
    checkpoint::export_weights(&learner_src, &learner_export, Default::default()).unwrap();
    let exported = checkpoint::verify(&learner_export).unwrap().extra;
    assert!(
        exported.get(checkpoint::INGEST_DEDUP_KEY).is_none(),
        "{exported}"
    );
    assert_eq!(exported["run_id"], "r");
    // The weights are the trained ones.
    let (model, _) = checkpoint::load_model(&export, &dev).unwrap();
    assert_eq!(
        values(model.fuse1.weight.val()),
        values(trained.model.fuse1.weight.val())
    );
    // It cannot be resumed, only started from.
    let err = checkpoint::load_trainer(&export, &dev)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("--init-from"), "{err}");
    let fine = tempfile::tempdir().unwrap();
    let mut o2 = TrainOptions::new(data.path().to_path_buf(), fine.path().to_path_buf());
    o2.recipe.preset = "tiny".parse().unwrap();
    o2.init_from = Some(export.clone());
    o2.steps = 1;
    o2.eval_every = 0;
    // The tiny CNN is another network than the export's: refused, naming what differs.
    let err = train(&o2, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("another network"), "{err}");
    assert!(
        err.contains("fusion") || err.contains("pooled_grid"),
        "{err}"
    );
    let mut o3 = o.clone();
    o3.run = fine.path().to_path_buf();
    o3.init_from = Some(export);
    o3.eval_every = 0;
    let started = train(&o3, &dev, |_| {}).unwrap();
    assert_eq!(started.step, 1);
}

#[test]
fn the_shipped_model_loads_verifies_and_finds_goals_in_the_test_homes() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/navigator");
    let meta = checkpoint::verify(&dir).unwrap();
    assert_eq!(meta.preset, "pooled");
    assert_eq!(meta.network.fusion, Some(Fusion::Compare));
    assert!(!meta.files.contains_key(OPTIMIZER));
    let bytes: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(bytes <= 20 << 20, "{bytes} bytes");

    // The default benchmark's test homes and tasks: they depend on the seed, not on how
    // many training homes are generated beside them.
    let data = tempfile::tempdir().unwrap();
    let opts = neonav_env::dataset::GenerateOptions {
        train: 1,
        ..Default::default()
    };
    let config = neonav_env::generator::GeneratorConfig::default();
    neonav_env::dataset::generate_dataset(&config, &opts, data.path(), |_| {}).unwrap();
    let dataset = neonav_env::dataset::Dataset::open(data.path()).unwrap();
    let scenes = dataset.load_split("test").unwrap();
    let tasks = dataset.load_tasks("test", &scenes).unwrap().tasks;
    let experts = dataset.experts(&scenes);
    let pairs: Vec<_> = scenes.iter().zip(&experts).collect();
    let dev = Device::flex();
    let (model, meta) = checkpoint::load_model(&dir, &dev).unwrap();
    let tasks = &tasks[..100];
    let acting = neonav_model::acting::evaluate::Acting::default();
    let results = neonav_model::acting::evaluate::evaluate_model_parallel(
        &model,
        &dev,
        meta.network.modality,
        &pairs,
        tasks,
        acting,
        |_| Ok(()),
    )
    .unwrap();
    let random = neonav_model::acting::evaluate::evaluate_random(&pairs, tasks, 0).unwrap();
    let success = |r: &[neonav_env::episode::EpisodeResult]| r.iter().filter(|e| e.success).count();
    // Random succeeds in about 2 of 100; the shipped model in about a third.
    assert!(
        success(&results) >= success(&random) + 15,
        "{} against random's {}",
        success(&results),
        success(&random)
    );
}

#[test]
fn a_recipe_file_names_only_what_it_changes_and_unknown_fields_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.json");
    std::fs::write(&path, r#"{"preset": "pooled", "rollout": {"segments": 4}}"#).unwrap();
    let r = Recipe::load(&path).unwrap();
    assert_eq!(r.preset, Preset::Pooled);
    assert_eq!(r.rollout.segments, 4);
    assert_eq!(r.rollout.segment_len, Recipe::default().rollout.segment_len);
    assert_eq!(r.optim, Recipe::default().optim);
    // Saved and read back, it is the same recipe.
    let again = dir.path().join("again.json");
    r.save(&again).unwrap();
    assert_eq!(Recipe::load(&again).unwrap(), r);

    for (text, expect) in [
        (r#"{"presett": "pooled"}"#, "presett"),
        (r#"{"preset": "huge"}"#, "huge"),
        (r#"{"optim": {"lr": 1e-3}}"#, "lr"),
        (r#"{"rollout": {"segments": 0}}"#, "segments"),
        (r#"{"stop_weight": -1}"#, "stop_weight"),
        (r#"{"optim": {"learning_rate": 0}}"#, "learning_rate"),
    ] {
        std::fs::write(&path, text).unwrap();
        let err = Recipe::load(&path).unwrap_err().to_string();
        assert!(
            err.contains(expect) && err.contains("r.json"),
            "{text}: {err}"
        );
    }
    let err = "huge".parse::<Preset>().unwrap_err();
    assert!(
        err.contains("paper, small, pooled, tiny, tiny-pooled"),
        "{err}"
    );
}

#[test]
fn the_shipped_model_was_trained_with_the_shipped_recipe() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    assert_eq!(
        Recipe::transfer().unwrap(),
        Recipe::load(&root.join("recipes/transfer.json")).unwrap(),
        "the binary holds the file"
    );
    // models/navigator.md: the memory recipe with the shipped encoder, read as a queue by
    // the learner that trained it.
    let recipe = Recipe::load(&root.join("recipes/memory-encoder-service.json")).unwrap();
    assert!(recipe.rate_limit.is_some_and(|limit| limit.queue));
    assert_eq!(
        recipe.backbone.as_ref().map(|b| b.weights.as_str()),
        Some("models/encoder")
    );
    let paper = Recipe::load(&root.join("recipes/paper.json")).unwrap();
    assert_eq!(
        paper,
        Recipe::default(),
        "recipes/paper.json is the paper-faithful default"
    );
    let meta: checkpoint::CheckpointMeta = serde_json::from_slice(
        &std::fs::read(root.join("models/navigator").join(checkpoint::META)).unwrap(),
    )
    .unwrap();
    assert_eq!(meta.network, recipe.network());
    assert_eq!(meta.loss, recipe.loss_config().unwrap());
    assert_eq!(meta.optim, recipe.optim);
    // The learner keeps the whole recipe; the export records how the model acts beside it.
    let trained: Recipe = serde_json::from_value(meta.extra["recipe"].clone()).unwrap();
    assert_eq!(trained.rollout, recipe.rollout);
    assert_eq!(trained.rate_limit, recipe.rate_limit);
    assert_eq!(trained.backbone, recipe.backbone);
    assert_eq!(meta.preset, recipe.preset.as_str());
}

#[test]
fn the_shipped_encoder_fits_the_recipe_that_names_it() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let recipe = Recipe::load(&root.join("recipes/navigator.json")).unwrap();
    let named = recipe
        .backbone
        .as_ref()
        .expect("recipes/navigator.json names a backbone");
    assert_eq!(named.weights, "models/encoder");
    let network = recipe.network();
    let mut model = network.init(&Device::flex()).unwrap();
    neonav_model::backbone::install(
        &mut model,
        &network,
        &root.join(&named.weights),
        &Device::flex(),
    )
    .unwrap();
    // Everything but the backbone is as the transfer recipe has it.
    let mut transfer = Recipe::transfer().unwrap();
    transfer.backbone = recipe.backbone.clone();
    assert_eq!(transfer, recipe);
    // 8×8 pooled RGB-D and the CNN's 128 features.
    assert_eq!(model.phi.frozen_width(), 5 * 64 + 128);
}

#[test]
fn every_recipe_file_in_recipes_is_a_recipe_whose_network_builds() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let recipe = Recipe::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        recipe
            .network()
            .init(&Device::flex())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        seen += 1;
    }
    assert!(seen >= 7, "only {seen} recipe files in {}", dir.display());
}

#[test]
fn the_main_jobs_recipe_is_the_navigator_recipe_with_a_rate_that_decays_over_its_updates() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let main_job = Recipe::main_job().unwrap();
    assert_eq!(
        Recipe::load(&root.join("recipes/main-job.json")).unwrap(),
        main_job,
        "the binary holds the file"
    );
    // The shipped encoder, read from where the README's commands run.
    let named = main_job.backbone.as_ref().expect("a backbone");
    assert!(root.join(&named.weights).is_dir(), "{}", named.weights);
    let mut navigator = Recipe::load(&root.join("recipes/navigator.json")).unwrap();
    assert_eq!(main_job.optim.decay_steps, Some(2500));
    navigator.optim.decay_steps = main_job.optim.decay_steps;
    assert_eq!(navigator, main_job);
}
