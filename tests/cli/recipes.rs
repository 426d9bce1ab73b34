//! Recipes: a file with flags on top, what a checkpoint keeps, and the shipped recipe
//! through the learner and workers.

use super::*;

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

/// A recipe's whole life: trained, exported, fine-tuned by a learner fed by workers. One
/// test, since each stage starts from the checkpoint the stage before wrote.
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
    let (handed, meta) = cluster_recipe_and_newest_meta(&dir.path().join("cluster"));
    assert_eq!(handed["stop_weight"], 2.0, "{handed}");
    assert_eq!(handed["optim"]["learning_rate"], 1e-3, "{handed}");
    assert_eq!(handed["rollout"]["segments"], 8, "{handed}");
    assert_eq!(handed["preset"], "tiny-pooled", "{handed}");
    assert_eq!(meta["network"]["fusion"], "compare");
    assert_eq!(meta["network"]["modality"], "rgb-d");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
}

/// The recurrent recipe through the distributed path: workers act with the learner's
/// snapshots, carrying each stream's state from segment to segment, and the learner accepts
/// their shards only when every stored state has the network's width; then the evaluator
/// scores the result, carrying the state through each episode.
#[test]
fn the_recurrent_recipe_trains_through_the_learner_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path());
    let data = dir.path().to_str().unwrap();
    let cluster = dir.path().join("cluster");
    let recipe = concat!(env!("CARGO_MANIFEST_DIR"), "/../../recipes/memory.json");
    let out = ok(&[
        "cluster",
        "local",
        "--data",
        data,
        "--run",
        cluster.to_str().unwrap(),
        "--workers",
        "1",
        "--steps",
        "3",
        "--eval-tasks",
        "4",
        "--recipe",
        recipe,
        "--preset",
        "tiny-pooled",
        "--segments",
        "2",
        "--segment-len",
        "4",
        "--sampled-states",
        "2",
    ]);
    assert!(out.contains("overall"), "{out}");
    assert!(out.contains("policy lag"), "{out}");
    let (handed, meta) = cluster_recipe_and_newest_meta(&cluster);
    assert_eq!(handed["memory"], "gru", "{handed}");
    assert_eq!(handed["rollout"]["continue_episodes"], true, "{handed}");
    assert_eq!(meta["network"]["memory"], "gru", "{meta}");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
    // Memory cannot train on independent states: refused before anything starts.
    let err = fails(&[
        "train",
        "--data",
        data,
        "--out",
        dir.path().join("x").to_str().unwrap(),
        "--recipe",
        recipe,
        "--preset",
        "tiny-pooled",
        "--expert-states",
    ]);
    assert!(err.contains("expert_states"), "{err}");
}

/// The recipe `cluster local` handed its processes in `run`, and the `meta.json` of the
/// learner's newest checkpoint there.
fn cluster_recipe_and_newest_meta(run: &Path) -> (serde_json::Value, serde_json::Value) {
    let read = |path: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    };
    let newest = std::fs::read_dir(run.join("learner/checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("meta.json").is_file())
        .max()
        .expect("a checkpoint");
    (
        read(&run.join("recipe.json")),
        read(&newest.join("meta.json")),
    )
}
