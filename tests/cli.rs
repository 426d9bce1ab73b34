//! End-to-end tests of the `neonav` binary: each starts the real program as a user would.

use std::path::Path;
use std::process::{Command, Output};

fn neonav(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_neonav"))
        .args(args)
        .env("NEONAV_LOG", "warn")
        .output()
        .expect("the neonav binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = neonav(args);
    assert!(
        out.status.success(),
        "neonav {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn as_refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn fails(args: &[&str]) -> String {
    let out = neonav(args);
    assert!(!out.status.success(), "neonav {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `neonav train` of the tiny preset on `data` into `out` for `steps` updates, then `extra`.
fn tiny_train<'a>(data: &'a str, out: &'a str, steps: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "train", "--data", data, "--out", out, "--preset", "tiny", "--steps", steps,
    ];
    args.extend_from_slice(extra);
    args
}

fn tiny(dir: &Path) {
    let d = dir.to_str().unwrap();
    ok(&[
        "scenes", "generate", "--out", d, "--preset", "tiny", "--train", "2", "--test", "1",
        "--tasks", "40",
    ]);
}

fn png_size(path: &Path) -> (u32, u32) {
    let img = image::open(path).expect("a readable PNG");
    (img.width(), img.height())
}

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

#[test]
fn a_recipe_file_with_flags_on_top_is_what_the_checkpoint_keeps() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let recipe = tmp.path().join("recipe.json");
    std::fs::write(
        &recipe,
        r#"{"preset": "tiny", "loss": "paper", "rollout": {"segments": 2, "segment_len": 2}}"#,
    )
    .unwrap();
    let run = tmp.path().join("run");
    let (d, r, f) = (
        ds.to_str().unwrap(),
        run.to_str().unwrap(),
        recipe.to_str().unwrap(),
    );
    ok(&[
        "train",
        "--data",
        d,
        "--out",
        r,
        "--recipe",
        f,
        "--loss",
        "balanced",
        "--steps",
        "1",
        "--eval-every",
        "0",
        "--checkpoint-every",
        "1",
    ]);
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("checkpoints/step-0000000001/meta.json")).unwrap(),
    )
    .unwrap();
    let kept = &meta["extra"]["recipe"];
    assert_eq!(kept["preset"], "tiny", "{meta}");
    assert_eq!(kept["loss"], "balanced", "{meta}");
    assert_eq!(kept["rollout"]["segments"], 2, "{meta}");
    assert_eq!(meta["loss"]["stop_weight"], 10.0, "{meta}");

    std::fs::write(&recipe, r#"{"preset": "tiny", "segmnets": 2}"#).unwrap();
    let err = fails(&[
        "train", "--data", d, "--out", r, "--recipe", f, "--steps", "1",
    ]);
    assert!(
        err.contains("recipe.json") && err.contains("segmnets"),
        "{err}"
    );
    let err = fails(&["train", "--data", d, "--out", r, "--preset", "huge"]);
    assert!(err.contains("huge") && err.contains("tiny-pooled"), "{err}");
}

#[test]
fn recipe_prints_what_a_file_and_flags_resolve_to_and_check_args_parses_without_running() {
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../../recipes/transfer.json");
    let out = ok(&["recipe", "--recipe", shipped, "--lr", "3e-4"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["preset"], "pooled");
    assert_eq!(v["optim"]["learning_rate"], 3e-4);
    assert_eq!(v["rollout"]["segments"], 256);
    let err = fails(&["recipe", "--segments", "0"]);
    assert!(err.contains("segments"), "{err}");

    let out = ok(&[
        "check-args",
        "--",
        "worker",
        "--learner=http://learner:50051",
        "--data=/data",
        "--id=w",
    ]);
    assert!(out.starts_with("ok: neonav worker"), "{out}");
    let err = fails(&[
        "check-args",
        "--",
        "worker",
        "--learner=x",
        "--data=/d",
        "--id=w",
        "--nope",
    ]);
    assert!(err.contains("--nope"), "{err}");
}

#[test]
fn a_service_that_never_answers_is_an_error_within_the_deadline_not_a_hang() {
    // Accepts connections and reads, but never says a word: a frozen host.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", silent.local_addr().unwrap());
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in silent.incoming().flatten() {
            let mut reader = stream.try_clone().unwrap();
            std::thread::spawn(move || {
                let mut sink = [0u8; 4096];
                while std::io::Read::read(&mut reader, &mut sink).unwrap_or(0) > 0 {}
            });
            held.push(stream);
        }
    });
    for args in [
        vec!["status", "--learner", url.as_str()],
        vec!["checkpoint", "list", "--learner", url.as_str()],
        vec!["eval", "list", "--evaluator", url.as_str()],
    ] {
        let started = std::time::Instant::now();
        let err = fails(&args);
        let took = started.elapsed();
        assert!(err.contains("no answer within"), "{args:?}: {err}");
        assert!(
            took < std::time::Duration::from_secs(30),
            "{args:?} took {took:?}"
        );
    }
}

#[test]
fn bench_render_prints_its_figures_as_json() {
    let out = ok(&[
        "bench",
        "render",
        "--resolution",
        "16",
        "--seconds",
        "0.2",
        "--json",
    ]);
    let last = out.lines().last().expect("a JSON line");
    let v: serde_json::Value = serde_json::from_str(last).unwrap();
    assert!(v["views_per_s_per_core"].as_f64().unwrap() > 0.0);
    let (views, pixels) = (
        v["views_per_s_per_core"].as_f64().unwrap(),
        v["pixels_per_s_per_core"].as_f64().unwrap(),
    );
    assert!(
        (pixels - views * 256.0).abs() <= 256.0,
        "{pixels} pixels/s for {views} views/s of 16×16"
    );
}

#[test]
fn train_eval_navigate_and_resume_on_the_tiny_preset() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let d = ds.to_str().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let train = |steps: &str, extra: &[&str]| {
        let short_segments = [
            "--checkpoint-every",
            "2",
            "--eval-every",
            "2",
            "--eval-tasks",
            "4",
            "--segments",
            "2",
            "--segment-len",
            "4",
        ];
        tiny_train(d, r, steps, &[&short_segments[..], extra].concat())
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>()
    };
    let first = train("2", &["--max-grad-norm", "none"]);
    let out = ok(&as_refs(&first));
    assert!(out.contains("trained 2 updates"), "{out}");
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
    assert_eq!(last["step"], 2);
    assert!(last["eval"]["success"].as_f64().is_some());
    assert!(last["loss"]["action"].as_f64().unwrap() > 0.0);
    assert!(
        png_size(&run.join("curves.png")).0 >= 800,
        "curves.png is drawn"
    );

    // An existing run is not overwritten; --resume continues its step counter.
    let err = fails(&as_refs(&first));
    assert!(err.contains("--resume"), "{err}");
    let out = ok(&as_refs(&train("3", &["--resume"])));
    assert!(out.contains("trained 3 updates"), "{out}");
    // The resumed run keeps its own optimiser settings: no gradient clip.
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("checkpoints/step-0000000003/meta.json")).unwrap(),
    )
    .unwrap();
    assert!(meta["optim"]["max_grad_norm"].is_null(), "{meta}");

    let eval: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--checkpoint",
        r,
        "--data",
        d,
        "--tasks",
        "6",
        "--json",
        "--csv",
        tmp.path().join("e.csv").to_str().unwrap(),
    ]))
    .unwrap();
    assert_eq!(eval["episodes"], 6);
    assert!((0.0..=1.0).contains(&eval["spl"].as_f64().unwrap()));
    assert!(eval["per_scene"]["test_000"]["episodes"].as_u64().is_some());
    let csv = std::fs::read_to_string(tmp.path().join("e.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "{csv}");
    assert!(csv.starts_with("scene,task,success,spl"));
    // At threshold 0 the agent stops at its first step: one action per episode.
    let eager: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--checkpoint",
        r,
        "--data",
        d,
        "--tasks",
        "6",
        "--stop-threshold",
        "0",
        "--json",
        "--csv",
        tmp.path().join("eager.csv").to_str().unwrap(),
    ]))
    .unwrap();
    assert_eq!(eager["stop_threshold"], 0.0);
    let eager_csv = std::fs::read_to_string(tmp.path().join("eager.csv")).unwrap();
    assert!(
        eager_csv
            .lines()
            .skip(1)
            .all(|l| l.split(',').nth(5) == Some("1")),
        "{eager_csv}"
    );
    let err = fails(&[
        "eval",
        "--checkpoint",
        r,
        "--data",
        d,
        "--stop-threshold",
        "1.5",
    ]);
    assert!(err.contains("stop_threshold"), "{err}");
    let err = fails(&as_refs(&train("4", &["--resume", "--stop-weight", "0"])));
    assert!(err.contains("stop_weight"), "{err}");
    let err = fails(&as_refs(&train("4", &["--resume", "--max-grad-norm", "0"])));
    assert!(
        err.contains("--max-grad-norm") && err.contains("none"),
        "{err}"
    );
    let random: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--variant",
        "random",
        "--data",
        d,
        "--tasks",
        "6",
        "--json",
    ]))
    .unwrap();
    assert_eq!(random["policy"], "random");

    let tasks: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ds.join("tasks/test.json")).unwrap()).unwrap();
    let task = &tasks["tasks"][0];
    let picture = tmp.path().join("nav.png");
    let id = task["id"].to_string();
    ok(&[
        "navigate",
        "--checkpoint",
        r,
        "--data",
        d,
        "--scene",
        task["scene"].as_str().unwrap(),
        "--task",
        &id,
        "--out",
        picture.to_str().unwrap(),
        "--stop-threshold",
        "0.9",
    ]);
    assert!(png_size(&picture).0 > 100);

    let diag: serde_json::Value = serde_json::from_str(&ok(&[
        "diagnose",
        "--checkpoint",
        r,
        "--data",
        d,
        "--stride",
        "5",
        "--json",
    ]))
    .unwrap();
    assert!(diag["views"].as_u64().unwrap() > 0);
    assert!(
        diag["pairs_inside"].as_u64().unwrap() > 0,
        "target views lie in their own success region"
    );
    assert!((0.0..=1.0).contains(&diag["stop_probability_inside"].as_f64().unwrap()));
    let rollouts = &diag["rollouts"];
    assert!(rollouts["episodes"].as_u64().unwrap() > 0, "{diag}");
    assert!(
        rollouts["steps_inside"].as_u64().unwrap() + rollouts["steps_outside"].as_u64().unwrap()
            == rollouts["episodes"].as_u64().unwrap() * 100,
        "{diag}"
    );

    // A centring run records the switch; resuming it must name it; its checkpoint evaluates.
    let centred = tmp.path().join("centred");
    let c = centred.to_str().unwrap();
    let centred_train = |steps: &str, extra: &[&str]| {
        let one_segment = ["--eval-every", "0", "--segments", "1", "--segment-len", "2"];
        ok(&tiny_train(
            d,
            c,
            steps,
            &[&one_segment[..], extra].concat(),
        ))
    };
    centred_train("1", &["--center-input"]);
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(centred.join("checkpoints/step-0000000001/meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["network"]["center_input"], true, "{meta}");
    let err = fails(&tiny_train(d, c, "2", &["--resume"]));
    assert!(err.contains("--center-input"), "{err}");
    centred_train("2", &["--resume", "--center-input"]);
    let eval: serde_json::Value = serde_json::from_str(&ok(&[
        "eval",
        "--checkpoint",
        c,
        "--data",
        d,
        "--tasks",
        "3",
        "--json",
    ]))
    .unwrap();
    assert_eq!(eval["episodes"], 3);

    // A damaged checkpoint is refused with the file named.
    let ckpt = run.join("checkpoints/step-0000000003/weights.safetensors");
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&[
        "eval",
        "--checkpoint",
        run.join("checkpoints/step-0000000003").to_str().unwrap(),
        "--data",
        d,
        "--tasks",
        "2",
    ]);
    assert!(err.contains("weights.safetensors"), "{err}");
}

/// Each tensor's bytes in a safetensors file, by name. The file's own bytes are no test of
/// equal weights: the header's metadata map is written in no fixed order.
fn tensors_by_name(path: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    safetensors::SafeTensors::deserialize(&bytes)
        .unwrap()
        .tensors()
        .into_iter()
        .map(|(name, tensor)| (name, tensor.data().to_vec()))
        .collect()
}

#[test]
fn the_same_seed_trains_the_same_run_and_another_seed_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let weights_after_two_updates = |name: &str, seed: &str| {
        let run = tmp.path().join(name);
        ok(&tiny_train(
            ds.to_str().unwrap(),
            run.to_str().unwrap(),
            "2",
            &[
                "--checkpoint-every",
                "2",
                "--eval-every",
                "0",
                "--segments",
                "2",
                "--segment-len",
                "3",
                "--seed",
                seed,
            ],
        ));
        tensors_by_name(&run.join("checkpoints/step-0000000002/weights.safetensors"))
    };
    let first = weights_after_two_updates("first", "5");
    assert_eq!(first, weights_after_two_updates("again", "5"));
    assert_ne!(first, weights_after_two_updates("other", "6"));
}

#[test]
fn model_benchmarks_print_their_figures() {
    let out = ok(&[
        "bench", "train", "--preset", "tiny", "--batch", "6", "--iters", "1", "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(v["train_samples_per_s"].as_f64().unwrap() > 0.0);
    let out = ok(&["bench", "act", "--preset", "tiny", "--iters", "3", "--json"]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(v["decision_ms"].as_f64().unwrap() > 0.0);
    assert!(v["decision_cached_ms"].as_f64().unwrap() > 0.0);
}

/// The transfer recipe's flags on the tiny preset.
const TINY_RECIPE: [&str; 13] = [
    "--preset",
    "tiny-pooled",
    "--variant",
    "no-vg",
    "--modality",
    "rgb-d",
    "--fusion",
    "compare",
    "--expert-states",
    "--segments",
    "8",
    "--segment-len",
    "1",
];

#[test]
fn the_recipe_trains_exports_and_fine_tunes_through_the_learner_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path());
    let data = dir.path().to_str().unwrap();
    let run = dir.path().join("run");
    let run = run.to_str().unwrap();
    let mut args = vec!["train", "--data", data, "--out", run, "--steps", "2"];
    args.extend(TINY_RECIPE);
    args.extend(["--eval-every", "0"]);
    ok(&args);
    let export = dir.path().join("export");
    let export = export.to_str().unwrap();
    ok(&["checkpoint", "export", "--checkpoint", run, "--out", export]);
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("export/meta.json")).unwrap())
            .unwrap();
    assert_eq!(meta["files"].as_object().unwrap().len(), 1, "{meta}");
    assert!(!dir.path().join("export/optimizer.bpk").exists());
    // A second export to the same place is refused; the first stays whole.
    let err = fails(&["checkpoint", "export", "--checkpoint", run, "--out", export]);
    assert!(err.contains("already exists"), "{err}");
    let table = ok(&[
        "eval",
        "--checkpoint",
        export,
        "--data",
        data,
        "--tasks",
        "4",
    ]);
    assert!(table.contains("overall"), "{table}");

    // Fine-tuning needs the same network: the paper's fusion is another one.
    let tuned = dir.path().join("tuned");
    let tuned = tuned.to_str().unwrap();
    let mut args = vec!["train", "--data", data, "--out", tuned, "--steps", "1"];
    args.extend(TINY_RECIPE);
    args.extend(["--eval-every", "0", "--init-from", export]);
    let mismatched: Vec<&str> = args
        .iter()
        .map(|a| if *a == "compare" { "concat" } else { a })
        .collect();
    let err = fails(&mismatched);
    assert!(err.contains("fusion"), "{err}");
    assert!(fails(&[&args[..], &["--resume"]].concat()).contains("--resume"));

    // The learner starts from the export and one worker sends it sampled states.
    let cluster = dir.path().join("cluster");
    let cluster = cluster.to_str().unwrap();
    let mut args = vec![
        "cluster",
        "local",
        "--data",
        data,
        "--run",
        cluster,
        "--workers",
        "1",
        "--steps",
        "3",
        "--eval-tasks",
        "4",
        "--init-from",
        export,
    ];
    args.extend(TINY_RECIPE);
    let out = ok(&args);
    assert!(out.contains("overall"), "{out}");
    // Without --recipe, cluster local starts from the shipped model's recipe, the flags on
    // top, and hands every process that one file.
    let handed: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("cluster/recipe.json")).unwrap())
            .unwrap();
    assert_eq!(handed["stop_weight"], 2.0, "{handed}");
    assert_eq!(handed["optim"]["learning_rate"], 1e-3, "{handed}");
    assert_eq!(handed["rollout"]["segments"], 8, "{handed}");
    assert_eq!(handed["preset"], "tiny-pooled", "{handed}");
    let checkpoints = dir.path().join("cluster/learner/checkpoints");
    let newest = std::fs::read_dir(&checkpoints)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("meta.json").is_file())
        .max()
        .expect("a checkpoint");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(newest.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["network"]["fusion"], "compare");
    assert_eq!(meta["network"]["modality"], "rgb-d");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
}

#[test]
fn collision_curves_draw_evaluations_and_refuse_bad_summaries() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("bench");
    tiny(&ds);
    let random = tmp.path().join("random.json");
    let summary = ok(&[
        "eval",
        "--variant",
        "random",
        "--data",
        ds.to_str().unwrap(),
        "--tasks",
        "20",
        "--json",
    ]);
    std::fs::write(&random, &summary).unwrap();
    // A hand-made curve whose span averages are known: always colliding over steps 1–10,
    // never over 11–50, every other episode over 51–100, where only 10 episodes still run
    // (too few at the default --min-running 30: left out, unless the floor is lowered).
    let rates: Vec<f64> = (0..100)
        .map(|t| match t {
            0..10 => 1.0,
            10..50 => 0.0,
            _ => 0.5,
        })
        .collect();
    let known = tmp.path().join("known.json");
    let running: Vec<u32> = (0..100).map(|t| if t < 50 { 100 } else { 10 }).collect();
    std::fs::write(
        &known,
        serde_json::json!({ "collision_rate_per_step": rates, "running_per_step": running })
            .to_string(),
    )
    .unwrap();
    let png = tmp.path().join("collisions.png");
    let table = ok(&[
        "collision-curves",
        "--out",
        png.to_str().unwrap(),
        &format!("random={}", random.display()),
        &format!("known={}", known.display()),
    ]);
    assert!(table.contains("| known | 1.000 | 0.000 | – |"), "{table}");
    let lowered = ok(&[
        "collision-curves",
        "--min-running",
        "5",
        "--out",
        png.to_str().unwrap(),
        &format!("known={}", known.display()),
    ]);
    assert!(
        lowered.contains("| known | 1.000 | 0.000 | 0.500 |"),
        "{lowered}"
    );
    assert!(table.contains("| random | "), "{table}");
    assert!(png_size(&png).0 >= 800, "the picture is drawn");

    // Bad input names what is wrong and writes no picture.
    let none = tmp.path().join("none.png");
    let no_label = fails(&[
        "collision-curves",
        "--out",
        none.to_str().unwrap(),
        random.to_str().unwrap(),
    ]);
    assert!(no_label.contains("LABEL=SUMMARY"), "{no_label}");
    let not_summary = tmp.path().join("other.json");
    for (summary, expected) in [
        ("{\"success\": 0.5}", "no collision_rate_per_step"),
        (
            "{\"collision_rate_per_step\": [0.1, 0.2, 0.3, 1.5]}",
            "collision_rate_per_step[3]",
        ),
        (
            "{\"collision_rate_per_step\": [0.1, 0.2], \"running_per_step\": [5]}",
            "running_per_step has 1 steps",
        ),
    ] {
        std::fs::write(&not_summary, summary).unwrap();
        let err = fails(&[
            "collision-curves",
            "--out",
            none.to_str().unwrap(),
            &format!("x={}", not_summary.display()),
        ]);
        assert!(err.contains(expected), "{summary}: {err}");
    }
    assert!(!none.exists(), "no picture from bad input");
}
