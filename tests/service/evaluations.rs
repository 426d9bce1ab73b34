//! The evaluator: follow mode at a stop threshold, and a job resumed after a kill.

use super::*;

#[test]
fn an_evaluator_in_follow_mode_evaluates_new_checkpoints_at_its_stop_threshold() {
    let (tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--checkpoint-every", "2", "--steps", "2"]);
    feed_until_checkpoint(&url, &data, &run, "30", "step-0000000002");
    let evaluator_args = |threshold: &str| {
        let mut cmd = Command::new(BIN);
        cmd.args(["evaluator", "--listen", "127.0.0.1:0", "--learner", &url])
            .args(["--follow", "--follow-tasks", "6", "--follow-every", "1"])
            .args(["--follow-stop-threshold", threshold, "--data"])
            .arg(&data)
            .arg("--store")
            .arg(tmp.path().join("store"));
        cmd
    };
    let refused = evaluator_args("1.5").output().unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("stop threshold"), "{err}");

    let (_evaluator, eval_url) = announced(evaluator_args("0"), "evaluator");
    let mut followed: Option<serde_json::Value> = None;
    wait_for("a followed evaluation", Duration::from_secs(120), || {
        let list = Command::new(BIN)
            .args(["eval", "list", "--json", "--evaluator", &eval_url])
            .output()
            .unwrap();
        followed = String::from_utf8_lossy(&list.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|e| e["state"] == "done");
        followed.is_some()
    });
    let e = followed.unwrap();
    assert_eq!(e["stop_threshold"], 0.0, "{e}");
    assert_eq!(e["overall"]["episodes"], 6, "{e}");
    // At threshold 0 every episode stops at its first action.
    assert_every_episode_stopped_at_once(
        &eval_url,
        e["job_id"].as_str().unwrap(),
        &tmp.path().join("followed.csv"),
        6,
    );
}

#[test]
fn an_evaluator_killed_mid_job_resumes_it_after_a_restart() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, store) = (
        tmp.path().join("data"),
        tmp.path().join("run"),
        tmp.path().join("store"),
    );
    // Many tasks, so that the job is still running when the evaluator is killed.
    succeeds(
        Command::new(BIN)
            .args([
                "scenes", "generate", "--preset", "tiny", "--train", "1", "--test", "1",
            ])
            .args(["--tasks", "5000", "--out"])
            .arg(&data),
    );
    // Without a target checker the policy stops by itself now and then, so episodes last
    // several actions and the job takes a while.
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--steps",
            "2",
            "--checkpoint-every",
            "2",
            "--variant",
            "no-tc",
        ],
    );
    feed_until_checkpoint(&url, &data, &run, "30", "step-0000000002");
    let (mut first, eval_url) = evaluator(&url, &data, &store);
    let job = eval_request(&eval_url, &["--tasks", "5000"]);
    let show = |url: &str| eval_show(url, &job);
    wait_for("episodes to be stored", Duration::from_secs(60), || {
        show(&eval_url)["episodes_done"].as_u64().unwrap() > 0
    });
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let (_second, eval_url) = evaluator(&url, &data, &store);
    let at_restart = show(&eval_url);
    assert_ne!(
        at_restart["state"], "done",
        "the job must have been cut short: {at_restart}"
    );
    let kept = at_restart["episodes_done"].as_u64().unwrap();
    assert!(kept > 0 && kept < 5000, "{at_restart}");
    wait_for("the job to finish", Duration::from_secs(300), || {
        show(&eval_url)["state"] == "done"
    });
    let done = show(&eval_url);
    assert_eq!(done["episodes_done"], 5000, "{}", done["overall"]);
    assert_eq!(done["overall"]["episodes"], 5000);
}

/// The SHA-256 of a checkpoint's meta.json and the run id it records.
fn identity(run: &Path, id: &str) -> (String, String) {
    let meta = std::fs::read(run.join("checkpoints").join(id).join("meta.json")).unwrap();
    let parsed: serde_json::Value = serde_json::from_slice(&meta).unwrap();
    let run_id = parsed["extra"]["run_id"].as_str().unwrap().to_string();
    (neonav_model::checkpoint::sha256_hex(&meta), run_id)
}

/// The evaluator's jobs, as `eval list --json` prints them.
fn evaluations(eval_url: &str) -> Vec<serde_json::Value> {
    let list = Command::new(BIN)
        .args(["eval", "list", "--json", "--evaluator", eval_url])
        .output()
        .unwrap();
    String::from_utf8_lossy(&list.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Two learner runs, one after the other at one address, each writing `step-0000000002`;
/// one evaluator store throughout. Follow mode evaluates both (the name repeats, the
/// checkpoint does not), each job records the weights it scored, and a request for the
/// name after the second run started scores the second run's weights, not the copy of the
/// first's the store still holds.
#[test]
fn an_evaluator_tells_two_learner_runs_checkpoints_of_one_name_apart() {
    let (tmp, data, run_a) = fixture();
    let run_b = tmp.path().join("run-b");
    let step = "step-0000000002";
    let args = ["--checkpoint-every", "2", "--steps", "2"];
    let (mut learner_a, url) = learner(&data, &run_a, &args);
    feed_until_checkpoint(&url, &data, &run_a, "30", step);
    let mut cmd = Command::new(BIN);
    cmd.args(["evaluator", "--listen", "127.0.0.1:0", "--learner", &url])
        .args(["--follow", "--follow-tasks", "4", "--follow-every", "1"])
        .args(["--follow-stop-threshold", "0", "--data"])
        .arg(&data)
        .arg("--store")
        .arg(tmp.path().join("store"));
    let (_evaluator, eval_url) = announced(cmd, "evaluator");
    let done_for = |sha: &str| {
        evaluations(&eval_url)
            .into_iter()
            .filter(|e| e["state"] == "done" && e["checkpoint_sha256"] == sha)
            .collect::<Vec<_>>()
    };
    let (sha_a, run_id_a) = identity(&run_a, step);
    wait_for(
        "run A's checkpoint followed",
        Duration::from_secs(120),
        || !done_for(&sha_a).is_empty(),
    );

    term(learner_a.0.id());
    learner_a.0.wait().unwrap();
    let listen = url.trim_start_matches("http://");
    let (_learner_b, _) = learner_on(listen, &data, &run_b, &args);
    feed_until_checkpoint(&url, &data, &run_b, "30", step);
    let (sha_b, run_id_b) = identity(&run_b, step);
    assert_ne!(run_id_a, run_id_b, "each run has its own id");
    assert_ne!(sha_a, sha_b);
    wait_for(
        "run B's checkpoint of the same name followed",
        Duration::from_secs(120),
        || !done_for(&sha_b).is_empty(),
    );
    let followed = done_for(&sha_b);
    assert_eq!(followed.len(), 1, "{followed:?}");
    assert_eq!(followed[0]["checkpoint"], step);
    assert_eq!(followed[0]["run_id"], run_id_b.as_str());

    let job = eval_request(&eval_url, &["--checkpoint", step, "--tasks", "2"]);
    wait_for("the requested evaluation", Duration::from_secs(120), || {
        eval_show(&eval_url, &job)["state"] == "done"
    });
    let shown = eval_show(&eval_url, &job);
    assert_eq!(shown["checkpoint_sha256"], sha_b.as_str(), "{shown}");
    let copy = tmp
        .path()
        .join("store/checkpoints")
        .join(&sha_b)
        .join("meta.json");
    assert_eq!(
        neonav_model::checkpoint::sha256_hex(&std::fs::read(copy).unwrap()),
        sha_b,
        "the copy scored is run B's"
    );
    assert_eq!(done_for(&sha_a).len(), 1, "run A's job stays as it was");
}
