//! Scenes: generating, summarising and drawing the procedural benchmark, importing AVD
//! homes and assembling them into a dataset, and bad input refused with nothing lost.

use super::*;

#[test]
fn generate_info_render_and_map() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let d = ds.to_str().unwrap();

    let info: serde_json::Value =
        serde_json::from_str(&ok(&["scenes", "info", d, "--json"])).unwrap();
    assert_eq!(info["splits"]["train"]["scenes"], 2);
    assert_eq!(info["splits"]["test"]["task_file"]["tasks"], 40);
    assert_eq!(info["scenes"].as_array().unwrap().len(), 3);
    assert!(info["scenes"][0]["views"].as_u64().unwrap() > 12);
    let table = ok(&["scenes", "info", d]);
    assert!(
        table.contains("train_000") && table.contains("P ="),
        "{table}"
    );

    let views = tmp.path().join("views.png");
    ok(&[
        "scenes",
        "render",
        d,
        "--scene",
        "train_000",
        "--view",
        "0",
        "--out",
        views.to_str().unwrap(),
    ]);
    // 4 panorama views side by side, in 3 rows (depth, RGB, class), 6 px apart.
    let (w, h) = png_size(&views);
    let tile = (w - 5 * 6) / 4;
    assert_eq!(h, 3 * tile + 4 * 6, "{w}×{h}");
    let map = tmp.path().join("maps/map.png");
    ok(&[
        "scenes",
        "map",
        d,
        "--scene",
        "test_000",
        "--out",
        map.to_str().unwrap(),
    ]);
    let (w, h) = png_size(&map);
    assert!(w >= 100 && h >= 100);

    // A single scene directory works too.
    let scene_dir = ds.join("scenes/train_001");
    let info: serde_json::Value = serde_json::from_str(&ok(&[
        "scenes",
        "info",
        scene_dir.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert_eq!(info["scene"]["name"], "train_001");

    // Built-in policies on the task file: the oracle is perfect.
    let oracle: serde_json::Value = serde_json::from_str(&ok(&[
        "scenes", "baseline", d, "--policy", "oracle", "--split", "test", "--json",
    ]))
    .unwrap();
    assert_eq!(oracle["success"], 1.0);
    assert_eq!(oracle["spl"], 1.0);
    assert_eq!(oracle["episodes"], 40);
}

#[test]
fn bad_input_gets_a_clear_error_and_loses_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let d = ds.to_str().unwrap();
    let before = std::fs::read(ds.join("dataset.json")).unwrap();

    let err = fails(&["scenes", "generate", "--out", d, "--preset", "tiny"]);
    assert!(err.contains("already holds a dataset"), "{err}");
    assert_eq!(std::fs::read(ds.join("dataset.json")).unwrap(), before);

    // Each bad command line fails with a message that says what is wrong.
    let x = tmp.path().join("x");
    for (line, expected) in [
        (
            format!("scenes render {d} --scene train_000 --view 999999 --out /tmp/never.png"),
            "--view 999999 is out of range",
        ),
        (
            format!("scenes map {d} --scene nope --out /tmp/never.png"),
            "unknown scene `nope`",
        ),
        (
            format!("scenes generate --out {} --resolution 7", x.display()),
            "resolution must be even",
        ),
        (
            format!("scenes baseline {d} --split nowhere"),
            "unknown split `nowhere`",
        ),
    ] {
        let args: Vec<&str> = line.split_whitespace().collect();
        let err = fails(&args);
        assert!(err.contains(expected), "{line}: {err}");
    }
    let err = fails(&["scenes", "info", tmp.path().to_str().unwrap()]);
    assert!(err.contains("neither dataset.json nor scene.json"), "{err}");

    // A damaged scene file names the file and the field.
    let scene_json = ds.join("scenes/train_000/scene.json");
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&scene_json).unwrap()).unwrap();
    v["views"][0]["transitions"]["forward"] = 1_000_000.into();
    std::fs::write(&scene_json, serde_json::to_vec(&v).unwrap()).unwrap();
    let err = fails(&[
        "scenes",
        "render",
        d,
        "--scene",
        "train_000",
        "--view",
        "0",
        "--out",
        "/tmp/never.png",
    ]);
    assert!(
        err.contains("scene.json") && err.contains("views[0].transitions.forward"),
        "{err}"
    );
}

#[test]
fn import_avd_writes_a_loadable_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("Home_001_1");
    neonav_env::avd::write_fixture(&src).unwrap();
    let out = tmp.path().join("imported");
    let msg = ok(&[
        "scenes",
        "import-avd",
        src.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--resolution",
        "32",
    ]);
    assert!(msg.contains("imported 72 views"), "{msg}");
    let scene = neonav_env::io::load_scene(&out).unwrap();
    assert_eq!(scene.name(), "Home_001_1");
    assert_eq!(scene.observations.resolution.width, 32);
    let map = tmp.path().join("avd_map.png");
    ok(&[
        "scenes",
        "map",
        out.to_str().unwrap(),
        "--scene",
        "Home_001_1",
        "--out",
        map.to_str().unwrap(),
    ]);
    assert!(map.is_file());
    let err = fails(&[
        "scenes",
        "import-avd",
        tmp.path().join("nowhere").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("annotations.json"), "{err}");
}

/// From AVD folders to a dataset that runs: import two homes (one without images), assemble
/// them with a task list, then run the baselines on it. One test: each stage reads the
/// files the stage before wrote.
#[test]
fn imported_homes_assemble_into_a_dataset_that_baselines_run_on() {
    let tmp = tempfile::tempdir().unwrap();
    // Home_a with its images; Home_b from the metadata alone, with blank images of AVD's
    // size, on which the fixture's small boxes make no targets: its tasks come from a list.
    let with_images = tmp.path().join("full");
    let metadata_only = tmp.path().join("metadata");
    for src in [&with_images, &metadata_only] {
        neonav_env::avd::write_fixture(src).unwrap();
    }
    std::fs::remove_dir_all(metadata_only.join(neonav_env::avd::RGB_DIR)).unwrap();
    let scenes: Vec<String> = [("Home_a", &with_images), ("Home_b", &metadata_only)]
        .iter()
        .map(|(name, src)| {
            let out = tmp.path().join(name);
            let mut args = vec![
                "scenes",
                "import-avd",
                src.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--name",
                name,
                "--resolution",
                "8",
            ];
            if *name == "Home_b" {
                args.push("--placeholder-images");
            }
            let msg = ok(&args);
            assert!(
                msg.contains("at 6 positions") && msg.contains("300 mm"),
                "{msg}"
            );
            out.to_str().unwrap().to_string()
        })
        .collect();
    let list = tmp.path().join("tasks.txt");
    std::fs::write(
        &list,
        "Home_b 000110000000101 000110000006101\nHome_b 000110000000401 000110000002501\n",
    )
    .unwrap();
    let ds = tmp.path().join("dataset");
    let (train, test) = (
        format!("train={}", scenes[0]),
        format!("test={}", scenes[1]),
    );
    let task_list = format!("test={}", list.display());
    let d = ds.to_str().unwrap();
    let msg = ok(&[
        "scenes",
        "assemble",
        "--out",
        d,
        "--split",
        &train,
        "--split",
        &test,
        "--rule",
        "paper",
        "--task-list",
        &task_list,
        "--tasks",
        "20",
    ]);
    assert!(msg.contains("rule paper") && msg.contains("lists"), "{msg}");
    let out = ok(&["scenes", "baseline", d, "--policy", "oracle", "--json"]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        (v["episodes"].as_u64(), v["success"].as_f64()),
        (Some(2), Some(1.0))
    );
    let out = ok(&["scenes", "baseline", d, "--split", "train", "--json"]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["episodes"].as_u64(), Some(20));

    let err = fails(&["scenes", "assemble", "--out", d, "--split", "train"]);
    assert!(err.contains("NAME=VALUE"), "{err}");
    let err = fails(&[
        "scenes", "assemble", "--out", d, "--split", &train, "--rule", "nearby",
    ]);
    assert!(err.contains("nearby"), "{err}");
    // The paper's rule needs AVD camera centres; procedural homes have none.
    let bench = tmp.path().join("bench");
    ok(&[
        "scenes",
        "generate",
        "--out",
        bench.to_str().unwrap(),
        "--preset",
        "tiny",
        "--train",
        "1",
        "--test",
        "1",
        "--tasks",
        "5",
    ]);
    let procedural = format!("test={}", bench.join("scenes/test_000").display());
    let err = fails(&[
        "scenes",
        "assemble",
        "--out",
        d,
        "--force",
        "--split",
        &procedural,
        "--rule",
        "paper",
    ]);
    assert!(err.contains("camera centres"), "{err}");
}
