//! The actor-critic term: V-trace against a hand computation, the reward on a hand-made
//! graph, the segments' bootstrap and episode ends, the behaviour probabilities a collector
//! records, the expert share's decay, and updates that train the term.

use super::*;
use neonav_env::NUM_MOVES;
use neonav_env::episode::{Policy, StepInput};
use neonav_env::reward::{RewardConfig, StepOutcome};
use neonav_model::config::ActorCriticConfig;
use neonav_model::training::actor_critic::row_targets;
use neonav_model::training::batch::SegmentLayout;
use neonav_model::training::rollouts::RolloutConfig;
use neonav_model::training::vtrace::{Trajectory, Truncation, vtrace};

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-5
}

#[test]
fn vtrace_matches_a_hand_computation() {
    // Three steps, the second ends its episode (γ = 0), bootstrap V(x_3) = 2.
    // ρ = min(1, ratio), c = min(1, ratio): ratios 0.5, 2, 1 → ρ = c = 0.5, 1, 1.
    let values = [1.0, 0.5, -1.0, 2.0];
    let rewards = [0.2, 1.0, -0.5];
    let discounts = [0.9, 0.0, 0.9];
    let ratios = [0.5, 2.0, 1.0];
    let t = vtrace(
        Trajectory {
            values: &values,
            rewards: &rewards,
            discounts: &discounts,
            ratios: &ratios,
        },
        Truncation::default(),
    )
    .unwrap();
    // Backwards: δ_2 = 1·(−0.5 + 0.9·2 − (−1)) = 2.3; v_2 = −1 + 2.3 = 1.3.
    // δ_1 = 1·(1 + 0 − 0.5) = 0.5; v_1 = 0.5 + 0.5 + 0 = 1.0 (nothing flows past γ = 0).
    // δ_0 = 0.5·(0.2 + 0.9·0.5 − 1) = −0.175; v_0 = 1 − 0.175 + 0.9·0.5·(1.0 − 0.5) = 1.05.
    let expected_values = [1.05, 1.0, 1.3];
    // Advantages ρ_s (r_s + γ_s v_{s+1} − V_s), with v_3 = V(x_3) = 2:
    // 0.5·(0.2 + 0.9·1.0 − 1) = 0.05; 1·(1 + 0 − 0.5) = 0.5; 1·(−0.5 + 1.8 + 1) = 2.3.
    let expected_advantages = [0.05, 0.5, 2.3];
    for s in 0..3 {
        assert!(close(t.values[s], expected_values[s]), "{:?}", t.values);
        assert!(
            close(t.advantages[s], expected_advantages[s]),
            "{:?}",
            t.advantages
        );
    }
    // With every ratio 1 and γ = 1, the targets are the discounted returns.
    let on_policy = vtrace(
        Trajectory {
            values: &[0.0, 0.0, 5.0],
            rewards: &[1.0, 2.0],
            discounts: &[1.0, 1.0],
            ratios: &[1.0, 1.0],
        },
        Truncation::default(),
    )
    .unwrap();
    assert_eq!(on_policy.values, vec![8.0, 7.0]);
    // A length mismatch is an error, not a panic.
    assert!(
        vtrace(
            Trajectory {
                values: &[0.0],
                rewards: &[1.0],
                discounts: &[1.0],
                ratios: &[1.0],
            },
            Truncation::default(),
        )
        .is_err()
    );
}

#[test]
fn the_reward_pays_progress_success_and_charges_steps_and_collisions() {
    // Corridor x = 0..4, target at x = 4 facing +x; success region {x = 3, 4} facing +x.
    let scene = corridor_with_images(5, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let reward = RewardConfig::default();
    let step = |view, executed| relabel(&scene, &experts, 0, 0, view, None, executed).unwrap();
    // Forward at x = 0 facing +x: one action closer.
    let forward = step(super::view(0, 0), Action::Forward);
    assert_eq!(forward.progress, 1);
    assert!(close(reward.reward(forward.outcome()), 0.1 - 0.01));
    // Backward at x = 2 facing +x: one action further.
    let back = step(super::view(2, 0), Action::Backward);
    assert_eq!(back.progress, -1);
    assert!(close(reward.reward(back.outcome()), -0.1 - 0.01));
    // A blocked move: no progress, the collision cost.
    let blocked = step(super::view(1, 0), Action::Left);
    assert_eq!(blocked.progress, 0);
    assert!(blocked.outcome().collided);
    assert!(close(reward.reward(blocked.outcome()), -0.01 - 0.05));
    // A stop inside the success region earns the bonus; outside it, nothing but the step.
    let success = step(super::view(3, 0), Action::Stop);
    assert!(success.outcome().succeeded);
    assert!(close(reward.reward(success.outcome()), 2.5 - 0.01));
    let early = step(super::view(1, 0), Action::Stop);
    assert_eq!(
        early.outcome(),
        StepOutcome {
            progress: 0,
            succeeded: false,
            collided: false
        }
    );
    // Facing −x at x = 0 a rotation is optimal (facing +x is 2 rotations off).
    let turn = step(super::view(0, 2), Action::RotateCcw);
    assert_eq!(turn.progress, 1);
    let bad = RewardConfig {
        success: f32::NAN,
        ..RewardConfig::default()
    };
    let message = bad.check().unwrap_err().to_string();
    assert!(message.contains("reward.success"), "{message}");
}

fn outcome(progress: i32) -> StepOutcome {
    StepOutcome {
        progress,
        succeeded: false,
        collided: false,
    }
}

#[test]
fn each_segment_bootstraps_from_its_last_row_and_nothing_crosses_an_episode_end() {
    let config = ActorCriticConfig {
        discount: 0.5,
        reward: RewardConfig {
            progress: 1.0,
            success: 10.0,
            slack: 0.0,
            collision: 0.0,
        },
        ..ActorCriticConfig::default()
    };
    // A segment of 4 rows whose episode ends after row 1 (row 2 starts the next one), a
    // sampled state of one row, a segment of 2 rows.
    let layout = SegmentLayout {
        lengths: vec![4, 1, 2],
        outcomes: vec![
            outcome(1),
            StepOutcome {
                progress: 0,
                succeeded: true,
                collided: false,
            },
            outcome(-1),
            outcome(1),
            outcome(1),
            outcome(1),
            outcome(1),
        ],
        continues: vec![true, false, true, false, false, true, false],
        behaviour: vec![
            Some(0.5),
            None,
            Some(0.25),
            Some(1.0),
            None,
            Some(0.5),
            Some(0.5),
        ],
        executed: vec![0, 6, 1, 0, 0, 0, 0],
    };
    let values = [0.0, 0.0, 0.0, 4.0, 9.0, 0.0, 2.0];
    // π equals μ where both are known: every ratio 1.
    let policy = [
        Some(0.5),
        None,
        Some(0.25),
        Some(1.0),
        Some(0.5),
        Some(0.5),
        Some(0.5),
    ];
    let t = row_targets(&config, &layout, &values, &policy).unwrap();
    // Row 1's stop ends its episode: v_1 = 10; v_0 = 1 + 0.5·10 = 6.
    // Row 2: −1 + 0.5·V(row 3) = −1 + 2 = 1. Row 3 is the bootstrap.
    assert!(close(t.values[0], 6.0) && close(t.values[1], 10.0) && close(t.values[2], 1.0));
    assert!(close(t.values[5], 1.0 + 0.5 * 2.0));
    assert_eq!(
        t.value_rows,
        vec![true, true, true, false, false, true, false],
        "a segment's last row and a lone sampled state train no value"
    );
    assert_eq!(
        t.policy_rows,
        vec![true, false, true, false, false, true, false],
        "the stop has no policy gradient"
    );
    // A ratio above ρ̄ is truncated: π = 1 where μ = 0.25 weighs the advantage by 1.
    let mut greedy = policy;
    greedy[2] = Some(1.0);
    let t2 = row_targets(&config, &layout, &values, &greedy).unwrap();
    assert!(close(t2.advantages[2], t.advantages[2]));
    // And below it, the weight is the ratio: π = 0.125 where μ = 0.25 halves it.
    greedy[2] = Some(0.125);
    let t3 = row_targets(&config, &layout, &values, &greedy).unwrap();
    assert!(close(t3.advantages[2], 0.5 * t.advantages[2]));
    assert!(row_targets(&config, &layout, &values[..3], &policy).is_err());
}

/// Moves forward, drawing from fixed move probabilities it reports.
struct Reporting;

const REPORTED: [f32; NUM_MOVES] = [0.5, 0.1, 0.1, 0.1, 0.1, 0.1];

impl Policy for Reporting {
    fn act(&mut self, _: &StepInput<'_>) -> Action {
        Action::Forward
    }
    fn move_probabilities(&self) -> Option<[f32; NUM_MOVES]> {
        Some(REPORTED)
    }
}

#[test]
fn the_collector_records_the_mixed_behaviours_probability_of_each_executed_move() {
    let scene = corridor_with_images(12, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments: 4,
        segment_len: 6,
        expert_mix: 0.5,
        ..RolloutConfig::default()
    };
    let mut collector = collector_on(&scene, &experts, config, 9);
    // Without being asked, nothing is recorded.
    for seg in collector.collect(&mut Reporting).unwrap() {
        assert!(seg.steps.iter().all(|s| s.behaviour.is_none()));
    }
    collector.record_behaviour(true);
    let mut checked = 0;
    for _ in 0..20 {
        for seg in collector.collect(&mut Reporting).unwrap() {
            for s in &seg.steps {
                if s.executed == Action::Stop {
                    assert_eq!(s.behaviour, None);
                    continue;
                }
                let view = s.panorama[0];
                let optimal = experts.target(0).optimal_actions(view);
                let from_expert = if optimal.contains(s.executed) {
                    1.0 / optimal.len() as f32
                } else {
                    0.0
                };
                let expected = 0.5 * REPORTED[s.executed.id()] + 0.5 * from_expert;
                assert!(close(s.behaviour.unwrap(), expected), "{s:?}");
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "{checked}");
}

#[test]
fn the_experts_share_falls_linearly_to_its_final_value() {
    let config = RolloutConfig {
        expert_mix: 0.8,
        expert_mix_final: Some(0.2),
        expert_mix_updates: 100,
        ..RolloutConfig::default()
    };
    assert!((config.expert_mix_at(0) - 0.8).abs() < 1e-12);
    assert!((config.expert_mix_at(50) - 0.5).abs() < 1e-12);
    assert!((config.expert_mix_at(100) - 0.2).abs() < 1e-12);
    assert!((config.expert_mix_at(10_000) - 0.2).abs() < 1e-12);
    let fixed = RolloutConfig {
        expert_mix: 0.3,
        ..RolloutConfig::default()
    };
    assert_eq!(fixed.expert_mix_at(5_000), 0.3);
    let bad = RolloutConfig {
        expert_mix_final: Some(1.5),
        ..RolloutConfig::default()
    };
    let message = bad.check().unwrap_err().to_string();
    assert!(message.contains("rollout.expert_mix_final"), "{message}");
}

#[test]
fn a_run_with_the_actor_critic_term_trains_it_and_adds_a_value_head_to_an_imitation_checkpoint() {
    use neonav_model::config::Variant;
    let (_data, run, mut o) = tiny_run(10);
    o.steps = 3;
    o.checkpoint_every = 3;
    o.eval_every = 0;
    o.recipe.variant = Variant::NoVg;
    o.recipe.rollout.segments = 2;
    o.recipe.rollout.segment_len = 4;
    o.recipe.rollout.expert_mix = 0.5;
    // Imitation first: no value head.
    let imitation = train(&o, &Device::flex().autodiff(), |_| {}).unwrap();
    assert!(imitation.model.value.is_none());
    let imitation_ckpt = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap()
        .0;
    // Then the actor-critic term, from the imitation weights.
    let run2 = tempfile::tempdir().unwrap();
    let mut o2 = o.clone();
    o2.run = run2.path().to_path_buf();
    o2.recipe.actor_critic = Some(ActorCriticConfig::default());
    o2.init_from = Some(imitation_ckpt);
    let mut progress = Vec::new();
    let trainer = train(&o2, &Device::flex().autodiff(), |p| progress.push(p.loss)).unwrap();
    assert!(trainer.model.value.is_some());
    assert_eq!(progress.len(), 3);
    for terms in &progress {
        assert!(terms.value > 0.0 && terms.value.is_finite(), "{terms:?}");
        assert!(terms.entropy > 0.0 && terms.entropy <= (NUM_MOVES as f64).ln() + 1e-6);
        assert!(terms.policy_gradient.is_finite());
    }
    // A variant without a target checker is refused, naming the field.
    let mut no_tc = o2.recipe.clone();
    no_tc.variant = Variant::NoTc;
    let message = no_tc.check().unwrap_err().to_string();
    assert!(message.contains("actor_critic"), "{message}");
    let mut states = o2.recipe.clone();
    states.rollout.expert_states = true;
    assert!(states.check().is_err());
}

#[test]
fn an_imitation_weight_of_zero_leaves_the_moves_to_the_reward_alone() {
    use burn::tensor::{Int, Tensor, TensorData};
    use neonav_model::LossConfig;
    use neonav_model::network::Outputs;
    use neonav_model::training::loss::{Labels, loss};
    let device = Device::flex();
    let logits = Tensor::<2>::from_data(
        TensorData::new(
            vec![
                0.5f32, -0.2, 0.1, 0.0, 0.3, -0.4, -2.0, 0.2, 0.1, -0.3, 0.4, 0.0, 0.1, -2.0,
            ],
            [2, 7],
        ),
        &device,
    );
    let value = Tensor::<2>::from_data(TensorData::new(vec![0.2f32, -0.1], [2, 1]), &device);
    let out = Outputs {
        value: Some(value),
        ..Outputs::of_logits(logits)
    };
    let labels = Labels {
        action: Tensor::<1, Int>::from_data(TensorData::new(vec![3i64, 1], [2]), &device),
        collision: Tensor::<2>::zeros([2, 7], &device),
        stop: Tensor::<1>::zeros([2], &device),
        row_weights: None,
    };
    let layout = SegmentLayout {
        lengths: vec![2],
        outcomes: vec![outcome(1), outcome(-1)],
        continues: vec![true, false],
        behaviour: vec![Some(0.2), Some(0.3)],
        executed: vec![0, 2],
    };
    let total_with = |imitation: f64| {
        let mut weights = LossConfig::reference();
        weights.actor_critic = Some(ActorCriticConfig {
            imitation,
            ..ActorCriticConfig::default()
        });
        let (total, terms) = loss(&weights, &out, None, &labels, Some(&layout)).unwrap();
        (total.into_scalar::<f32>() as f64, terms)
    };
    let (imitating, terms) = total_with(1.0);
    let (from_reward, terms_from_reward) = total_with(0.0);
    // The cross-entropy is still measured (and logged) but no longer counts.
    assert!(terms.action > 0.1, "{terms:?}");
    assert!((terms_from_reward.action - terms.action).abs() < 1e-6);
    assert!(
        (imitating - from_reward - terms.action).abs() < 1e-5,
        "{imitating} − {from_reward} should be the action term {}",
        terms.action
    );
    assert!((from_reward - terms_from_reward.total).abs() < 1e-5);
    // A negative weight is refused by name.
    let bad = ActorCriticConfig {
        imitation: -1.0,
        ..ActorCriticConfig::default()
    };
    let message = bad.check().unwrap_err().to_string();
    assert!(message.contains("actor_critic.imitation"), "{message}");
}
