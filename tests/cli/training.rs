//! Training in one process: train, evaluate, navigate and resume; seeds; the evaluations'
//! collision curves.

use super::*;

/// One run followed the way a user meets it: train, evaluate, navigate, resume, damage.
/// It is long on purpose: each step reads what the steps before wrote (the dataset, the
/// run, its checkpoints), and split up every part would train its own run again.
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

/// The picture from a real evaluation and from a hand-made summary whose averages are
/// known, then every bad input; one test, so that the evaluation runs once.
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
