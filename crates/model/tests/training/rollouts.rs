//! Rollouts: relabelling on a hand-made graph, and segments that each start a fresh task.

use super::*;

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

#[test]
fn every_segment_is_a_fresh_trajectory_with_the_samplers_near_starts() {
    use neonav_model::training::rollouts::RolloutConfig;
    let scene = corridor_with_images(12, 16);
    let experts = SceneExperts::new(&scene, SuccessCriterion::default());
    let config = RolloutConfig {
        segments: 6,
        segment_len: 5,
        ..RolloutConfig::default()
    };
    let mut collector = collector_on(&scene, &experts, config, 4);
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
