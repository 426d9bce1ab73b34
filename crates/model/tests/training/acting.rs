//! The trained agent in episodes: the stop threshold, a seeded evaluation, the rollout
//! probe and the goal-blind comparison.

use super::*;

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
    let parallel = neonav_model::acting::evaluate::evaluate_model_parallel(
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
    use neonav_model::acting::agent::Agent;
    use neonav_model::acting::diagnose::probe_rollouts;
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
fn the_goal_blind_comparison_sees_a_controller_that_ignores_the_target() {
    use burn::module::Param;
    use burn::tensor::Tensor;
    use neonav_model::acting::agent::Agent;
    use neonav_model::acting::diagnose::diagnose;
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
fn the_revisit_penalty_makes_the_agent_try_what_it_has_not_from_a_panorama() {
    use neonav_model::acting::agent::Agent;
    let dev = Device::flex();
    let (scene, _, tasks) = corridor_tasks(1);
    let model = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    let panorama = scene.panorama(tasks[0].start).unwrap();
    let target = scene.target(tasks[0].target).view;
    // Greedy and never stopping, the agent standing at one panorama (as when every move is
    // blocked) takes the same move each time, unless the penalty counts what it took. The
    // previous action stays unset so that only the penalty changes the logits.
    let moves = |penalty: f32, decisions: usize| {
        let mut agent = Agent::new(&model, &dev, neonav_env::Modality::Depth, 0, true).unwrap();
        agent.set_stop_threshold(0.999_999).unwrap();
        agent.set_revisit_penalty(penalty).unwrap();
        let mut taken = Vec::new();
        for episode in 0..2 {
            if episode > 0 {
                agent.reset_memory();
            }
            for _ in 0..decisions {
                let action = agent.decide(&scene, panorama, target, None).unwrap();
                assert_ne!(action, Action::Stop);
                taken.push(action);
            }
        }
        taken
    };
    let plain = moves(0.0, 6);
    assert!(plain[..6].windows(2).all(|w| w[0] == w[1]), "{plain:?}");
    // A penalty larger than any gap between logits: all six moves before any repeats.
    let penalised = moves(1e4, 6);
    let mut first: Vec<usize> = penalised[..6].iter().map(|a| a.id()).collect();
    first.sort_unstable();
    assert_eq!(first, (0..6).collect::<Vec<_>>(), "{penalised:?}");
    // A new episode forgets the panoramas seen: it starts as the first did.
    assert_eq!(penalised[6], penalised[0]);
    assert_eq!(penalised[6], plain[0]);
    for bad in [-0.5, f32::NAN, f32::INFINITY] {
        let mut agent = Agent::new(&model, &dev, neonav_env::Modality::Depth, 0, true).unwrap();
        let err = agent.set_revisit_penalty(bad).unwrap_err().to_string();
        assert!(err.contains("revisit_penalty"), "{err}");
    }
}
