//! Expert, episodes and metrics on hand-made graphs, where the answers are known.

use neonav_env::episode::{self, EpisodeResult, OraclePolicy, Policy, StepInput, run_episode, spl};
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::metrics::{Metrics, Outcomes, Summary};
use neonav_env::tasks::{SamplerConfig, Task, TaskSampler, difficulty_p};
use neonav_env::{Action, Scene};

fn task(scene: &Scene, start: u32, moves: u32) -> Task {
    Task {
        id: 0,
        scene: scene.name().into(),
        target: 0,
        start,
        shortest_moves: moves,
        geodesic_m: 0.0,
        euclidean_m: 0.0,
        source: None,
    }
}

/// Plays a fixed list of actions, then stops.
struct Scripted(Vec<Action>, usize);

impl Policy for Scripted {
    fn act(&mut self, _input: &StepInput<'_>) -> Action {
        let a = self.0.get(self.1).copied().unwrap_or(Action::Stop);
        self.1 += 1;
        a
    }
}

#[test]
fn expert_distances_and_all_optimal_actions_on_a_corridor() {
    // 5 positions at x = 0..4; the target faces +x at x = 4. Success: within 1 m and under 90°
    // of heading, so the region is {x=3, x=4} facing +x.
    let scene = neonav_env::testing::corridor(5);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let e = experts.target(0);
    let view = |p: u32, h: u32| p * 4 + h;
    assert_eq!(e.distance(view(4, 0)), Some(0));
    assert_eq!(e.distance(view(3, 0)), Some(0));
    assert_eq!(e.distance(view(2, 0)), Some(1));
    assert_eq!(e.distance(view(0, 0)), Some(3));
    // Facing −x at x = 0: "backward" ×3 reaches x = 3 still facing away, so two rotations
    // are needed either way: 5 actions.
    assert_eq!(e.distance(view(0, 2)), Some(5));
    assert!(e.optimal_actions(view(3, 0)).contains(Action::Stop));
    assert_eq!(e.optimal_actions(view(3, 0)).len(), 1);
    assert_eq!(
        e.optimal_actions(view(2, 0)).iter().collect::<Vec<_>>(),
        vec![Action::Forward]
    );
    // ... and every order of those moves is shortest: three optimal first actions, the
    // multi-modality the method is about.
    let set = e.optimal_actions(view(0, 2));
    assert_eq!(
        set.iter().collect::<Vec<_>>(),
        vec![Action::Backward, Action::RotateCcw, Action::RotateCw]
    );
    // Facing +y at x = 0 only rotate_cw leads straight to a translation towards the goal.
    assert_eq!(
        e.optimal_actions(view(0, 1)).iter().collect::<Vec<_>>(),
        vec![Action::RotateCw]
    );
    assert_eq!(e.distance(view(0, 1)), Some(4));
}

#[test]
fn oracle_reaches_every_start_with_spl_one() {
    let scene = neonav_env::testing::corridor(6);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let e = experts.target(0);
    for start in 0..scene.num_views() as u32 {
        let d = e.distance(start).expect("corridor is connected");
        let r = run_episode(
            &scene,
            e,
            &task(&scene, start, d),
            &mut OraclePolicy::new(e),
            episode::MAX_ACTIONS,
        );
        assert!(r.success, "start {start}");
        assert_eq!(r.spl, 1.0, "start {start}");
        assert_eq!(r.actions, d + 1);
        assert_eq!(r.collisions, 0);
    }
}

#[test]
fn collisions_count_steps_and_spl_uses_actions_taken() {
    let scene = neonav_env::testing::corridor(5);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let e = experts.target(0);
    // Start at x = 0 facing +x: shortest is 3 moves + stop = 4 actions.
    let start = 0;
    // Two blocked "left" moves (collisions, the agent stays), then the optimal path.
    let mut p = Scripted(
        vec![
            Action::Left,
            Action::Left,
            Action::Forward,
            Action::Forward,
            Action::Forward,
        ],
        0,
    );
    let r = run_episode(
        &scene,
        e,
        &task(&scene, start, 3),
        &mut p,
        episode::MAX_ACTIONS,
    );
    assert!(r.success);
    assert_eq!(r.collisions, 2);
    assert_eq!(r.actions, 6);
    assert_eq!(r.shortest_actions, 4);
    assert!((r.spl - 4.0 / 6.0).abs() < 1e-12);
    assert_eq!(r.trace.iter().filter(|s| s.collided).count(), 2);

    // Stopping too early fails and scores 0.
    let mut p = Scripted(vec![Action::Forward], 0);
    let r = run_episode(
        &scene,
        e,
        &task(&scene, start, 3),
        &mut p,
        episode::MAX_ACTIONS,
    );
    assert!(!r.success);
    assert!(r.stopped);
    assert_eq!(r.spl, 0.0);

    // Never stopping ends at the action limit without success, even inside the region.
    let mut p = Scripted(vec![Action::Forward; 200], 0);
    let r = run_episode(&scene, e, &task(&scene, start, 3), &mut p, 10);
    assert!(!r.stopped && !r.success);
    assert_eq!(r.actions, 10);
    assert_eq!(r.collisions, 10 - 4, "forward is blocked after x = 4");
}

#[test]
fn outcomes_tell_wrong_stops_from_timeouts_and_see_a_goal_passed_by() {
    let scene = neonav_env::testing::corridor(5);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let e = experts.target(0);
    // From x = 0 the success region is 3 forward moves away.
    let play = |actions: Vec<Action>, limit: usize| {
        run_episode(
            &scene,
            e,
            &task(&scene, 0, 3),
            &mut Scripted(actions, 0),
            limit,
        )
    };
    let success = play(vec![Action::Forward; 3], episode::MAX_ACTIONS);
    let wrong_stop = play(vec![Action::Forward], episode::MAX_ACTIONS);
    // Walks into the region and on to the corridor's end, never stopping.
    let timeout = play(vec![Action::Forward; 200], 10);
    let stayed = play(vec![Action::Left; 200], 10);
    assert_eq!(success.closest_actions, Some(0));
    assert_eq!(wrong_stop.closest_actions, Some(2));
    assert_eq!(timeout.closest_actions, Some(0));
    assert_eq!(
        stayed.closest_actions,
        Some(3),
        "the start counts as visited"
    );

    let outcomes = Outcomes::of(&[success, wrong_stop, timeout.clone(), stayed]);
    assert_eq!(
        outcomes,
        Some(Outcomes {
            successes: 1,
            wrong_stops: 1,
            timeouts: 2,
            failures_through_goal: 1,
            failures_near_goal: 2,
        })
    );
    // A result without its path (as read back from a store) leaves the outcomes unknown.
    let unknown = EpisodeResult {
        closest_actions: None,
        ..timeout
    };
    assert_eq!(Outcomes::of(&[unknown]), None);
}

#[test]
fn spl_and_success_rate_arithmetic() {
    assert_eq!(spl(true, 4, 4), 1.0);
    assert_eq!(spl(true, 4, 8), 0.5);
    assert_eq!(spl(false, 4, 4), 0.0);
    // Taking fewer actions than the shortest cannot score above 1.
    assert_eq!(spl(true, 4, 2), 1.0);
    let mk =
        |scene: &str, success: bool, spl: f64, collisions: u32, trace: Vec<bool>| EpisodeResult {
            scene: scene.into(),
            task: 0,
            success,
            spl,
            collisions,
            actions: trace.len() as u32,
            shortest_actions: 1,
            stopped: true,
            final_view: 0,
            closest_actions: Some(0),
            trace: trace
                .into_iter()
                .map(|collided| episode::StepRecord {
                    view: 0,
                    action: Action::Forward,
                    collided,
                })
                .collect(),
        };
    let results = vec![
        mk("a", true, 1.0, 0, vec![false, false]),
        mk("a", false, 0.0, 3, vec![true, true, true, false]),
        mk("b", true, 0.5, 1, vec![true]),
        mk("b", false, 0.0, 0, vec![false, false, false]),
    ];
    let s = Summary::of(&results);
    assert_eq!(
        s.overall,
        Metrics {
            episodes: 4,
            success: 0.5,
            spl: 0.375,
            collisions: 1.0
        }
    );
    assert_eq!(
        s.per_scene["a"],
        Metrics {
            episodes: 2,
            success: 0.5,
            spl: 0.5,
            collisions: 1.5
        }
    );
    assert_eq!(s.per_scene["b"].spl, 0.25);
    // Per-scene figures pool back into the overall ones (what a results store lists).
    assert_eq!(Metrics::pooled(s.per_scene.values()), s.overall);
    assert_eq!(Metrics::pooled([]), Metrics::default());
    // Step 0: 2 of 4 collided; step 1: 1 of 3 running; step 2: 1 of 2; step 3: 0 of 1.
    assert_eq!(s.collision_rate_per_step, vec![0.5, 1.0 / 3.0, 0.5, 0.0]);
    // Every task here is one action long: one group, the overall figures; empty groups
    // are left out.
    assert_eq!(s.by_shortest_path.len(), 1);
    assert_eq!(s.by_shortest_path[0].actions, "1-4");
    assert_eq!(s.by_shortest_path[0].metrics, s.overall);
    let mut lengths = results.clone();
    for (r, shortest) in lengths.iter_mut().zip([4, 5, 19, 20]) {
        r.shortest_actions = shortest;
    }
    let groups = Summary::of(&lengths).by_shortest_path;
    let names: Vec<&str> = groups.iter().map(|g| g.actions.as_str()).collect();
    assert_eq!(names, ["1-4", "5-9", "10-19", "20+"]);
    assert_eq!(
        groups.iter().map(|g| g.metrics.success).collect::<Vec<_>>(),
        [1.0, 0.0, 1.0, 0.0]
    );
    assert_eq!(s.running_per_step, vec![4, 3, 2, 1]);
}

#[test]
fn sampler_respects_near_and_far_distances() {
    let scene = neonav_env::testing::corridor(12);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let sampler = TaskSampler::new(vec![(&scene, &experts)], SamplerConfig::default()).unwrap();
    let file = sampler.task_file("test", 2000, 3);
    assert_eq!(file.tasks.len(), 2000);
    let near = file.tasks.iter().filter(|t| t.shortest_moves <= 2).count() as f64 / 2000.0;
    assert!((near - 1.0 / 7.0).abs() < 0.03, "near share {near}");
    for t in &file.tasks {
        assert!(t.shortest_moves >= 1);
        assert_eq!(experts.target(0).distance(t.start), Some(t.shortest_moves));
        assert!(t.geodesic_m + 1e-9 >= t.euclidean_m);
    }
    // On a straight corridor every task is straight: P = 1.
    assert_eq!(file.difficulty_p, 1.0);
    // Same seed, same tasks.
    assert_eq!(
        sampler.task_file("test", 50, 3),
        sampler.task_file("test", 50, 3)
    );
}

#[test]
fn difficulty_counts_the_share_of_straight_tasks() {
    let t = |geo: f64, euc: f64| Task {
        id: 0,
        scene: "s".into(),
        target: 0,
        start: 0,
        shortest_moves: 1,
        geodesic_m: geo,
        euclidean_m: euc,
        source: None,
    };
    let tasks = vec![
        t(1.0, 1.0),
        t(1.1, 1.0),
        t(1.5, 1.0),
        t(0.0, 0.0),
        t(3.0, 1.0),
    ];
    assert!((difficulty_p(&tasks) - 0.6).abs() < 1e-12);
}

#[test]
fn evaluation_is_deterministic_for_a_seed() {
    let scene = neonav_env::testing::corridor(8);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let sampler = TaskSampler::new(vec![(&scene, &experts)], SamplerConfig::default()).unwrap();
    let tasks = sampler.task_file("test", 64, 1).tasks;
    let pairs = [(&scene, &experts)];
    let run = |seed| {
        episode::evaluate(&pairs, &tasks, seed, |_, _, s| {
            Box::new(episode::RandomPolicy::new(s))
        })
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn spl_divides_by_the_path_to_the_region_or_to_the_stop_as_the_rule_says() {
    // Corridor of 5; the region is {x=3, x=4} facing +x. The agent walks to x=4 (4 moves)
    // and stops: 5 actions. Into the region takes 3 moves (l = 4); to where it stopped, 4
    // (l = 5), which it walked exactly.
    let scene = neonav_env::testing::corridor(5);
    let walk = vec![Action::Forward; 4];
    for (spl_path, expected) in [
        (neonav_env::expert::SplPath::ToRegion, 4.0 / 5.0),
        (neonav_env::expert::SplPath::ToStop, 1.0),
    ] {
        let rule = SuccessCriterion {
            spl: spl_path,
            ..SuccessCriterion::default()
        };
        let experts = SceneExperts::new(&scene, rule);
        let r = run_episode(
            &scene,
            experts.target(0),
            &task(&scene, 0, 3),
            &mut Scripted(walk.clone(), 0),
            episode::MAX_ACTIONS,
        );
        assert!(r.success && r.actions == 5, "{r:?}");
        assert!((r.spl - expected).abs() < 1e-12, "{spl_path:?}: {}", r.spl);
    }
}

#[test]
fn a_rule_on_camera_centres_refuses_scenes_without_them() {
    let scene = neonav_env::testing::corridor(3);
    let msg = SuccessCriterion::paper().check(&scene).unwrap_err();
    assert!(
        msg.contains("camera centres") && msg.contains("view 0"),
        "{msg}"
    );
    assert!(SuccessCriterion::default().check(&scene).is_ok());
    let bad = SuccessCriterion {
        radius: f64::NAN,
        ..SuccessCriterion::default()
    };
    assert!(bad.check(&scene).unwrap_err().contains("radius"));
}

#[test]
fn datasets_written_before_the_unit_existed_still_read() {
    let old: SuccessCriterion =
        serde_json::from_str(r#"{"radius_m": 1.0, "max_heading_deg": 90.0}"#).unwrap();
    assert_eq!(old, SuccessCriterion::default());
    let paper: SuccessCriterion =
        serde_json::from_str(&serde_json::to_string(&SuccessCriterion::paper()).unwrap()).unwrap();
    assert_eq!(paper, SuccessCriterion::paper());
}
