//! The procedural benchmark: determinism, graph invariants, targets, and the oracle.

use std::collections::BTreeMap;
use std::path::Path;

use neonav_env::dataset::{Dataset, GenerateOptions, generate_dataset};
use neonav_env::episode::{self, OraclePolicy, RandomPolicy};
use neonav_env::expert::SceneExperts;
use neonav_env::generator::{GeneratorConfig, generate_scene};
use neonav_env::graph;
use neonav_env::metrics::Summary;
use neonav_env::scene::{NUM_HEADINGS, yaw_difference_deg};
use neonav_env::{Action, Scene};

fn tiny_dataset(dir: &Path, seed: u64) {
    tiny_dataset_with(dir, seed, 2);
}

fn tiny_dataset_with(dir: &Path, seed: u64, train: usize) {
    let opts = GenerateOptions {
        train,
        test: 1,
        seed,
        tasks_per_split: 150,
        ..GenerateOptions::default()
    };
    generate_dataset(&GeneratorConfig::tiny(), &opts, dir, |_| {}).expect("generation succeeds");
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_files_and_another_seed_does_not() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    tiny_dataset(a.path(), 11);
    tiny_dataset(b.path(), 11);
    tiny_dataset(c.path(), 12);
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert!(fa.contains_key("dataset.json"));
    assert!(fa.contains_key("tasks/test.json"));
    assert!(fa.contains_key("scenes/train_000/observations.safetensors"));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(
            v == &fb[k],
            "{k} differs between two runs with the same seed"
        );
    }
    assert_ne!(
        fa["scenes/train_000/scene.json"],
        fc["scenes/train_000/scene.json"]
    );
}

/// `cluster local` generates its benchmark with more training homes than the default and
/// evaluates on its test split, which must be the default benchmark's, home for home and
/// task for task, for its figures to compare with every other one on that split.
#[test]
fn the_test_split_does_not_depend_on_the_number_of_training_homes() {
    let (two, five) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    tiny_dataset_with(two.path(), 11, 2);
    tiny_dataset_with(five.path(), 11, 5);
    let (f2, f5) = (files(two.path()), files(five.path()));
    let test_files: Vec<&String> = f2
        .keys()
        .filter(|k| k.starts_with("scenes/test_") || k.as_str() == "tasks/test.json")
        .collect();
    assert!(test_files.len() > 1, "{test_files:?}");
    for k in test_files {
        assert!(
            f2[k] == f5[k],
            "{k} changes with the number of training homes"
        );
    }
    assert!(f5.contains_key("scenes/train_004/scene.json"));
    assert!(f2["tasks/train.json"] != f5["tasks/train.json"]);
}

fn check_graph(scene: &Scene, step: f64) {
    let n = scene.num_views() as u32;
    for v in &scene.meta.views {
        for a in Action::MOVES {
            if let Some(w) = scene.next(v.id, a) {
                assert!(w < n, "transition out of range");
            }
        }
        // Rotations form 12-cycles and undo each other.
        let mut cur = v.id;
        for k in 1..=NUM_HEADINGS {
            cur = scene
                .next(cur, Action::RotateCcw)
                .expect("rotations always exist");
            let w = scene.view(cur);
            assert_eq!(w.position, v.position);
            assert_eq!(w.heading as usize, (v.heading as usize + k) % NUM_HEADINGS);
            assert_eq!(
                scene
                    .next(cur, Action::RotateCw)
                    .map(|b| scene.view(b).heading as usize),
                Some((v.heading as usize + k + 11) % NUM_HEADINGS)
            );
        }
        assert_eq!(cur, v.id, "12 rotations return to the start");
        // Translations keep the heading, move one lattice step (axis or diagonal neighbour)
        // roughly in the intended direction, and are undone by the opposite move.
        for (a, back, turn) in [
            (Action::Forward, Action::Backward, 0.0),
            (Action::Backward, Action::Forward, 180.0),
            (Action::Left, Action::Right, 90.0),
            (Action::Right, Action::Left, -90.0),
        ] {
            if let Some(w) = scene.next(v.id, a) {
                let wv = scene.view(w);
                assert_eq!(wv.heading, v.heading);
                let d = [
                    wv.position[0] - v.position[0],
                    wv.position[1] - v.position[1],
                ];
                let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
                assert!((len - step).abs() < 1e-9, "{a} moved {len}");
                let dir = d[1].atan2(d[0]).to_degrees();
                assert!(
                    yaw_difference_deg(dir, v.yaw_deg + turn) <= 30.0 + 1e-9,
                    "{a} went {dir}° from yaw {}",
                    v.yaw_deg
                );
                assert_eq!(scene.next(w, back), Some(v.id), "{a} then {back} returns");
            }
        }
    }
    let succ = graph::successors(&scene.transition_table());
    assert_eq!(
        graph::largest_scc(&succ).len(),
        scene.num_views(),
        "the view graph is strongly connected"
    );
}

#[test]
fn generated_homes_keep_the_graph_invariants() {
    let cfg = GeneratorConfig {
        resolution: 8,
        ..GeneratorConfig::default()
    };
    for seed in 0..3 {
        let scene = generate_scene(&cfg, "s", seed).unwrap();
        check_graph(&scene, cfg.step_m);
        let rooms = scene.meta.rooms.len();
        // Splitting stops early when no room is large enough, so the lower bound is 2.
        assert!((2..=cfg.rooms_max).contains(&rooms), "{rooms} rooms");
        let (w, d) = scene.meta.rooms.iter().fold((0.0f64, 0.0f64), |(w, d), r| {
            (w.max(r.max[0]), d.max(r.max[1]))
        });
        assert!(
            (6.0..=16.0).contains(&w) && (6.0..=16.0).contains(&d),
            "home is {w} × {d} m"
        );
        let classes: std::collections::BTreeSet<_> = scene
            .meta
            .objects
            .iter()
            .map(|o| o.class.as_str())
            .collect();
        assert!(classes.len() >= 6, "furniture variety: {classes:?}");
        assert!(
            scene.meta.targets.len() >= 15,
            "{} targets",
            scene.meta.targets.len()
        );
        // Robots never stand inside furniture or walls.
        for v in &scene.meta.views {
            for o in &scene.meta.objects {
                let r = neonav_env::geometry::Rect::new(o.min, o.max);
                assert!(r.distance_to(v.position) >= cfg.robot_radius_m - 1e-9);
            }
        }
    }
}

#[test]
fn non_axis_headings_snap_to_the_nearest_neighbour() {
    let cfg = GeneratorConfig {
        resolution: 8,
        ..GeneratorConfig::default()
    };
    let scene = generate_scene(&cfg, "s", 4).unwrap();
    let mut checked = 0;
    for v in scene.meta.views.iter().filter(|v| v.heading % 3 != 0) {
        if let Some(w) = scene.next(v.id, Action::Forward) {
            let p = scene.view(w).position;
            let d = [p[0] - v.position[0], p[1] - v.position[1]];
            // 30° off an axis the axis and diagonal neighbours tie; the shorter move wins.
            assert!(d[0].abs() < 1e-9 || d[1].abs() < 1e-9, "{d:?}");
            checked += 1;
        }
    }
    assert!(checked > 100);
}

#[test]
fn targets_show_their_object_in_the_central_region() {
    let dir = tempfile::tempdir().unwrap();
    tiny_dataset(dir.path(), 3);
    let ds = Dataset::open(dir.path()).unwrap();
    for scene in ds.load_split("train").unwrap() {
        let res = scene.observations.resolution;
        let (w, h) = (res.width as usize, res.height as usize);
        for t in &scene.meta.targets {
            let mask = scene.class_mask(t.view).unwrap();
            let cls = scene.class_id(&t.class).unwrap();
            let central: Vec<u8> = (h / 4..h - h / 4)
                .flat_map(|r| (w / 4..w - w / 4).map(move |c| (r, c)))
                .map(|(r, c)| mask[r * w + c])
                .collect();
            let cov = central.iter().filter(|&&c| c == cls).count() as f64 / central.len() as f64;
            assert!(cov >= 0.1, "target {} covers {cov}", t.id);
            assert!((cov - t.coverage).abs() < 1e-3);
            assert_ne!(t.class, "wall");
        }
    }
}

#[test]
fn oracle_scores_one_on_every_task_file_and_random_does_not() {
    let dir = tempfile::tempdir().unwrap();
    tiny_dataset(dir.path(), 5);
    let ds = Dataset::open(dir.path()).unwrap();
    for split in ["train", "test"] {
        let scenes = ds.load_split(split).unwrap();
        let file = ds.load_tasks(split, &scenes).unwrap();
        assert_eq!(file.tasks.len(), 150);
        assert!((0.0..=1.0).contains(&file.difficulty_p));
        let experts: Vec<_> = scenes
            .iter()
            .map(|s| SceneExperts::new(s, ds.meta.success))
            .collect();
        let pairs: Vec<_> = scenes.iter().zip(&experts).collect();
        for sampling in [false, true] {
            let results = episode::evaluate(&pairs, &file.tasks, 1, |_, e, seed| {
                if sampling {
                    Box::new(OraclePolicy::sampling(e, seed))
                } else {
                    Box::new(OraclePolicy::new(e))
                }
            });
            let s = Summary::of(&results);
            assert_eq!(s.overall.episodes, 150);
            assert_eq!(s.overall.success, 1.0, "{split}");
            assert_eq!(s.overall.spl, 1.0, "{split}");
            assert_eq!(s.overall.collisions, 0.0);
        }
        let random = Summary::of(&episode::evaluate(&pairs, &file.tasks, 1, |_, _, s| {
            Box::new(RandomPolicy::new(s))
        }));
        assert!(
            random.overall.success < 0.5,
            "random SR {}",
            random.overall.success
        );
        assert!(random.overall.collisions > 0.0);
    }
}
