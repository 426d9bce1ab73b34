//! Scene and dataset files: round trips, and a clear error naming the file and the field
//! for every kind of damage.

use std::path::Path;

use neonav_env::EnvError;
use neonav_env::dataset::{Dataset, GenerateOptions, generate_dataset};
use neonav_env::generator::GeneratorConfig;
use neonav_env::io::{self, OBSERVATIONS, SCENE_JSON};
use safetensors::{Dtype, tensor::TensorView};
use serde_json::Value;

/// A change to a scene.json and the field its error must name.
type JsonEdit = Box<dyn Fn(&mut Value)>;
/// (name, dtype, shape, bytes) of a tensor to write.
type RawTensor = (&'static str, Dtype, Vec<usize>, Vec<u8>);

fn saved_corridor() -> (tempfile::TempDir, neonav_env::Scene) {
    let dir = tempfile::tempdir().unwrap();
    let scene = neonav_env::testing::corridor(3);
    io::save_scene(dir.path(), &scene).unwrap();
    (dir, scene)
}

fn edit_json(path: &Path, f: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, serde_json::to_vec(&v).unwrap()).unwrap();
}

/// Loads and returns the error's message, which must name the file.
fn load_err(dir: &Path, file: &str) -> String {
    let err = io::load_scene(dir).expect_err("a damaged scene must not load");
    let msg = err.to_string();
    assert!(msg.contains(file), "{msg:?} does not name {file}");
    msg
}

#[test]
fn scene_round_trips_exactly() {
    let (dir, scene) = saved_corridor();
    let loaded = io::load_scene(dir.path()).unwrap();
    assert_eq!(loaded, scene);
    // Readable as plain JSON with the documented keys.
    let v: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join(SCENE_JSON)).unwrap()).unwrap();
    assert_eq!(v["views"][0]["transitions"]["forward"], 4);
    assert_eq!(v["views"][0]["transitions"]["left"], Value::Null);
}

#[test]
fn bad_json_is_reported_with_its_file() {
    let (dir, _) = saved_corridor();
    let path = dir.path().join(SCENE_JSON);
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    let msg = load_err(dir.path(), SCENE_JSON);
    assert!(msg.contains("invalid JSON"), "{msg}");
}

#[test]
fn a_missing_key_is_named() {
    let (dir, _) = saved_corridor();
    edit_json(&dir.path().join(SCENE_JSON), |v| {
        v.as_object_mut().unwrap().remove("views");
    });
    let msg = load_err(dir.path(), SCENE_JSON);
    assert!(msg.contains("missing field `views`"), "{msg}");
}

#[test]
fn a_transition_out_of_range_is_named() {
    let (dir, _) = saved_corridor();
    edit_json(&dir.path().join(SCENE_JSON), |v| {
        v["views"][3]["transitions"]["left"] = 999.into()
    });
    let msg = load_err(dir.path(), SCENE_JSON);
    assert!(msg.contains("views[3].transitions.left"), "{msg}");
    assert!(msg.contains("999"), "{msg}");
}

#[test]
fn inconsistent_ids_and_references_are_named() {
    let cases: Vec<(&str, JsonEdit)> = vec![
        ("views[2].id", Box::new(|v| v["views"][2]["id"] = 7.into())),
        (
            "targets[0].view",
            Box::new(|v| v["targets"][0]["view"] = 100.into()),
        ),
        (
            "views[1].transitions.rotate_ccw",
            Box::new(|v| v["views"][1]["transitions"]["rotate_ccw"] = Value::Null),
        ),
        (
            "format",
            Box::new(|v| v["format"] = "something-else".into()),
        ),
        ("version", Box::new(|v| v["version"] = 99.into())),
        (
            "heading",
            Box::new(|v| v["views"][0]["heading"] = "north".into()),
        ),
    ];
    for (field, edit) in cases {
        let (dir, _) = saved_corridor();
        edit_json(&dir.path().join(SCENE_JSON), |v| edit(v));
        let msg = load_err(dir.path(), SCENE_JSON);
        assert!(msg.contains(field), "{field}: {msg}");
    }
}

fn write_tensors(dir: &Path, tensors: Vec<RawTensor>) {
    let views: Vec<(&str, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| (*n, TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(
        dir.join(OBSERVATIONS),
        safetensors::serialize(views, None).unwrap(),
    )
    .unwrap();
}

#[test]
fn tensor_shape_dtype_and_presence_are_checked() {
    // The corridor has 12 views of 4 × 4.
    let v = 12;
    let cases: Vec<(&str, Vec<RawTensor>)> = vec![
        (
            "shape",
            vec![("depth", Dtype::U16, vec![v, 4, 5], vec![0; v * 20 * 2])],
        ),
        (
            "shape",
            vec![(
                "depth",
                Dtype::U16,
                vec![v - 1, 4, 4],
                vec![0; (v - 1) * 16 * 2],
            )],
        ),
        (
            "dtype",
            vec![("depth", Dtype::U8, vec![v, 4, 4], vec![0; v * 16])],
        ),
        (
            "missing",
            vec![("rgb", Dtype::U8, vec![v, 4, 4, 3], vec![0; v * 48])],
        ),
        (
            "dtype",
            vec![
                ("depth", Dtype::U16, vec![v, 4, 4], vec![0; v * 32]),
                ("rgb", Dtype::F32, vec![v, 4, 4, 3], vec![0; v * 48 * 4]),
            ],
        ),
        (
            "class id 9",
            vec![
                ("depth", Dtype::U16, vec![v, 4, 4], vec![0; v * 32]),
                ("class", Dtype::U8, vec![v, 4, 4], vec![9; v * 16]),
            ],
        ),
    ];
    for (expect, tensors) in cases {
        let (dir, _) = saved_corridor();
        write_tensors(dir.path(), tensors);
        let msg = load_err(dir.path(), OBSERVATIONS);
        assert!(msg.contains(expect), "{expect}: {msg}");
    }
}

#[test]
fn truncated_or_missing_observations_are_reported() {
    let (dir, _) = saved_corridor();
    let path = dir.path().join(OBSERVATIONS);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    let msg = load_err(dir.path(), OBSERVATIONS);
    assert!(msg.contains("not a valid safetensors file"), "{msg}");
    std::fs::remove_file(&path).unwrap();
    assert!(matches!(
        io::load_scene(dir.path()),
        Err(EnvError::Io { .. })
    ));
}

#[test]
fn dataset_and_task_files_are_validated() {
    let dir = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(dir.path(), 20).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let scenes = ds.load_split("test").unwrap();
    ds.load_tasks("test", &scenes).unwrap();

    // A task whose target does not exist.
    let tasks = dir.path().join("tasks/test.json");
    let original = std::fs::read(&tasks).unwrap();
    edit_json(&tasks, |v| v["tasks"][3]["target"] = 500.into());
    let msg = ds.load_tasks("test", &scenes).unwrap_err().to_string();
    assert!(
        msg.contains("tasks/test.json") && msg.contains("tasks[3].target"),
        "{msg}"
    );
    std::fs::write(&tasks, &original).unwrap();

    // A split naming a scene that is not there.
    let meta = dir.path().join("dataset.json");
    edit_json(&meta, |v| v["splits"]["test"][0] = "nowhere".into());
    let msg = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        msg.contains("dataset.json") && msg.contains("splits.test[0]"),
        "{msg}"
    );
    edit_json(&meta, |v| v["splits"]["test"][0] = "../escape".into());
    let msg = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("not a plain name"), "{msg}");

    // Generating over an existing dataset is refused and leaves it intact.
    let before = std::fs::read(&meta).unwrap();
    let err = neonav_env::testing::tiny_dataset(dir.path(), 20).unwrap_err();
    assert!(err.to_string().contains("already holds a dataset"), "{err}");
    assert_eq!(std::fs::read(&meta).unwrap(), before);
}

#[test]
fn a_subset_keeps_the_named_homes_and_targets_in_both_splits() {
    use neonav_env::dataset::{SubsetOptions, subset};
    let dir = tempfile::tempdir().unwrap();
    let source_dir = dir.path().join("full");
    let opts = GenerateOptions {
        train: 2,
        test: 1,
        tasks_per_split: 20,
        ..GenerateOptions::default()
    };
    generate_dataset(&GeneratorConfig::tiny(), &opts, &source_dir, |_| {}).unwrap();
    let source = Dataset::open(&source_dir).unwrap();
    let mut options = SubsetOptions {
        scenes: vec!["train_001".into()],
        targets: Some(1),
        tasks_per_split: 30,
        seed: 4,
        overwrite: false,
    };
    let out = dir.path().join("one");
    subset(&source, &options, &out).unwrap();

    let small = Dataset::open(&out).unwrap();
    for split in ["train", "test"] {
        assert_eq!(small.split(split).unwrap(), ["train_001".to_string()]);
        let scenes = small.load_split(split).unwrap();
        assert_eq!(scenes[0].meta.targets.len(), 1);
        let file = small.load_tasks(split, &scenes).unwrap();
        assert_eq!(file.tasks.len(), 30);
        assert!(
            file.tasks
                .iter()
                .all(|t| t.target == 0 && t.scene == "train_001")
        );
    }
    let original = source.load_scene("train_001").unwrap();
    let copied = small.load_scene("train_001").unwrap();
    assert_eq!(copied.observations.depth, original.observations.depth);
    assert_eq!(copied.meta.views, original.meta.views);

    // Bad requests name what is wrong and write nothing.
    options.scenes = vec!["nowhere".into()];
    let err = subset(&source, &options, &dir.path().join("bad")).unwrap_err();
    assert!(err.to_string().contains("nowhere"), "{err}");
    assert!(!dir.path().join("bad").exists());
    options.scenes = vec!["train_000".into()];
    let err = subset(&source, &options, &out).unwrap_err();
    assert!(err.to_string().contains("already holds a dataset"), "{err}");
    options.targets = Some(0);
    let err = subset(&source, &options, &dir.path().join("none")).unwrap_err();
    assert!(err.to_string().contains("target"), "{err}");
}
