//! Datasets assembled from imported scenes: splits, the success rule, task lists by image
//! name (text and the paper's pickles), goals registered as targets, clear refusals.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use neonav_env::assemble::{AssembleOptions, LISTED_GOAL_CLASS, assemble};
use neonav_env::dataset::Dataset;
use neonav_env::expert::{SceneExperts, SuccessCriterion};
use neonav_env::{avd, episode, io};

/// Two imported fixture homes, Home_a and Home_b, as scene directories under `root`.
fn imported_homes(root: &Path) -> (PathBuf, PathBuf) {
    let src = root.join("avd");
    avd::write_fixture(&src).unwrap();
    let dirs: Vec<PathBuf> = ["Home_a", "Home_b"]
        .iter()
        .map(|name| {
            let scene = avd::import(&src, name, 8).unwrap();
            let dir = root.join("imported").join(name);
            io::save_scene(&dir, &scene).unwrap();
            dir
        })
        .collect();
    (dirs[0].clone(), dirs[1].clone())
}

fn options(a: &Path, b: &Path, success: SuccessCriterion) -> AssembleOptions {
    AssembleOptions {
        splits: BTreeMap::from([
            ("train".to_string(), vec![a.to_path_buf()]),
            ("test".to_string(), vec![b.to_path_buf()]),
        ]),
        success,
        sampler: Default::default(),
        task_lists: BTreeMap::new(),
        list_take: None,
        tasks_per_split: 50,
        seed: 3,
        overwrite: false,
    }
}

/// The fixture's image names: position p, heading h.
fn image(p: u32, h: u32) -> String {
    format!("0001100{:06}01", p * 12 + h + 1)
}

#[test]
fn imported_homes_make_a_dataset_with_sampled_tasks() {
    let root = tempfile::tempdir().unwrap();
    let (a, b) = imported_homes(root.path());
    let out = root.path().join("dataset");
    let (meta, reports) =
        assemble(&options(&a, &b, SuccessCriterion::default()), &out, |_| {}).unwrap();
    assert_eq!(meta.source, "avd");
    assert_eq!(meta.splits["test"], vec!["Home_b".to_string()]);
    assert!(reports.iter().all(|r| !r.listed && r.tasks == 50));
    let ds = Dataset::open(&out).unwrap();
    let scenes = ds.load_split("test").unwrap();
    let file = ds.load_tasks("test", &scenes).unwrap();
    assert_eq!(file.tasks.len(), 50);
    assert!(file.tasks.iter().all(|t| t.scene == "Home_b"));
    // A second assembly into the same place is refused unless asked to replace it.
    let msg = assemble(&options(&a, &b, SuccessCriterion::default()), &out, |_| {})
        .unwrap_err()
        .to_string();
    assert!(msg.contains("already holds a dataset"), "{msg}");
}

#[test]
fn listed_tasks_keep_their_order_and_register_their_goals_under_the_paper_rule() {
    let root = tempfile::tempdir().unwrap();
    let (a, b) = imported_homes(root.path());
    let text = root.path().join("list.txt");
    std::fs::write(
        &text,
        format!(
            "# scene start goal\nHome_b {} {}\nHome_b,{}.jpg,{}.jpg\n",
            image(0, 0),
            image(5, 0),
            image(0, 3),
            image(2, 0)
        ),
    )
    .unwrap();
    // The paper's lists are pickles of [world, start, goal] lists.
    let pickle = root.path().join("Onediff");
    let rows = vec![vec!["Home_b".to_string(), image(3, 0), image(1, 0)]];
    std::fs::write(
        &pickle,
        serde_pickle::to_vec(&rows, serde_pickle::SerOptions::new()).unwrap(),
    )
    .unwrap();
    let mut opts = options(&a, &b, SuccessCriterion::paper());
    opts.task_lists
        .insert("test".into(), vec![text.clone(), pickle.clone()]);
    let out = root.path().join("dataset");
    let (meta, reports) = assemble(&opts, &out, |_| {}).unwrap();
    assert_eq!(meta.success, SuccessCriterion::paper());
    let test = reports.iter().find(|r| r.split == "test").unwrap();
    assert!(test.listed);
    assert_eq!(test.tasks, 3);
    // Views 60 (position 5) and 24 (position 2) were not targets; view 12 already was.
    assert_eq!(test.goals_registered, 2);

    let ds = Dataset::open(&out).unwrap();
    let scenes = ds.load_split("test").unwrap();
    let file = ds.load_tasks("test", &scenes).unwrap();
    let starts: Vec<u32> = file.tasks.iter().map(|t| t.start).collect();
    assert_eq!(starts, vec![0, 3, 36]);
    let source = file.tasks[1].source.as_ref().unwrap();
    assert_eq!(
        (source.start_image.as_str(), source.goal_image.as_str()),
        (image(0, 3).as_str(), image(2, 0).as_str())
    );
    let scene = &scenes[0];
    let goal = scene.target(file.tasks[0].target);
    assert_eq!((goal.view, goal.class.as_str()), (60, LISTED_GOAL_CLASS));
    // Under the paper's rule only the goal image's own camera centre is within 1.0 raw
    // units (the fixture's cameras at one position are 10 units apart): from view 0,
    // forward twice and left once reach it.
    assert_eq!(file.tasks[0].shortest_moves, 3);
    let experts = SceneExperts::new(scene, ds.meta.success);
    for t in &file.tasks {
        assert_eq!(
            experts.target(t.target).distance(t.start),
            Some(t.shortest_moves)
        );
    }
    // Episodes run under the dataset's rule; the oracle succeeds with SPL 1 every time.
    let pairs = vec![(scene, &experts)];
    let results = episode::evaluate(&pairs, &file.tasks, 0, |_, e, _| {
        Box::new(episode::OraclePolicy::new(e))
    });
    assert!(
        results
            .iter()
            .all(|r| r.success && (r.spl - 1.0).abs() < 1e-12)
    );

    // Taking the first task of each list.
    opts.list_take = Some(1);
    opts.overwrite = true;
    let (_, reports) = assemble(&opts, &out, |_| {}).unwrap();
    assert_eq!(reports.iter().find(|r| r.split == "test").unwrap().tasks, 2);
}

#[test]
fn bad_task_lists_and_rules_are_refused_with_the_cause() {
    let root = tempfile::tempdir().unwrap();
    let (a, b) = imported_homes(root.path());
    let out = root.path().join("dataset");
    let with_list = |content: &str| {
        let list = root.path().join("bad.txt");
        std::fs::write(&list, content).unwrap();
        let mut opts = options(&a, &b, SuccessCriterion::default());
        opts.task_lists.insert("test".into(), vec![list]);
        assemble(&opts, &out, |_| {}).unwrap_err().to_string()
    };
    let msg = with_list(&format!(
        "Home_b {} {}\nHome_b {} 999999\n",
        image(0, 0),
        image(1, 0),
        image(0, 0)
    ));
    assert!(
        msg.contains("bad.txt") && msg.contains("task 1") && msg.contains("999999"),
        "{msg}"
    );
    let msg = with_list(&format!("Home_a {} {}\n", image(0, 0), image(1, 0)));
    assert!(msg.contains("not in this split"), "{msg}");
    let msg = with_list("Home_b only-two\n");
    assert!(msg.contains("2 fields"), "{msg}");
    let msg = with_list("# nothing\n");
    assert!(msg.contains("lists no tasks"), "{msg}");
    // The dead-end position's images were left out by the import.
    let msg = with_list(&format!("Home_b {} {}\n", image(0, 0), image(6, 0)));
    assert!(msg.contains("left out"), "{msg}");

    // The paper's rule needs the camera centres that only AVD imports record.
    let procedural = root.path().join("corridor");
    io::save_scene(&procedural, &neonav_env::testing::corridor(3)).unwrap();
    let mut opts = options(&a, &procedural, SuccessCriterion::paper());
    opts.overwrite = true;
    let msg = assemble(&opts, &out, |_| {}).unwrap_err().to_string();
    assert!(msg.contains("camera centres"), "{msg}");

    // Lists for a split that does not exist.
    let mut opts = options(&a, &b, SuccessCriterion::default());
    opts.task_lists
        .insert("val".into(), vec![root.path().join("x")]);
    let msg = assemble(&opts, &out, |_| {}).unwrap_err().to_string();
    assert!(msg.contains("val"), "{msg}");
}
