//! What a worker encodes is what the learner decodes: steps, observations and model input.

use neonav_env::Modality;
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::tasks::SamplerConfig;
use neonav_env::testing::corridor_with_images;
use neonav_learner::validate::{Limits, validate};
use neonav_model::training::batch::ImageSource;
use neonav_model::training::rollouts::{Collector, RolloutConfig, Segment};
use neonav_worker::shard::{Sender, seal, shard_data, split_by_scene};

/// `segments` expert rollout segments of `segment_len` steps on a corridor of 12 with
/// 16×16 images, and the corridor.
fn expert_segments(
    segments: usize,
    segment_len: usize,
    seed: u64,
) -> (neonav_env::Scene, Vec<Segment>) {
    let scene = corridor_with_images(12, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments,
        segment_len,
        expert_mix: 1.0,
        ..RolloutConfig::default()
    };
    let mut collector = Collector::new(
        vec![(&scene, &experts)],
        SamplerConfig::default(),
        config,
        seed,
    )
    .unwrap();
    struct Never;
    impl neonav_env::episode::Policy for Never {
        fn act(&mut self, _: &neonav_env::episode::StepInput<'_>) -> neonav_env::Action {
            unreachable!("expert rollouts never ask a policy without memory")
        }
    }
    let segments = collector.collect(&mut Never).unwrap();
    (scene, segments)
}

/// What a learner of 16×16 depth images with a recurrent state of `memory_width` accepts.
fn limits(memory_width: usize) -> Limits {
    Limits {
        image_size: 16,
        modality: Modality::Depth,
        max_payload_bytes: 1 << 20,
        max_steps: 64,
        max_observations: 400,
        memory_width,
    }
}

#[test]
fn a_segment_survives_the_wire() {
    let (scene, segments) = expert_segments(3, 8, 7);
    let limits = limits(0);
    for (i, segment) in segments.iter().enumerate() {
        for (_, steps) in split_by_scene(segment) {
            let data = shard_data(&scene, steps, 4, false);
            let distinct: std::collections::BTreeSet<u32> = steps
                .iter()
                .flat_map(|s| s.panorama.into_iter().chain([s.target_view, s.next_view]))
                .collect();
            assert_eq!(data.observations.len(), distinct.len(), "each view once");
            let shard = seal(&Sender::new("w-1"), i as u64 + 1, &data);
            let valid = validate(&shard, &limits).unwrap();
            assert_eq!(valid.policy_version, 4);
            assert_eq!(valid.steps.len(), steps.len());
            for (got, want) in valid.steps.iter().zip(steps) {
                assert_eq!(got.label, want.label);
                assert_eq!(got.previous, want.previous);
                assert_eq!(got.collision, want.collision);
                assert_eq!(got.stop, want.stop);
                assert_eq!(got.distance, want.distance);
                assert_eq!(got.executed, want.executed);
                // Indices differ, images must not.
                for (g, w) in got.panorama.iter().zip(want.panorama) {
                    let mut a = Vec::new();
                    valid.model_input_into(*g, Modality::Depth, &mut a).unwrap();
                    let b = scene.model_input(w, Modality::Depth).unwrap();
                    assert_eq!(a, b);
                }
                let mut a = Vec::new();
                valid
                    .model_input_into(got.next_view, Modality::Depth, &mut a)
                    .unwrap();
                assert_eq!(
                    a,
                    scene.model_input(want.next_view, Modality::Depth).unwrap()
                );
            }
        }
    }
}

#[test]
fn a_recurrent_state_survives_the_wire_and_a_wrong_width_is_refused_by_name() {
    let (scene, mut segments) = expert_segments(1, 6, 3);
    let mut steps = segments.remove(0).steps;
    // What a recurrent worker records: no state where an episode begins, a state elsewhere.
    for (i, s) in steps.iter_mut().enumerate() {
        s.memory = (!s.episode_start).then(|| vec![i as f32 * 0.25, -1.5, 0.0, 3.0]);
    }
    assert!(steps[0].episode_start && steps.iter().any(|s| s.memory.is_some()));
    let shard = seal(
        &Sender::new("w-2"),
        1,
        &shard_data(&scene, &steps, 9, false),
    );
    let valid = validate(&shard, &limits(4)).unwrap();
    for (got, want) in valid.steps.iter().zip(&steps) {
        assert_eq!(got.memory, want.memory);
        assert_eq!(got.episode_start, want.episode_start);
    }
    let err = validate(&shard, &limits(8)).unwrap_err();
    assert!(err.field.ends_with("].memory"), "{err}");
    assert!(err.message.contains("8"), "{err}");
    let k = steps.iter().position(|s| s.memory.is_some()).unwrap();
    steps[k].memory.as_mut().unwrap()[1] = f32::NAN;
    let poisoned = seal(
        &Sender::new("w-2"),
        2,
        &shard_data(&scene, &steps, 9, false),
    );
    let err = validate(&poisoned, &limits(4)).unwrap_err();
    assert_eq!(err.field, format!("payload.steps[{k}].memory"), "{err}");
    assert!(err.message.contains("finite"), "{err}");
}

#[test]
fn progress_and_behaviour_survive_the_wire_and_impossible_ones_are_refused_by_name() {
    let (scene, mut segments) = expert_segments(1, 8, 5);
    let mut steps = segments.remove(0).steps;
    // What an actor-critic worker records: the behaviour's probability of each move.
    for (i, s) in steps.iter_mut().enumerate() {
        s.behaviour = s.executed.is_move().then_some(0.1 + 0.1 * i as f32);
    }
    assert!(steps.iter().any(|s| s.progress != 0));
    let seal_steps = |steps: &[neonav_model::training::rollouts::Step], sequence| {
        seal(
            &Sender::new("w-3"),
            sequence,
            &shard_data(&scene, steps, 2, false),
        )
    };
    let valid = validate(&seal_steps(&steps, 1), &limits(0)).unwrap();
    for (got, want) in valid.steps.iter().zip(&steps) {
        assert_eq!(got.progress, want.progress);
        assert_eq!(got.behaviour, want.behaviour);
    }
    let k = steps.iter().position(|s| s.executed.is_move()).unwrap();
    let mut bad = steps.clone();
    bad[k].behaviour = Some(1.5);
    let err = validate(&seal_steps(&bad, 2), &limits(0)).unwrap_err();
    assert_eq!(err.field, format!("payload.steps[{k}].behaviour"), "{err}");
    let mut bad = steps.clone();
    bad[k].progress = bad[k].distance as i32 + 1;
    let err = validate(&seal_steps(&bad, 3), &limits(0)).unwrap_err();
    assert_eq!(err.field, format!("payload.steps[{k}].progress"), "{err}");
}
