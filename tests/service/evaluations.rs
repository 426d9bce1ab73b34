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
