//! Relabelling on hand-made graphs, checkpoints, deterministic evaluation and a resumed
//! run, on the tiny preset.

use std::path::Path;

use burn::tensor::Device;
use neonav_env::Action;
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::metrics::Summary;
use neonav_env::tasks::{SamplerConfig, TaskSampler};
use neonav_env::testing::corridor_with_images;
use neonav_model::checkpoint::{self, OPTIMIZER, WEIGHTS};
use neonav_model::config::{LatentStd, LossConfig, NetworkConfig};
use neonav_model::data::relabel;
use neonav_model::evaluate::{Acting, evaluate_model};
use neonav_model::run::{TrainOptions, checkpoints_dir, train};
use neonav_model::train::{OptimConfig, Trainer};

fn view(p: u32, h: u32) -> u32 {
    p * 4 + h
}

#[test]
fn relabelling_keeps_shortening_actions_and_otherwise_takes_the_expert() {
    // Corridor x = 0..4, target at x = 4 facing +x; success region {x = 3, 4} facing +x.
    let scene = corridor_with_images(5, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    // Forward from x = 0 facing +x shortens the distance: kept, NEO target is where it leads.
    let s = relabel(&scene, &experts, 0, 0, view(0, 0), None, Action::Forward).unwrap();
    assert_eq!(
        (s.label, s.next_view, s.distance, s.stop),
        (Action::Forward, view(1, 0), 3, false)
    );
    // A blocked move: the expert's first optimal action instead.
    let s = relabel(
        &scene,
        &experts,
        0,
        0,
        view(0, 0),
        Some(Action::Forward),
        Action::Left,
    )
    .unwrap();
    assert_eq!(s.label, Action::Forward);
    assert_eq!(s.executed, Action::Left);
    assert!(s.collision[Action::Left.id()] && s.collision[Action::Right.id()]);
    assert!(!s.collision[Action::Forward.id()] && !s.collision[Action::Stop.id()]);
    assert!(
        s.collision[Action::Backward.id()],
        "x = 0 has nothing behind"
    );
    // A move that goes the wrong way: relabelled.
    let s = relabel(&scene, &experts, 0, 0, view(2, 0), None, Action::Backward).unwrap();
    assert_eq!(s.label, Action::Forward);
    // Facing −x at x = 0, the first optimal action (in id order) is backward; a rotation is
    // optimal too and is kept when executed: the labels stay multi-modal.
    let s = relabel(&scene, &experts, 0, 0, view(0, 2), None, Action::RotateCcw).unwrap();
    assert_eq!(s.label, Action::RotateCcw);
    let s = relabel(&scene, &experts, 0, 0, view(0, 2), None, Action::Forward).unwrap();
    assert_eq!(s.label, Action::Backward);
    // Inside the success region the label is stop and the NEO target the current view.
    let s = relabel(&scene, &experts, 0, 0, view(3, 0), None, Action::Forward).unwrap();
    assert_eq!(
        (s.label, s.next_view, s.stop),
        (Action::Stop, view(3, 0), true)
    );
    // The corridor turns 90° per rotation, so ×3, ×6, ×9 visit headings 3, 2, 1.
    assert_eq!(s.panorama, [view(3, 0), view(3, 3), view(3, 2), view(3, 1)]);
}

fn tiny_trainer(device: &Device) -> Trainer {
    Trainer::new(
        NetworkConfig::preset("tiny").unwrap(),
        LossConfig::reference(),
        OptimConfig::default(),
        device,
    )
    .unwrap()
}

#[test]
fn checkpoints_round_trip_and_reject_damage() {
    let dev = Device::flex().autodiff();
    let root = tempfile::tempdir().unwrap();
    let mut trainer = tiny_trainer(&dev);
    trainer.step = 42;
    let dir = checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    assert!(dir.ends_with("step-0000000042"));
    let (restored, meta) = checkpoint::load_trainer(&dir, &dev).unwrap();
    assert_eq!(meta.step, 42);
    assert_eq!(restored.step, 42);
    let tensors = |m: &neonav_model::NeoNav| {
        let bytes = checkpoint::weights_bytes(m, Path::new("x")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut out: Vec<(String, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.data().to_vec()))
            .collect();
        out.sort();
        out
    };
    let (a, b) = (tensors(&restored.model), tensors(&trainer.model));
    let names: Vec<&String> = a.iter().map(|(n, _)| n).collect();
    assert!(
        names.iter().any(|n| n.ends_with(".u")) && names.iter().any(|n| n.ends_with(".v")),
        "{names:?}"
    );
    let differing: Vec<&String> = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x != y)
        .map(|(x, _)| &x.0)
        .collect();
    assert!(
        differing.is_empty() && a.len() == b.len(),
        "weights differ after a round trip: {differing:?}"
    );

    // A truncated weights file and an altered optimiser file are refused, naming the file.
    let w = dir.join(WEIGHTS);
    let original = std::fs::read(&w).unwrap();
    std::fs::write(&w, &original[..original.len() - 100]).unwrap();
    let err = checkpoint::load_model(&dir, &dev).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS) && err.contains("truncated"), "{err}");
    std::fs::write(&w, &original).unwrap();
    let o = dir.join(OPTIMIZER);
    let mut data = std::fs::read(&o).unwrap();
    let mid = data.len() / 2;
    data[mid] ^= 0xff;
    std::fs::write(&o, &data).unwrap();
    let err = checkpoint::load_trainer(&dir, &dev)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains(OPTIMIZER) && err.contains("sha256"), "{err}");
    // The newest valid checkpoint skips the damaged one.
    trainer.step = 7;
    checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    let (newest, _) = checkpoint::latest_valid(root.path()).unwrap().unwrap();
    assert!(newest.ends_with("step-0000000007"));
    // Pruning to one keeps the newest by step (42, damaged) and never the newest valid
    // one (7) away; it also clears what crashed writes left (a temporary directory, a
    // checkpoint set aside).
    for left in [".step-0000000011.tmp", ".step-0000000007.old"] {
        std::fs::create_dir_all(root.path().join(left)).unwrap();
    }
    checkpoint::prune(root.path(), 1).unwrap();
    let names = || {
        let mut names: Vec<String> = std::fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    assert_eq!(names(), vec!["step-0000000007", "step-0000000042"]);
    // Saving a step again replaces it whole: the damaged one verifies once rewritten.
    trainer.step = 42;
    checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    checkpoint::verify(&dir).unwrap();
    checkpoint::prune(root.path(), 1).unwrap();
    assert_eq!(names(), vec!["step-0000000042"]);
}

/// A corridor scene with images, its experts and `n` sampled test tasks.
fn corridor_tasks(
    n: usize,
) -> (
    neonav_env::scene::Scene,
    SceneExperts,
    Vec<neonav_env::tasks::Task>,
) {
    let scene = corridor_with_images(6, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let sampler = TaskSampler::new(vec![(&scene, &experts)], SamplerConfig::default()).unwrap();
    let tasks = sampler.task_file("test", n, 1).tasks;
    (scene, experts, tasks)
}

/// A tiny generated dataset with `tasks` tasks, an empty run directory and tiny-preset
/// options for them (the directories live as long as the guards).
fn tiny_run(tasks: usize) -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), tasks).unwrap();
    let run = tempfile::tempdir().unwrap();
    let mut o = TrainOptions::new(data.path().to_path_buf(), run.path().to_path_buf());
    o.recipe.preset = "tiny".parse().unwrap();
    (data, run, o)
}

/// `tiny_run` options for one update of one short segment, checkpointed, not evaluated.
fn one_update_run() -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let (data, run, mut o) = tiny_run(10);
    o.steps = 1;
    o.checkpoint_every = 1;
    o.eval_every = 0;
    o.recipe.rollout.segments = 1;
    o.recipe.rollout.segment_len = 2;
    (data, run, o)
}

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

/// `evaluate_model` on depth input, without progress reports.
fn evaluate_depth(
    model: &neonav_model::NeoNav,
    dev: &Device,
    pairs: &[(&neonav_env::Scene, &SceneExperts)],
    tasks: &[neonav_env::tasks::Task],
    acting: Acting,
) -> neonav_model::Result<Vec<neonav_env::episode::EpisodeResult>> {
    evaluate_model(
        model,
        dev,
        neonav_env::Modality::Depth,
        pairs,
        tasks,
        acting,
        |_, _| {},
    )
}

#[test]
fn the_stop_threshold_decides_when_the_agent_stops() {
    let dev = Device::flex();
    let (scene, experts, tasks) = corridor_tasks(6);
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let pairs = [(&scene, &experts)];
    let run = |threshold| {
        evaluate_depth(
            &model,
            &dev,
            &pairs,
            &tasks,
            Acting::new(1, false).with_stop_threshold(threshold),
        )
    };
    // Any probability exceeds 0: every episode is a single stop.
    let eager = run(0.0).unwrap();
    assert!(
        eager.iter().all(|r| r.stopped && r.actions == 1),
        "{eager:?}"
    );
    for bad in [1.0, -0.1, f32::NAN] {
        let err = run(bad).unwrap_err().to_string();
        assert!(err.contains("stop_threshold"), "{err}");
    }
}

#[test]
fn evaluation_with_a_fixed_seed_is_deterministic() {
    let dev = Device::flex();
    let (scene, experts, tasks) = corridor_tasks(12);
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let pairs = [(&scene, &experts)];
    let run = |seed, greedy| {
        evaluate_depth(&model, &dev, &pairs, &tasks, Acting::new(seed, greedy)).unwrap()
    };
    let a = run(3, false);
    assert_eq!(a.len(), 12);
    assert_eq!(a, run(3, false));
    // Greedy acting takes the latent at its mean: no seed changes it.
    assert_eq!(run(3, true), run(9, true));
    let s = Summary::of(&a);
    assert!((0.0..=1.0).contains(&s.overall.success));
    // In parallel chunks the episodes are the same, in the same order.
    let chunks = std::sync::atomic::AtomicUsize::new(0);
    let parallel = neonav_model::evaluate::evaluate_model_parallel(
        &model,
        &dev,
        neonav_env::Modality::Depth,
        &pairs,
        &tasks,
        Acting::new(3, false),
        |_| {
            chunks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(parallel, a);
    assert_eq!(chunks.into_inner(), 2, "12 tasks in chunks of 8");
}

#[test]
fn the_rollout_probe_counts_entries_into_the_success_region() {
    use neonav_model::diagnose::probe_rollouts;
    use neonav_model::policy::Agent;
    let dev = Device::flex();
    let (scene, experts, tasks) = corridor_tasks(6);
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let pairs = [(&scene, &experts)];
    let mut agent = Agent::new(&model, &dev, neonav_env::Modality::Depth, 0, false).unwrap();

    let probe = probe_rollouts(&mut agent, &pairs, &tasks, 5).unwrap();
    assert_eq!(probe.episodes, 6);
    assert_eq!(
        probe.steps_inside + probe.steps_outside,
        6 * neonav_env::episode::MAX_ACTIONS,
        "every step of every walk scores the target checker"
    );
    // The sampler puts every start outside the success region, so an entry takes at least one
    // move. Whether an untrained network enters at all depends on its random initial weights,
    // which a test binary running tests in parallel cannot pin, hence the two conditions.
    assert!(
        tasks
            .iter()
            .all(|t| !experts.target(t.target).in_success_region(t.start)),
        "sampled starts lie outside the region"
    );
    assert!(
        probe.reach_rate == 0.0 || probe.mean_moves_to_reach >= 1.0,
        "an entry from outside the region takes a move: {probe:?}"
    );
    assert_eq!(
        probe,
        probe_rollouts(&mut agent, &pairs, &tasks, 5).unwrap()
    );

    // Walks that start at the target's own view are inside at once.
    let at_goal: Vec<_> = tasks
        .iter()
        .cloned()
        .map(|mut t| {
            t.start = scene.target(t.target).view;
            t
        })
        .collect();
    let probe = probe_rollouts(&mut agent, &pairs, &at_goal, 5).unwrap();
    assert_eq!(probe.reach_rate, 1.0);
    assert_eq!(probe.random_walk_reach_rate, 1.0);
    assert_eq!(probe.mean_moves_to_reach, 0.0);
}

#[test]
fn a_killed_run_resumes_with_its_step_and_optimiser_state() {
    let (_data, run, mut o) = tiny_run(20);
    let dev = Device::flex().autodiff();
    o.steps = 4;
    o.checkpoint_every = 2;
    o.eval_every = 4;
    o.eval_tasks = 5;
    o.recipe.rollout.segments = 2;
    o.recipe.rollout.segment_len = 4;
    let first = train(&o, &dev, |_| {}).unwrap();
    assert_eq!(first.step, 4);
    // Without --resume an existing run is not overwritten.
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("--resume"), "{err}");
    o.resume = true;
    o.steps = 6;
    let mut steps = Vec::new();
    let resumed = train(&o, &dev, |p| steps.push(p.step)).unwrap();
    assert_eq!(steps, vec![5, 6], "the step counter continues");
    assert_eq!(resumed.step, 6);
    let (_, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.step, 6);
    // The optimiser state came back whole: it serialises to as many bytes as were written,
    // give or take alignment padding (the record's entry order is not fixed), where a fresh
    // optimiser writes almost none.
    let step4 = checkpoints_dir(run.path()).join("step-0000000004");
    let (restored, _) = checkpoint::load_trainer(&step4, &dev).unwrap();
    let written = std::fs::read(step4.join(OPTIMIZER)).unwrap();
    assert!(
        written.len() > 1000,
        "per-parameter RMSprop state is stored"
    );
    let fresh = neonav_model::train::rmsprop(&OptimConfig::default())
        .into_bytes()
        .unwrap()
        .len();
    let restored_len = restored.optim.into_bytes().unwrap().len() as f64;
    assert!(
        (restored_len - written.len() as f64).abs() < 0.01 * written.len() as f64,
        "{restored_len} vs {}",
        written.len()
    );
    assert!(
        fresh < written.len() / 10,
        "fresh {fresh} vs restored {}",
        written.len()
    );
    let lines = std::fs::read_to_string(run.path().join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 6);
}

/// Always moves forward.
struct Forward;

impl neonav_model::data::Actor for Forward {
    fn act(
        &mut self,
        _: &neonav_env::Scene,
        _: usize,
        _: [u32; 4],
        _: u32,
        _: Option<Action>,
    ) -> Action {
        Action::Forward
    }
}

#[test]
fn every_segment_is_a_fresh_trajectory_with_the_samplers_near_starts() {
    use neonav_model::data::{Collector, RolloutConfig};
    let scene = corridor_with_images(12, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments: 6,
        segment_len: 5,
        ..RolloutConfig::default()
    };
    let mut collector = Collector::new(
        vec![(&scene, &experts)],
        SamplerConfig::default(),
        config,
        4,
    )
    .unwrap();
    let mut near = 0;
    let mut total = 0;
    for _ in 0..200 {
        let segments = collector.collect(&mut Forward).unwrap();
        assert_eq!(segments.len(), 6);
        for seg in segments {
            assert_eq!(seg.steps.len(), 5);
            assert_eq!(
                seg.steps[0].previous, None,
                "a segment starts a new trajectory"
            );
            for pair in seg.steps.windows(2) {
                assert_eq!(pair[1].previous, Some(pair[0].executed));
            }
            total += 1;
            near += (seg.steps[0].distance <= 2) as usize;
        }
    }
    let share = near as f64 / total as f64;
    assert!(
        (share - 1.0 / 7.0).abs() < 0.04,
        "near-goal starts: {share}"
    );
}

#[test]
fn the_goal_blind_comparison_sees_a_controller_that_ignores_the_target() {
    use burn::module::Param;
    use burn::tensor::Tensor;
    use neonav_model::diagnose::diagnose;
    use neonav_model::policy::Agent;
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), 10).unwrap();
    let dataset = neonav_env::dataset::Dataset::open(data.path()).unwrap();
    let scenes = dataset.load_split("train").unwrap();
    let experts = dataset.experts(&scenes);
    assert!(experts[0].experts.len() >= 2, "needs several targets");
    let pairs: Vec<_> = scenes.iter().zip(&experts).collect();
    let dev = Device::flex();
    let mut model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let probe = |model: &neonav_model::network::NeoNav| {
        let mut agent = Agent::new(model, &dev, neonav_env::Modality::Depth, 0, true).unwrap();
        diagnose(&mut agent, &pairs, 5).unwrap()
    };

    let fresh = probe(&model);
    assert!(fresh.pairs_outside > 0);
    assert!(
        fresh.goal_sensitivity > 0.0 && fresh.goal_sensitivity <= 1.0,
        "{fresh:?}"
    );
    for share in [
        fresh.controller_optimal_share,
        fresh.goal_blind_optimal_share,
    ] {
        assert!((0.0..=1.0).contains(&share));
    }

    // With the target's half of the fusion's first layer at zero, nothing downstream sees the
    // goal: every target gives the same distribution, the goal-blind one.
    let f = model.feature;
    let weight = model.fuse1.weight.val();
    let view_half = weight.clone().narrow(0, 0, f);
    let blind = Tensor::cat(vec![view_half, Tensor::zeros([f, f], &dev)], 0);
    model.fuse1.weight = Param::from_tensor(blind);
    let blind = probe(&model);
    assert!(blind.goal_sensitivity < 1e-6, "{blind:?}");
    assert_eq!(
        blind.controller_optimal_share,
        blind.goal_blind_optimal_share
    );
}

#[test]
fn training_refuses_a_modality_the_scenes_lack() {
    use neonav_env::Modality;
    use neonav_model::run::check_modality;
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
