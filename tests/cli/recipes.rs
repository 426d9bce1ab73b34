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
    // `--backbone none` drops a file's learned encoder; the TD-A3C baseline's recipe
    // trains its moves by the reward alone.
    let memory = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../recipes/memory-encoder-service.json"
    );
    let v: serde_json::Value = serde_json::from_str(&ok(&["recipe", "--recipe", memory])).unwrap();
    assert_eq!(v["backbone"]["weights"], "models/encoder", "{v}");
    let v: serde_json::Value =
        serde_json::from_str(&ok(&["recipe", "--recipe", memory, "--backbone", "none"])).unwrap();
    assert!(v["backbone"].is_null(), "{v}");
    assert_eq!(v["memory"], "gru", "{v}");
    let td_a3c = concat!(env!("CARGO_MANIFEST_DIR"), "/../../recipes/td-a3c.json");
    let v: serde_json::Value = serde_json::from_str(&ok(&["recipe", "--recipe", td_a3c])).unwrap();
    assert_eq!(v["actor_critic"]["imitation"], 0.0, "{v}");
    assert_eq!(v["rollout"]["expert_mix"], 0.0, "{v}");
    assert_eq!(v["variant"], "td-a3c-il", "{v}");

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

/// The shipped model's recipe, under the tiny flags where `cluster local`'s own (the main
/// job's, with the shipped encoder of 64×64 images) cannot run.
const TRANSFER_RECIPE_FILE: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../recipes/transfer.json");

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

    // The main job's recipe names the shipped encoder by a path relative to the
    // repository: from anywhere else cluster local refuses it before starting anything.
    let elsewhere = dir.path().join("nothing-started");
    let refused = Command::new(env!("CARGO_BIN_EXE_neonav"))
        .current_dir(dir.path())
        .args(["cluster", "local", "--data", data, "--run"])
        .arg(&elsewhere)
        .env("NEONAV_LOG", "warn")
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("models/encoder") && err.contains("repository root"),
        "{err}"
    );
    assert!(!elsewhere.exists(), "nothing was started");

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
        "--recipe",
        TRANSFER_RECIPE_FILE,
    ];
    args.extend(TINY_RECIPE);
    let out = ok(&args);
    assert!(out.contains("overall"), "{out}");
    // cluster local starts from the recipe file, the flags on top, and hands every process
    // that one file.
    let (handed, meta) = cluster_recipe_and_newest_meta(&dir.path().join("cluster"));
    assert_eq!(handed["stop_weight"], 2.0, "{handed}");
    assert_eq!(handed["optim"]["learning_rate"], 1e-3, "{handed}");
    assert_eq!(handed["rollout"]["segments"], 8, "{handed}");
    assert_eq!(handed["preset"], "tiny-pooled", "{handed}");
    assert_eq!(meta["network"]["fusion"], "compare");
    assert_eq!(meta["network"]["modality"], "rgb-d");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
    // The recipe's stop threshold: recorded by the learner, and the final evaluation's.
    assert!(
        (meta["stop_threshold"].as_f64().unwrap() - 0.85).abs() < 1e-6,
        "{meta}"
    );
    assert!(out.contains("stop threshold 0.85"), "{out}");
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
    let out = tiny_cluster_of_segments(data, &cluster, recipe, &[]);
    assert!(out.contains("policy lag"), "{out}");
    let (handed, meta) = cluster_recipe_and_newest_meta(&cluster);
    assert_eq!(handed["memory"], "gru", "{handed}");
    assert_eq!(handed["rollout"]["continue_episodes"], true, "{handed}");
    assert_eq!(meta["network"]["memory"], "gru", "{meta}");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
    // Memory cannot train on independent states: refused before anything starts.
    let err = tiny_train_refused(data, &dir.path().join("x"), recipe, &["--expert-states"]);
    assert!(err.contains("expert_states"), "{err}");

    // With burn-in the learner trains from the shards' carried states as well.
    let mut with_burn_in: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(recipe).unwrap()).unwrap();
    with_burn_in["rollout"]["burn_in"] = 2.into();
    let burn_in_recipe = dir.path().join("burn-in.json");
    std::fs::write(&burn_in_recipe, with_burn_in.to_string()).unwrap();
    let cluster = dir.path().join("burn-in-cluster");
    tiny_cluster_of_segments(data, &cluster, burn_in_recipe.to_str().unwrap(), &[]);
    let (handed, meta) = cluster_recipe_and_newest_meta(&cluster);
    assert_eq!(handed["rollout"]["burn_in"], 2, "{handed}");
    assert!(meta["step"].as_u64().unwrap() >= 3, "{meta}");
}

/// `cluster local` of `recipe` on the tiny pooled preset for 3 updates of 2 rollout segments
/// of 4 steps and 2 sampled states, with one worker, then `extra`; what it printed, which
/// ends with the evaluation of its last checkpoint.
fn tiny_cluster_of_segments(data: &str, run: &Path, recipe: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "cluster",
        "local",
        "--data",
        data,
        "--run",
        run.to_str().unwrap(),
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
    ];
    args.extend_from_slice(extra);
    let out = ok(&args);
    assert!(out.contains("overall"), "{out}");
    out
}

/// What `train` of `recipe` on the tiny pooled preset, then `extra`, says when it refuses.
fn tiny_train_refused(data: &str, out: &Path, recipe: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--data",
        data,
        "--out",
        out.to_str().unwrap(),
        "--recipe",
        recipe,
        "--preset",
        "tiny-pooled",
    ];
    args.extend_from_slice(extra);
    fails(&args)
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

/// The actor-critic recipe fine-tunes through the service: workers record each executed
/// move's behaviour probability, the learner trains the term over the shards' segments and
/// its checkpoints gain a value head.
#[test]
fn the_actor_critic_recipe_trains_through_the_learner_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path());
    let data = dir.path().to_str().unwrap();
    let cluster = dir.path().join("cluster");
    let recipe = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../recipes/actor-critic.json"
    );
    tiny_cluster_of_segments(
        data,
        &cluster,
        recipe,
        &["--checkpoint-every", "1", "--keep-checkpoints", "10"],
    );
    let (handed, meta) = cluster_recipe_and_newest_meta(&cluster);
    assert_eq!(handed["actor_critic"]["discount"], 0.99, "{handed}");
    assert_eq!(meta["network"]["value_head"], true, "{meta}");
    let kept = std::fs::read_dir(cluster.join("learner/checkpoints"))
        .unwrap()
        .count();
    assert!(kept >= 3, "a checkpoint every update, all kept: {kept}");
    // The term needs a target checker: refused before anything starts, naming it.
    let err = tiny_train_refused(data, &dir.path().join("x"), recipe, &["--variant", "no-tc"]);
    assert!(err.contains("actor_critic"), "{err}");
}

/// The processes a process started, by /proc (Linux).
fn children_of(pid: u32) -> Vec<u32> {
    let mut children = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let list = std::fs::read_to_string(task.unwrap().path().join("children")).unwrap();
        children.extend(list.split_whitespace().map(|p| p.parse::<u32>().unwrap()));
    }
    children
}

/// Whether a process is still running (a zombie waiting for its reaper is not).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|stat| {
            let state = stat.rsplit(')').next().unwrap_or("").trim_start();
            !state.starts_with('Z') && !state.starts_with('X')
        })
        .unwrap_or(false)
}

/// `cluster local` on the tiny preset for a million updates (it runs until stopped), its
/// output piped and its log dropped.
fn endless_tiny_cluster(dir: &std::path::Path) -> std::process::Child {
    tiny_cluster_command(dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// `cluster local` of the tiny benchmark in `dir` (generated here) for far more updates
/// than a test waits for: it runs until it is stopped.
fn tiny_cluster_command(dir: &std::path::Path) -> std::process::Command {
    tiny(dir);
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_neonav"));
    command
        .args([
            "cluster",
            "local",
            "--data",
            dir.to_str().unwrap(),
            "--run",
            dir.join("cluster").to_str().unwrap(),
            "--workers",
            "1",
            "--steps",
            "1000000",
            "--recipe",
            TRANSFER_RECIPE_FILE,
            "--preset",
            "tiny-pooled",
        ])
        .env("NEONAV_LOG", "warn");
    command
}

/// The learner among the processes `cluster local` started.
fn learner_of(cluster: &std::process::Child) -> u32 {
    children_of(cluster.id())
        .into_iter()
        .find(|&pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| c.split(|&b| b == 0).nth(1) == Some(b"learner".as_slice()))
                .unwrap_or(false)
        })
        .expect("a learner among the cluster's processes")
}

/// `kill SIGNAL pid`, which must be delivered.
fn signal(pid: u32, name: &str) {
    let sent = std::process::Command::new("kill")
        .args([name, &pid.to_string()])
        .status()
        .unwrap();
    assert!(sent.success(), "kill {name} {pid}");
}

/// Reads the cluster's output up to the worker's line, printed once the learner, the
/// evaluator and the worker run; the rest of the output, to keep open while the cluster
/// runs (it would fail on a closed pipe at its next line).
fn wait_until_every_service_runs(
    cluster: &mut std::process::Child,
) -> std::io::Lines<std::io::BufReader<std::process::ChildStdout>> {
    use std::io::BufRead;
    let stdout = cluster.stdout.take().unwrap();
    let mut lines = std::io::BufReader::new(stdout).lines();
    for line in lines.by_ref() {
        if line.unwrap().starts_with("worker-1") {
            break;
        }
    }
    lines
}

/// Running processes whose command line names `dir`: whatever a cluster there started,
/// found even after its parent is gone (orphans are no one's children any more).
fn processes_naming(dir: &std::path::Path) -> Vec<u32> {
    let needle = dir.to_str().unwrap().as_bytes();
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        if cmdline.windows(needle.len()).any(|w| w == needle) && running(pid) {
            found.push(pid);
        }
    }
    found
}

/// SIGTERM to the cluster, its exit (an error: a stopped run is not a finished one), and
/// then nothing it started may still run.
fn stop_cluster_and_find_none_left(mut cluster: std::process::Child, dir: &std::path::Path) {
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &cluster.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = cluster.wait().unwrap();
    assert!(!status.success(), "a stopped run is not a finished one");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut left = processes_naming(dir);
    while !left.is_empty() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(50));
        left = processes_naming(dir);
    }
    for &c in &left {
        let _ = std::process::Command::new("kill")
            .args(["-KILL", &c.to_string()])
            .status();
    }
    assert!(
        left.is_empty(),
        "still running after the cluster's exit: {left:?}"
    );
}

#[test]
fn sigterm_to_cluster_local_stops_every_process_it_started() {
    let dir = tempfile::tempdir().unwrap();
    let mut cluster = endless_tiny_cluster(dir.path());
    let _output = wait_until_every_service_runs(&mut cluster);
    let children = children_of(cluster.id());
    assert_eq!(
        children.len(),
        3,
        "learner, evaluator, worker: {children:?}"
    );
    stop_cluster_and_find_none_left(cluster, dir.path());
}

#[test]
fn a_learner_frozen_past_the_call_deadline_does_not_end_cluster_local() {
    let dir = tempfile::tempdir().unwrap();
    let mut cluster = endless_tiny_cluster(dir.path());
    let _output = wait_until_every_service_runs(&mut cluster);
    let learner = learner_of(&cluster);
    // Longer than a status call's deadline: the cluster must ask again, not give up.
    signal(learner, "-STOP");
    std::thread::sleep(neonav_proto::CALL_DEADLINE + std::time::Duration::from_secs(4));
    signal(learner, "-CONT");
    std::thread::sleep(std::time::Duration::from_secs(2));
    let exited = cluster.try_wait().unwrap();
    assert!(
        exited.is_none(),
        "cluster local gave the run up while its learner was frozen: {exited:?}"
    );
    stop_cluster_and_find_none_left(cluster, dir.path());
}

#[test]
fn a_learner_frozen_past_the_status_patience_ends_cluster_local_with_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    let stderr = dir.path().join("cluster.stderr");
    let mut cluster = tiny_cluster_command(dir.path())
        .args(["--status-patience", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::File::create(&stderr).unwrap())
        .spawn()
        .unwrap();
    let _output = wait_until_every_service_runs(&mut cluster);
    let learner = learner_of(&cluster);
    signal(learner, "-STOP");
    // The first unanswered call takes its deadline, the patience runs out after it, and
    // the frozen learner gets the stop grace before it is killed.
    let deadline = std::time::Instant::now()
        + neonav_proto::CALL_DEADLINE
        + std::time::Duration::from_secs(60);
    let exited = loop {
        if let Some(status) = cluster.try_wait().unwrap() {
            break Some(status);
        }
        if std::time::Instant::now() >= deadline {
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    // A learner still frozen would outlive the test otherwise.
    let _ = std::process::Command::new("kill")
        .args(["-CONT", &learner.to_string()])
        .stderr(std::process::Stdio::null())
        .status();
    let Some(status) = exited else {
        stop_cluster_and_find_none_left(cluster, dir.path());
        panic!("cluster local went on past its status patience with a frozen learner");
    };
    assert!(!status.success(), "a run given up is not a finished one");
    let said = std::fs::read_to_string(&stderr).unwrap();
    assert!(
        said.contains("has not answered its status") && said.contains("learner.log"),
        "the reason, naming the learner's log: {said}"
    );
    let left = processes_naming(dir.path());
    assert!(
        left.is_empty(),
        "still running after the cluster gave up: {left:?}"
    );
}

#[test]
fn sigterm_while_cluster_local_starts_its_services_still_stops_each_one() {
    let dir = tempfile::tempdir().unwrap();
    let cluster = endless_tiny_cluster(dir.path());
    // The learner is started first and the others only once it listens, so the signal
    // lands while the cluster is still starting what it runs.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while children_of(cluster.id()).is_empty() {
        assert!(std::time::Instant::now() < deadline, "no learner started");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    stop_cluster_and_find_none_left(cluster, dir.path());
}

/// Whether every episode of an evaluation's CSV took exactly one action (the agent stopped
/// at its first step, as a stop threshold of 0 makes it).
fn every_episode_stops_at_once(csv: &Path) -> bool {
    let text = std::fs::read_to_string(csv).unwrap();
    text.lines()
        .skip(1)
        .all(|l| l.split(',').nth(5) == Some("1"))
}

/// `eval` of `checkpoint` on 6 tasks, with `extra` flags: its JSON and whether every
/// episode stopped at its first step.
fn eval_stops(
    data: &str,
    checkpoint: &Path,
    csv: &Path,
    extra: &[&str],
) -> (serde_json::Value, bool) {
    let mut args = vec![
        "eval",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--data",
        data,
        "--tasks",
        "6",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let json = serde_json::from_str(&ok(&args)).unwrap();
    (json, every_episode_stops_at_once(csv))
}

/// `checkpoint export` of `checkpoint` into `out`, with `extra` flags.
fn export_args(checkpoint: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        "checkpoint".to_string(),
        "export".into(),
        "--checkpoint".into(),
        checkpoint.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    args
}

/// A tiny benchmark in `dir/bench` and 2 updates of the recipe `recipe_text` on it, in
/// `dir/run`: the benchmark, the last checkpoint and its meta.json.
fn two_updates_of(
    dir: &Path,
    recipe_text: &str,
) -> (std::path::PathBuf, std::path::PathBuf, serde_json::Value) {
    let data = dir.join("bench");
    tiny(&data);
    let recipe = dir.join("recipe.json");
    std::fs::write(&recipe, recipe_text).unwrap();
    let run = dir.join("run");
    ok(&tiny_train(
        data.to_str().unwrap(),
        run.to_str().unwrap(),
        "2",
        &["--recipe", recipe.to_str().unwrap()],
    ));
    let checkpoint = run.join("checkpoints/step-0000000002");
    let meta =
        serde_json::from_slice(&std::fs::read(checkpoint.join("meta.json")).unwrap()).unwrap();
    (data, checkpoint, meta)
}

/// A recipe's stop threshold goes with the model: every checkpoint records it, `eval` acts
/// with it unless `--stop-threshold` says otherwise, and an export can record another.
#[test]
fn a_recipes_stop_threshold_is_recorded_in_its_checkpoints_and_eval_acts_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let (data, checkpoint, meta) = two_updates_of(
        dir.path(),
        r#"{"preset": "tiny", "variant": "no-vg", "stop_threshold": 0.0}"#,
    );
    let d = data.to_str().unwrap();
    assert_eq!(meta["stop_threshold"], 0.0, "{meta}");
    let csv = dir.path().join("e.csv");

    let (recorded, at_once) = eval_stops(d, &checkpoint, &csv, &[]);
    assert_eq!(recorded["stop_threshold"], 0.0, "{recorded}");
    assert!(
        at_once,
        "the recorded threshold 0 stops every episode at its first step"
    );
    let (flagged, at_once) = eval_stops(d, &checkpoint, &csv, &["--stop-threshold", "0.99"]);
    assert!((flagged["stop_threshold"].as_f64().unwrap() - 0.99).abs() < 1e-6);
    assert!(!at_once, "--stop-threshold 0.99 overrides the recorded 0");

    // `train`'s own evaluation after its last update acts with the recipe's threshold
    // too: at 0 every episode stops at once and none collides; at 0.99 the same network
    // walks and runs into walls.
    let last_eval = |run: &Path| -> serde_json::Value {
        let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
        let last: serde_json::Value =
            serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
        last["eval"].clone()
    };
    let stopping = last_eval(&dir.path().join("run"));
    assert_eq!(stopping["collisions"], 0.0, "{stopping}");
    let walking_dir = dir.path().join("walking");
    std::fs::create_dir(&walking_dir).unwrap();
    two_updates_of(
        &walking_dir,
        r#"{"preset": "tiny", "variant": "no-vg", "stop_threshold": 0.99}"#,
    );
    let walking = last_eval(&walking_dir.join("run"));
    assert!(walking["collisions"].as_f64().unwrap() > 0.0, "{walking}");

    // An export keeps the source's threshold, or records the one it is given.
    let export = |out: &Path, extra: &[&str]| export_args(&checkpoint, out, extra);
    let kept = dir.path().join("kept");
    ok(&as_refs(&export(&kept, &[])));
    assert!(
        eval_stops(d, &kept, &csv, &[]).1,
        "the export keeps threshold 0"
    );
    let patient = dir.path().join("patient");
    ok(&as_refs(&export(&patient, &["--stop-threshold", "0.99"])));
    let (exported, at_once) = eval_stops(d, &patient, &csv, &[]);
    assert!(
        (exported["stop_threshold"].as_f64().unwrap() - 0.99).abs() < 1e-6,
        "{exported}"
    );
    assert!(
        !at_once,
        "the export's recorded 0.99 is what eval acts with"
    );

    // Out of range, or for a variant without a target checker (nothing to record it for):
    // refused, naming the field and the value or variant; nothing written.
    for (name, recipe_text, named) in [
        (
            "bad",
            r#"{"preset": "tiny", "variant": "no-vg", "stop_threshold": 1.5}"#,
            "1.5",
        ),
        (
            "no-tc",
            r#"{"preset": "tiny", "variant": "no-tc", "stop_threshold": 0.7}"#,
            "no-tc",
        ),
    ] {
        let file = dir.path().join(format!("{name}.json"));
        std::fs::write(&file, recipe_text).unwrap();
        let run = dir.path().join(format!("{name}-run"));
        let err = fails(&tiny_train(
            d,
            run.to_str().unwrap(),
            "1",
            &["--recipe", file.to_str().unwrap()],
        ));
        assert!(
            err.contains("stop_threshold") && err.contains(named),
            "{err}"
        );
        assert!(!run.join("checkpoints").exists());
    }
    let refused = dir.path().join("refused");
    let err = fails(&as_refs(&export(&refused, &["--stop-threshold", "1"])));
    assert!(err.contains("stop_threshold"), "{err}");
    assert!(!refused.exists());
}

/// A recipe's greedy choice and revisit penalty go with the model like its threshold: every
/// checkpoint records them, `eval` acts with them unless `--sample` or `--revisit-penalty`
/// says otherwise, and an export can record others.
#[test]
fn a_recipes_greedy_choice_and_revisit_penalty_are_recorded_and_acted_on() {
    let dir = tempfile::tempdir().unwrap();
    let (data, checkpoint, meta) = two_updates_of(
        dir.path(),
        r#"{"preset": "tiny", "variant": "no-vg", "greedy": true, "revisit_penalty": 2.0}"#,
    );
    let d = data.to_str().unwrap();
    assert_eq!(meta["greedy"], true, "{meta}");
    assert_eq!(meta["revisit_penalty"], 2.0, "{meta}");
    let csv = dir.path().join("e.csv");
    let rows = |path: &Path| std::fs::read_to_string(path).unwrap();

    let (recorded, _) = eval_stops(d, &checkpoint, &csv, &[]);
    assert_eq!(recorded["greedy"], true, "{recorded}");
    assert_eq!(recorded["revisit_penalty"], 2.0, "{recorded}");
    // Greedy episodes depend on no sampling seed.
    let seed_zero = rows(&csv);
    eval_stops(d, &checkpoint, &csv, &["--seed", "5"]);
    assert_eq!(rows(&csv), seed_zero, "greedy acting ignores the seed");
    let (flagged, _) = eval_stops(
        d,
        &checkpoint,
        &csv,
        &["--sample", "--revisit-penalty", "0"],
    );
    assert_eq!(flagged["greedy"], false, "{flagged}");
    assert_eq!(flagged["revisit_penalty"], 0.0, "{flagged}");

    let export = |out: &Path, extra: &[&str]| export_args(&checkpoint, out, extra);
    let sampling = dir.path().join("sampling");
    ok(&as_refs(&export(
        &sampling,
        &["--greedy", "false", "--revisit-penalty", "0.5"],
    )));
    let (exported, _) = eval_stops(d, &sampling, &csv, &[]);
    assert_eq!(exported["greedy"], false, "{exported}");
    assert_eq!(exported["revisit_penalty"], 0.5, "{exported}");

    // A penalty below 0 is refused, in a recipe, an export and a flag, naming the field;
    // nothing is written.
    let file = dir.path().join("bad.json");
    std::fs::write(
        &file,
        r#"{"preset": "tiny", "variant": "no-vg", "revisit_penalty": -1.0}"#,
    )
    .unwrap();
    let bad_run = dir.path().join("bad-run");
    let err = fails(&tiny_train(
        d,
        bad_run.to_str().unwrap(),
        "1",
        &["--recipe", file.to_str().unwrap()],
    ));
    assert!(err.contains("revisit_penalty"), "{err}");
    assert!(!bad_run.join("checkpoints").exists());
    let refused = dir.path().join("refused");
    let err = fails(&as_refs(&export(&refused, &["--revisit-penalty=-1"])));
    assert!(err.contains("revisit_penalty"), "{err}");
    assert!(!refused.exists());
    let err = fails(&[
        "eval",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--data",
        d,
        "--tasks",
        "2",
        "--revisit-penalty=-1",
    ]);
    assert!(err.contains("--revisit-penalty"), "{err}");

    // A meta.json that records a penalty no agent takes is refused as the checkpoint's.
    let meta_path = sampling.join("meta.json");
    let mut hostile: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
    hostile["revisit_penalty"] = serde_json::json!(-3.0);
    std::fs::write(&meta_path, serde_json::to_vec(&hostile).unwrap()).unwrap();
    let err = fails(&[
        "eval",
        "--checkpoint",
        sampling.to_str().unwrap(),
        "--data",
        d,
        "--tasks",
        "2",
    ]);
    assert!(
        err.contains("meta.json") && err.contains("revisit_penalty"),
        "{err}"
    );
}
