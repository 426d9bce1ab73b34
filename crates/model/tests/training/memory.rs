//! The recurrent state: unrolled over segments with resets where episodes begin, stepped
//! by an agent as the network steps it, forgotten at an episode's start, carried by the
//! collector from one segment to the next, trained, and refused on a resume without it;
//! burn-in steps that refresh a carried state and carry no loss.

use burn::module::Module;
use burn::tensor::{Distribution, Tensor, TensorData};
use neonav_env::episode::{Policy, StepInput};
use neonav_model::acting::agent::Agent;
use neonav_model::config::Memory;
use neonav_model::layers::gru::GruCell;
use neonav_model::memory::{SegmentRows, Sequences, unroll, unroll_stepwise};
use neonav_model::network::NeoNav;
use neonav_model::training::rollouts::RolloutConfig;

use super::*;

fn recurrent_tiny() -> NetworkConfig {
    NetworkConfig::preset("tiny")
        .unwrap()
        .with_memory(Memory::recorded(Memory::Gru))
}

fn rows(t: Tensor<2>) -> Vec<Vec<f32>> {
    let [_, w] = t.dims();
    crate::common::values(t)
        .chunks(w)
        .map(|r| r.to_vec())
        .collect()
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + y.abs()))
}

/// A recurrent network's cell, its state's width and its input's.
fn cell_of(model: &NeoNav) -> (&GruCell, usize, usize) {
    let cell = model
        .memory
        .as_ref()
        .expect("a recurrent network has a cell");
    (cell, cell.size, cell.input.weight.dims()[0])
}

#[test]
fn the_unroll_resets_where_episodes_begin_and_starts_from_stored_states() {
    let dev = Device::flex();
    let model = recurrent_tiny().init(&dev).unwrap();
    let (cell, h, inputs_width) = cell_of(&model);
    // Three segments: 3 steps from a stored state with an episode beginning at the second,
    // 1 step that begins an episode (its stored state is ignored), 2 steps from a state.
    let state_a: Vec<f32> = (0..h).map(|i| 0.1 * i as f32 - 0.5).collect();
    let state_c: Vec<f32> = (0..h).map(|i| 0.3 - 0.05 * i as f32).collect();
    let starts_a = [false, true, false];
    let starts_b = [true];
    let starts_c = [false, false];
    let segments = [
        SegmentRows {
            initial: Some(&state_a),
            episode_starts: &starts_a,
        },
        SegmentRows {
            initial: Some(&state_c),
            episode_starts: &starts_b,
        },
        SegmentRows {
            initial: Some(&state_c),
            episode_starts: &starts_c,
        },
    ];
    let inputs = Tensor::<2>::random([6, inputs_width], Distribution::Normal(0.0, 1.0), &dev);
    let sequences = Sequences::new(&segments, h, &dev).unwrap();
    let got = rows(unroll(cell, inputs.clone(), &sequences));

    let x = |row: usize| inputs.clone().narrow(0, row, 1);
    let state = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [1, h]), &dev);
    let zeros = || Tensor::<2>::zeros([1, h], &dev);
    let a1 = cell.forward(x(0), state(&state_a));
    let a2 = cell.forward(x(1), zeros());
    let a3 = cell.forward(x(2), a2.clone());
    let b1 = cell.forward(x(3), zeros());
    let c1 = cell.forward(x(4), state(&state_c));
    let c2 = cell.forward(x(5), c1.clone());
    let expected: Vec<Vec<f32>> = [a1, a2, a3, b1, c1, c2]
        .into_iter()
        .flat_map(rows)
        .collect();
    assert_eq!(got.len(), expected.len());
    for (row, (g, e)) in got.iter().zip(&expected).enumerate() {
        crate::common::assert_close(g, e, &format!("row {row}"));
    }
    // The state moves: a carried step differs from one from zeros.
    assert!(!close(&got[0], &rows(cell.forward(x(0), zeros()))[0]));

    let wrong = [SegmentRows {
        initial: Some(&state_a[1..]),
        episode_starts: &starts_a,
    }];
    let err = Sequences::new(&wrong, h, &dev).unwrap_err().to_string();
    assert!(err.contains("recurrent state"), "{err}");
}

#[test]
fn the_recurrence_as_one_operation_matches_burns_steps_in_values_and_gradients() {
    let dev = Device::flex().autodiff();
    let model = recurrent_tiny().init(&dev).unwrap();
    let (cell, h, inputs_width) = cell_of(&model);
    // Segments of 5, 1, 3 and 5 steps: stored states, zeros, resets inside and at the start,
    // two of the same length (their order in the state must not matter).
    let state =
        |seed: f32| -> Vec<f32> { (0..h).map(|i| (seed * (i as f32 + 1.0)).sin()).collect() };
    let (s0, s1, s2) = (state(0.7), state(1.3), state(2.1));
    let starts = [
        vec![false, false, true, false, false],
        vec![true],
        vec![false, true, false],
        vec![false, false, false, false, true],
    ];
    let segments = [
        SegmentRows {
            initial: Some(&s0),
            episode_starts: &starts[0],
        },
        SegmentRows {
            initial: Some(&s1),
            episode_starts: &starts[1],
        },
        SegmentRows {
            initial: None,
            episode_starts: &starts[2],
        },
        SegmentRows {
            initial: Some(&s2),
            episode_starts: &starts[3],
        },
    ];
    let rows_total: usize = starts.iter().map(Vec::len).sum();
    let sequences = Sequences::new(&segments, h, &dev).unwrap();
    let inputs = Tensor::<2>::random(
        [rows_total, inputs_width],
        Distribution::Normal(0.0, 1.0),
        &dev,
    )
    .require_grad();
    let weights = Tensor::<2>::random([rows_total, h], Distribution::Normal(0.0, 1.0), &dev);

    let fused = unroll(cell, inputs.clone(), &sequences);
    let stepwise = unroll_stepwise(cell, inputs.clone(), &sequences);
    crate::common::assert_close(
        &crate::common::values(fused.clone()),
        &crate::common::values(stepwise.clone()),
        "states",
    );
    let grads_fused = (fused * weights.clone()).sum().backward();
    let grads_stepwise = (stepwise * weights).sum().backward();
    let hidden_bias = cell
        .hidden
        .bias
        .as_ref()
        .expect("the hidden layer has a bias");
    for (name, fused, stepwise) in [
        (
            "inputs",
            inputs.grad(&grads_fused),
            inputs.grad(&grads_stepwise),
        ),
        (
            "input weight",
            cell.input.weight.val().grad(&grads_fused),
            cell.input.weight.val().grad(&grads_stepwise),
        ),
        (
            "hidden weight",
            cell.hidden.weight.val().grad(&grads_fused),
            cell.hidden.weight.val().grad(&grads_stepwise),
        ),
    ] {
        let (fused, stepwise) = (fused.expect(name), stepwise.expect(name));
        crate::common::assert_close(
            &crate::common::values(fused),
            &crate::common::values(stepwise),
            name,
        );
    }
    let (fused, stepwise) = (
        hidden_bias.val().grad(&grads_fused).expect("hidden bias"),
        hidden_bias
            .val()
            .grad(&grads_stepwise)
            .expect("hidden bias"),
    );
    let (fused, stepwise) = (
        crate::common::values(fused),
        crate::common::values(stepwise),
    );
    crate::common::assert_close(&fused, &stepwise, "hidden bias");
    // The gradient is not trivially zero: the comparison above could not pass on empty work.
    assert!(stepwise.iter().any(|v| v.abs() > 1e-3), "{stepwise:?}");
}

/// The corridor's step input at `view` for target 0.
fn input<'a>(
    scene: &'a neonav_env::Scene,
    view: u32,
    previous: Option<Action>,
    step: usize,
) -> StepInput<'a> {
    StepInput {
        scene,
        panorama: scene.panorama(view).unwrap(),
        target_view: scene.target(0).view,
        previous,
        step,
    }
}

#[test]
fn an_agent_steps_its_memory_on_the_cpu_plan_as_the_network_does_and_forgets_it_per_episode() {
    let dev = Device::flex();
    let (scene, _, _) = corridor_tasks(1);
    let model = recurrent_tiny()
        .init(&dev)
        .unwrap()
        .map(&mut crate::Perturb);
    let plan = Agent::plan_for(&model, &dev).unwrap();
    assert!(plan.as_ref().is_some_and(|p| p.memory_size() == Some(16)));
    let mut planned = Agent::with_plan(&model, &dev, neonav_env::Modality::Depth, 0, true, plan);
    let mut tensors = Agent::with_plan(&model, &dev, neonav_env::Modality::Depth, 0, true, None);
    let walk = [
        (view(0, 0), None),
        (view(1, 0), Some(Action::Forward)),
        (view(1, 1), Some(Action::RotateCcw)),
    ];
    let mut states = Vec::new();
    for &(v, previous) in &walk {
        let panorama = scene.panorama(v).unwrap();
        let target = scene.target(0).view;
        let (a, stop_a) = planned.observe(&scene, panorama, target, previous).unwrap();
        let (b, stop_b) = tensors.observe(&scene, panorama, target, previous).unwrap();
        assert!(close(&a, &b), "logits {a:?} against {b:?}");
        assert!(close(&[stop_a.unwrap()], &[stop_b.unwrap()]));
        let (sa, sb) = (
            planned.recurrent_state().unwrap(),
            tensors.recurrent_state().unwrap(),
        );
        assert!(close(&sa, &sb), "state {sa:?} against {sb:?}");
        states.push(sa);
    }
    assert!(
        !close(&states[1], &states[2]),
        "the state moves with each step"
    );

    // `act` at an episode's first step starts from zeros, whatever came before.
    let mut agent = Agent::new(&model, &dev, neonav_env::Modality::Depth, 0, true).unwrap();
    agent.act(&input(&scene, view(0, 0), None, 0));
    let first = agent.recurrent_state().unwrap();
    agent.act(&input(&scene, view(1, 0), Some(Action::Forward), 1));
    assert!(!close(&agent.recurrent_state().unwrap(), &first));
    agent.act(&input(&scene, view(0, 0), None, 0));
    assert!(
        close(&agent.recurrent_state().unwrap(), &first),
        "a new episode forgets the last"
    );
    assert!(close(&first, &states[0]));
    // A stored state is continued from.
    agent.set_recurrent_state(Some(states[1].clone()));
    agent.act(&input(&scene, view(1, 1), Some(Action::RotateCcw), 2));
    assert!(close(&agent.recurrent_state().unwrap(), &states[2]));
}

#[test]
fn the_collector_carries_each_streams_state_across_segments() {
    let dev = Device::flex();
    let scene = neonav_env::testing::corridor_with_images(12, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let model = recurrent_tiny()
        .init(&dev)
        .unwrap()
        .map(&mut crate::Perturb);
    let mut agent = Agent::new(&model, &dev, neonav_env::Modality::Depth, 3, false).unwrap();
    // Never stops, so that episodes run on across segments.
    agent.set_stop_threshold(0.999_999).unwrap();
    let config = RolloutConfig {
        segments: 3,
        segment_len: 4,
        continue_episodes: true,
        expert_mix: 0.5,
        sampled_states: 2,
        ..RolloutConfig::default()
    };
    let mut collector = collector_on(&scene, &experts, config, 5);
    let first = collector.collect(&mut agent).unwrap();
    let second = collector.collect(&mut agent).unwrap();
    assert_eq!(first.len(), 5, "3 rollout segments and 2 sampled states");
    for segments in [&first, &second] {
        for seg in &segments[3..] {
            assert_eq!(seg.steps.len(), 1);
            assert!(seg.steps[0].episode_start && seg.steps[0].memory.is_none());
        }
        for seg in &segments[..3] {
            for s in &seg.steps {
                assert_eq!(s.episode_start, s.memory.is_none(), "{s:?}");
                assert_eq!(s.episode_start, s.previous.is_none());
            }
        }
    }
    // Each stream goes on where it stopped: its second segment begins after the first's
    // last step, from the state acting on that step left (expert steps included).
    for (a, b) in first[..3].iter().zip(&second[..3]) {
        let last = a.steps.last().unwrap();
        let next = &b.steps[0];
        assert_eq!(next.previous, Some(last.executed), "the episode continues");
        assert!(!next.episode_start);
        let mut replay = Agent::new(&model, &dev, neonav_env::Modality::Depth, 0, true).unwrap();
        replay.set_recurrent_state(last.memory.clone());
        replay
            .observe(&scene, last.panorama, last.target_view, last.previous)
            .unwrap();
        assert!(close(
            next.memory.as_deref().unwrap(),
            &replay.recurrent_state().unwrap()
        ));
    }
}

/// Two updates of the recurrent tiny recipe: 2 segments of `segment_len` steps continued
/// across updates and 2 sampled states, a checkpoint and an evaluation at the second.
fn recurrent_tiny_run(segment_len: usize) -> (tempfile::TempDir, tempfile::TempDir, TrainOptions) {
    let (data, run, mut o) = tiny_run(4);
    o.steps = 2;
    o.checkpoint_every = 2;
    o.eval_every = 2;
    o.eval_tasks = 2;
    o.recipe.memory = Memory::Gru;
    o.recipe.rollout.segments = 2;
    o.recipe.rollout.segment_len = segment_len;
    o.recipe.rollout.continue_episodes = true;
    o.recipe.rollout.sampled_states = 2;
    (data, run, o)
}

#[test]
fn a_recurrent_run_trains_and_a_resume_without_memory_is_refused() {
    let (_data, _run, o) = recurrent_tiny_run(3);
    let dev = Device::flex().autodiff();
    let trainer = train(&o, &dev, |p| assert!(p.loss.total.is_finite())).unwrap();
    assert_eq!(trainer.step, 2);
    assert!(trainer.model.memory.is_some());
    let (dir, meta) = checkpoint::latest_valid(&checkpoints_dir(&o.run))
        .unwrap()
        .unwrap();
    assert_eq!(meta.network.memory, Some(Memory::Gru));
    assert!(dir.join(WEIGHTS).exists());

    let mut resumed = o.clone();
    resumed.resume = true;
    resumed.steps = 3;
    resumed.recipe.memory = Memory::None;
    let Err(err) = train(&resumed, &dev, |_| {}) else {
        panic!("a resume with another memory trains");
    };
    let err = err.to_string();
    assert!(err.contains("memory"), "{err}");

    let mut states_only = o.clone();
    states_only.recipe.rollout.expert_states = true;
    let err = states_only.recipe.check().unwrap_err().to_string();
    assert!(err.contains("expert_states"), "{err}");
}

#[test]
fn burn_in_steps_weigh_nothing_until_an_episode_starts_and_a_run_with_them_trains() {
    use burn::tensor::Int;
    use neonav_model::training::batch::burn_in_weights;
    use neonav_model::training::loss::{cross_entropy, weighted_cross_entropy};
    // A segment carried in, one carried in whose episode ends at its second row (a new one
    // starts at the third), and a sampled state that begins an episode.
    let starts = [false, false, false, false, false, true, false, false, true];
    assert_eq!(
        burn_in_weights(&starts, &[4, 4, 1], 2),
        vec![0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    );
    assert_eq!(burn_in_weights(&starts, &[4, 4, 1], 0), vec![1.0; 9]);

    // The weighted cross-entropy reads only the rows that weigh.
    let dev = Device::flex();
    let logits = Tensor::<2>::random([4, 7], Distribution::Normal(0.0, 1.0), &dev);
    let labels = |l: [i64; 4]| Tensor::<1, Int>::from_data(TensorData::new(l.to_vec(), [4]), &dev);
    let weights = Tensor::<1>::from_data(TensorData::new(vec![0f32, 0.0, 1.0, 1.0], [4]), &dev);
    let value = |t: Tensor<1>| t.into_scalar::<f32>();
    let masked = |l| {
        value(weighted_cross_entropy(
            logits.clone(),
            labels(l),
            weights.clone(),
        ))
    };
    let base = masked([0, 1, 2, 3]);
    assert_eq!(
        base,
        masked([5, 6, 2, 3]),
        "a burn-in row's label changes nothing"
    );
    assert_ne!(base, masked([0, 1, 4, 3]), "a trained row's label counts");
    let ones = Tensor::<1>::from_data(TensorData::new(vec![1f32; 4], [4]), &dev);
    let all = value(weighted_cross_entropy(
        logits.clone(),
        labels([0, 1, 2, 3]),
        ones,
    ));
    let plain = value(cross_entropy(logits.clone(), labels([0, 1, 2, 3])));
    assert!((all - plain).abs() < 1e-5, "{all} against {plain}");
    // The trained rows' own mean.
    let rows = value(cross_entropy(
        logits.clone().slice([2..4, 0..7]),
        Tensor::<1, Int>::from_data(TensorData::new(vec![2i64, 3], [2]), &dev),
    ));
    assert!((base - rows).abs() < 1e-5, "{base} against {rows}");

    // A recurrent run with burn-in trains, and its checkpoint records it.
    let (_data, _run, mut o) = recurrent_tiny_run(4);
    o.recipe.rollout.burn_in = 2;
    o.recipe.variant = neonav_model::config::Variant::NoVg;
    o.recipe.check().unwrap();
    let autodiff = Device::flex().autodiff();
    let trainer = train(&o, &autodiff, |p| assert!(p.loss.total.is_finite())).unwrap();
    assert_eq!(trainer.step, 2);
    let (_, meta) = checkpoint::latest_valid(&checkpoints_dir(&o.run))
        .unwrap()
        .unwrap();
    let rollout: RolloutConfig = serde_json::from_value(meta.extra["rollout"].clone()).unwrap();
    assert_eq!(rollout.burn_in, 2);

    // Refused, naming the field: no step left to train on, no state to refresh, and the
    // terms it does not mask.
    let mut whole = o.clone();
    whole.recipe.rollout.burn_in = 4;
    let err = whole.recipe.check().unwrap_err().to_string();
    assert!(
        err.contains("rollout.burn_in 4") && err.contains("segment_len 4"),
        "{err}"
    );
    let mut reactive = o.clone();
    reactive.recipe.memory = Memory::None;
    let err = reactive.recipe.check().unwrap_err().to_string();
    assert!(
        err.contains("rollout.burn_in") && err.contains("memory"),
        "{err}"
    );
    let mut with_term = o.clone();
    with_term.recipe.actor_critic = Some(Default::default());
    let err = with_term.recipe.check().unwrap_err().to_string();
    assert!(
        err.contains("rollout.burn_in") && err.contains("actor_critic"),
        "{err}"
    );
    let mut generative = o.clone();
    generative.recipe.variant = neonav_model::config::Variant::Ours;
    let err = generative.recipe.check().unwrap_err().to_string();
    assert!(
        err.contains("rollout.burn_in") && err.contains("generative"),
        "{err}"
    );
}

#[test]
fn a_recurrent_recipes_update_is_timed_over_its_segments_and_an_actor_critic_one_refused() {
    use neonav_model::bench::recipe_training_speed;
    use neonav_model::recipe::Recipe;
    let recipe = Recipe::parse(
        r#"{"preset": "tiny-pooled", "variant": "no-vg", "fusion": "compare", "memory": "gru",
            "rollout": {"segments": 2, "segment_len": 3, "continue_episodes": true,
                        "sampled_states": 2}}"#,
        "a test recipe",
    )
    .unwrap();
    let device = Device::flex().autodiff();
    let speed = recipe_training_speed(&recipe, 1, &device).unwrap();
    assert_eq!(speed.batch, 8);
    assert!(speed.train_samples_per_s > 0.0, "{speed:?}");
    // The segments must cover the batch's rows exactly.
    let batch = neonav_model::training::batch::random_batch_of_images(5, 2, 8, &device);
    let err = batch.in_fresh_segments(&[3, 3], 4, &device).unwrap_err();
    assert!(
        err.to_string().contains("6 steps in all for a batch of 8"),
        "{err}"
    );
    let mut with_ac = recipe.clone();
    with_ac.actor_critic = Some(Default::default());
    let err = recipe_training_speed(&with_ac, 1, &device).unwrap_err();
    assert!(err.to_string().contains("actor-critic"), "{err}");
}
