//! A learner trained by workers: checkpoints downloaded verified or refused when damaged,
//! the network and optimiser it was started with, restarts of learner and workers, and
//! two live workers under one id.

use super::*;

/// The service end to end on one learner: two workers' shards, the updates, the
/// checkpoints, their listing and verified download. One test, long on purpose: starting
/// processes and training is the expensive part, and every check reads the same run.
#[test]
fn two_workers_train_a_learner_and_a_checkpoint_downloads_verified() {
    let (tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--checkpoint-every", "5", "--steps", "15"]);
    let w1 = worker(&url, &data, "w1", &["--max-shards", "80"]);
    let w2 = worker(&url, &data, "w2", &["--max-shards", "80", "--seed", "1"]);
    let (c1, c2) = (worker_counters(w1), worker_counters(w2));
    for c in [&c1, &c2] {
        assert_eq!(c["queued"], 80, "{c}");
        assert_eq!(c["accepted"], 80, "every shard acked as new: {c}");
        assert_eq!(c["pending"], 0);
    }
    wait_for("15 updates", Duration::from_secs(120), || {
        status(&url).step >= 15
    });
    let s = status(&url);
    assert_eq!(s.shards_accepted, 160);
    assert_eq!(s.shards_duplicate, 0);
    assert_eq!(s.shards_rejected, 0);
    assert!(s.loss["total"].is_finite() && s.loss["total"] > 0.0);
    assert!(s.policy_version > 1, "policies were published: {s:?}");
    wait_for("the final checkpoint", Duration::from_secs(30), || {
        checkpoint_ids(&run).last().map(String::as_str) == Some("step-0000000015")
    });

    let list = Command::new(BIN)
        .args(["checkpoint", "list", "--json", "--learner", &url])
        .output()
        .unwrap();
    assert!(list.status.success());
    let listed = String::from_utf8_lossy(&list.stdout);
    assert!(listed.contains("\"step-0000000015\""), "{listed}");

    let out = tmp.path().join("downloaded");
    succeeds(
        Command::new(BIN)
            .args(["checkpoint", "download", "--learner", &url, "--out"])
            .arg(&out),
    );
    let copy = out.join("step-0000000015");
    for f in ["meta.json", "weights.safetensors", "optimizer.bpk"] {
        assert_eq!(
            std::fs::read(copy.join(f)).unwrap(),
            std::fs::read(run.join("checkpoints/step-0000000015").join(f)).unwrap(),
            "{f} differs"
        );
    }
    // The copy is a checkpoint `neonav eval` takes.
    succeeds(
        Command::new(BIN)
            .args(["eval", "--json", "--tasks", "5", "--checkpoint"])
            .arg(&copy)
            .arg("--data")
            .arg(&data),
    );

    // The evaluator service evaluates the newest checkpoint on every test scene.
    let (_evaluator, eval_url) = evaluator(&url, &data, &tmp.path().join("store"));
    let req = succeeds(Command::new(BIN).args([
        "eval",
        "request",
        "--wait",
        "--json",
        "--tasks",
        "12",
        "--evaluator",
        &eval_url,
    ]));
    let e: serde_json::Value = serde_json::from_slice(&req.stdout).unwrap();
    assert_eq!(e["state"], "done", "{e}");
    assert_eq!(e["checkpoint"], "step-0000000015");
    assert_eq!(e["overall"]["episodes"], 12);
    let scenes = e["scenes"].as_object().unwrap();
    assert!(scenes.contains_key("test_000"), "{e}");
    for (name, m) in scenes {
        for key in ["success", "spl"] {
            let v = m[key].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{name} {key} {v}");
        }
    }
    let list = Command::new(BIN)
        .args(["eval", "list", "--json", "--evaluator", &eval_url])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&list.stdout).contains(e["job_id"].as_str().unwrap()));
    let csv = tmp.path().join("episodes.csv");
    let show = Command::new(BIN)
        .args([
            "eval",
            "show",
            "--evaluator",
            &eval_url,
            e["job_id"].as_str().unwrap(),
            "--csv",
        ])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(show.status.success());
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 13);
    assert_eq!(e["stop_threshold"], 0.5, "the default threshold: {e}");
    // At threshold 0 the target checker always says stop: every episode is one action.
    let at_zero = succeeds(Command::new(BIN).args([
        "eval",
        "request",
        "--wait",
        "--json",
        "--tasks",
        "12",
        "--stop-threshold",
        "0",
        "--evaluator",
        &eval_url,
    ]));
    let z: serde_json::Value = serde_json::from_slice(&at_zero.stdout).unwrap();
    assert_eq!(z["state"], "done", "{z}");
    assert_eq!(z["stop_threshold"], 0.0, "{z}");
    assert_eq!(z["revisit_penalty"], 0.0, "the default penalty: {z}");
    assert_every_episode_stopped_at_once(
        &eval_url,
        z["job_id"].as_str().unwrap(),
        &tmp.path().join("at_zero.csv"),
        12,
    );
    // A bad request names its field.
    let bad_threshold = Command::new(BIN)
        .args([
            "eval",
            "request",
            "--tasks",
            "12",
            "--stop-threshold",
            "1.5",
            "--evaluator",
            &eval_url,
        ])
        .output()
        .unwrap();
    assert!(!bad_threshold.status.success());
    let err = String::from_utf8_lossy(&bad_threshold.stderr);
    assert!(err.contains("stop_threshold"), "{err}");
    let bad_penalty = Command::new(BIN)
        .args([
            "eval",
            "request",
            "--tasks",
            "12",
            "--revisit-penalty=-1",
            "--evaluator",
            &eval_url,
        ])
        .output()
        .unwrap();
    assert!(!bad_penalty.status.success());
    let err = String::from_utf8_lossy(&bad_penalty.stderr);
    // tonic prints INVALID_ARGUMENT as "Client specified an invalid argument".
    assert!(
        err.contains("invalid argument") && err.contains("revisit_penalty"),
        "{err}"
    );
    let bad = Command::new(BIN)
        .args([
            "eval",
            "request",
            "--split",
            "nope",
            "--evaluator",
            &eval_url,
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("split"));

    // Ids from clients never name paths.
    for bad in ["../run", "step-12", "/etc/passwd"] {
        let r = Command::new(BIN)
            .args([
                "checkpoint",
                "download",
                "--learner",
                &url,
                "--id",
                bad,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(!r.status.success());
        let err = String::from_utf8_lossy(&r.stderr);
        // tonic prints INVALID_ARGUMENT as "Client specified an invalid argument".
        assert!(
            err.contains("invalid argument") && err.contains("id:"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn a_damaged_checkpoint_is_refused_on_download() {
    let (tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--checkpoint-every", "3", "--steps", "3"]);
    feed_until_checkpoint(&url, &data, &run, "40", "step-0000000003");
    let weights = run.join("checkpoints/step-0000000003/weights.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&weights, &bytes).unwrap();
    let out = tmp.path().join("dl");
    let r = Command::new(BIN)
        .args([
            "checkpoint",
            "download",
            "--learner",
            &url,
            "--id",
            "step-0000000003",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("weights.safetensors") && err.contains("sha256"),
        "{err}"
    );
    assert!(
        !out.join("step-0000000003").exists(),
        "nothing half-written is left"
    );
}

#[test]
fn a_learner_keeps_the_network_and_optimiser_it_was_started_with() {
    let (_tmp, data, run) = fixture();
    {
        let (_learner, url) = learner(
            &data,
            &run,
            &[
                "--latent-std",
                "softplus",
                "--center-input",
                "--lr",
                "0.0003",
                "--max-grad-norm",
                "none",
                "--checkpoint-every",
                "2",
                "--steps",
                "2",
            ],
        );
        // Workers act with the policy snapshots of that network.
        feed_until_checkpoint(&url, &data, &run, "30", "step-0000000002");
    }
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("checkpoints/step-0000000002/meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["network"]["latent_std"], "softplus", "{meta}");
    assert_eq!(meta["network"]["center_input"], true, "{meta}");
    assert_eq!(meta["optim"]["learning_rate"], 0.0003, "{meta}");
    assert!(meta["optim"]["max_grad_norm"].is_null(), "{meta}");
    // Restarted with the reference sampling, it refuses the run instead of mixing the two.
    let restarted = Command::new(BIN)
        .args([
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--preset",
            "tiny",
            "--data",
        ])
        .arg(&data)
        .arg("--run")
        .arg(&run)
        .output()
        .unwrap();
    assert!(!restarted.status.success());
    let err = String::from_utf8_lossy(&restarted.stderr);
    assert!(err.contains("--latent-std"), "{err}");
}

#[test]
fn a_learner_killed_and_restarted_resumes_and_workers_reconnect() {
    let (_tmp, data, run) = fixture();
    let (mut first, url) = learner(&data, &run, &["--checkpoint-every", "4"]);
    let port = url.rsplit(':').next().unwrap().to_string();
    let w = worker(&url, &data, "w", &["--window", "8"]);
    wait_for("a checkpoint", Duration::from_secs(60), || {
        !checkpoint_ids(&run).is_empty()
    });
    // SIGKILL: no chance to write anything more.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let before = checkpoint_ids(&run);
    let newest: u64 = before.last().unwrap()["step-".len()..].parse().unwrap();
    // Same run, same port: the worker finds it again by itself.
    let (_second, url2) = learner_on(
        &format!("127.0.0.1:{port}"),
        &data,
        &run,
        &["--checkpoint-every", "4"],
    );
    assert_eq!(url, url2);
    wait_for("training to continue", Duration::from_secs(60), || {
        status(&url).step > newest
    });
    // A gracefully stopped worker delivers what it holds before it exits.
    stop_reconnected_worker_with_every_shard_acked(w);
    let s = status(&url);
    assert!(
        s.step > newest,
        "the step counter continued from {newest}: {}",
        s.step
    );
    assert_eq!(s.shards_rejected, 0);
}

#[test]
fn a_worker_killed_mid_stream_and_restarted_loses_nothing_acked_and_trains_nothing_twice() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &[]);
    let mut w = worker(&url, &data, "w", &["--window", "4"]);
    wait_for("shards to flow", Duration::from_secs(60), || {
        status(&url).shards_accepted >= 20
    });
    w.0.kill().unwrap();
    w.0.wait().unwrap();
    // Whatever the killed worker had in flight is settled once the connection is gone.
    std::thread::sleep(Duration::from_millis(500));
    let before = status(&url);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        status(&url).shards_accepted,
        before.shards_accepted,
        "nothing arrives from a dead worker"
    );
    // The same worker id again: another incarnation, numbering from 1 like the first, and
    // none of it taken for resends (whatever the clock says: numbering never reads it).
    let again = worker(&url, &data, "w", &["--max-shards", "30"]);
    let c = worker_counters(again);
    assert_eq!(c["accepted"], 30, "{c}");
    assert_eq!(c["duplicate"], 0, "{c}");
    let after = status(&url);
    assert_eq!(after.shards_accepted, before.shards_accepted + 30);
    assert_eq!(after.shards_duplicate, 0);
    assert_eq!(after.shards_rejected, 0);
}

#[test]
fn two_live_workers_under_one_id_lose_nothing_and_are_reported() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &[]);
    let twins: Vec<Proc> = (0..2)
        .map(|_| {
            worker(
                &url,
                &data,
                "twin",
                // Enough shards that the twins' streams surely overlap: a conflict shows
                // only when the older process sends after the newer one began, and a
                // shard is acked within a millisecond here.
                &["--max-shards", "300", "--window", "4"],
            )
        })
        .collect();
    let counters: Vec<serde_json::Value> = twins.into_iter().map(worker_counters).collect();
    for c in &counters {
        assert_eq!(c["accepted"], 300, "{c}");
        assert_eq!(c["duplicate"], 0, "{c}");
    }
    let s = status(&url);
    assert_eq!(s.shards_accepted, 600, "both processes' shards were kept");
    assert_eq!(s.shards_duplicate, 0);
    assert!(
        s.worker_id_conflicts > 0,
        "two processes sending under one id are reported"
    );
}

/// The rate limiter through the real processes: while the learner trains, what it receives
/// stays within the band of what it trains (the worker is held, not dropped); once its
/// trainer has stopped, intake is released; and the worker, stopped, has every shard it
/// made acked.
#[test]
fn a_rate_limited_learner_holds_its_worker_and_releases_it_when_training_ends() {
    let (tmp, data, run) = fixture();
    let recipe = tmp.path().join("limited.json");
    std::fs::write(
        &recipe,
        r#"{"preset": "tiny", "rollout": {"segments": 2, "segment_len": 4},
            "rate_limit": {"samples_per_insert": 1.0, "tolerance_steps": 40}}"#,
    )
    .unwrap();
    let recipe = recipe.to_str().unwrap();
    let (_learner, url) = learner(&data, &run, &["--recipe", recipe, "--steps", "300"]);
    let w = worker(&url, &data, "w", &["--recipe", recipe, "--window", "4"]);
    let mut checked = 0;
    wait_for("training to end", Duration::from_secs(120), || {
        let s = status(&url);
        if s.step < 300 {
            // One shard (4 steps) may be read just inside the band.
            assert!(
                s.steps_received <= s.steps_trained + 40 + 4,
                "intake ran past the band: {} received, {} trained",
                s.steps_received,
                s.steps_trained
            );
            checked += 1;
        }
        s.step >= 300
    });
    assert!(checked > 0, "the band was checked while training");
    let trained = status(&url);
    assert!(trained.ingest_holds > 0, "the worker was held: {trained:?}");
    wait_for("intake to be released", Duration::from_secs(60), || {
        status(&url).steps_received > trained.steps_trained + 200
    });
    term(w.0.id());
    let c = worker_counters(w);
    assert_eq!(c["pending"], 0, "{c}");
    assert_eq!(c["accepted"], c["queued"], "nothing held was dropped: {c}");
}

/// A learner that reads its replay as a queue, on a network with a frozen backbone: every
/// step its worker sends trains once (what it holds is exactly what it has received and not
/// trained), and the worker encodes its homes' frozen inputs once, however many policies
/// it acts with.
#[test]
fn a_queue_trains_each_sent_step_once_and_a_backbone_worker_encodes_its_homes_once() {
    let (tmp, data, run) = fixture();
    let encoder = tmp.path().join("encoder");
    succeeds(
        Command::new(BIN)
            .args(["encoder", "train", "--data"])
            .arg(&data)
            .args([
                "--modality",
                "depth",
                "--cnn-width",
                "4",
                "--feature",
                "8",
                "--homes",
                "2",
            ])
            .args(["--steps", "2", "--batch", "8", "--eval-every", "0", "--out"])
            .arg(&encoder),
    );
    let recipe = tmp.path().join("queue.json");
    std::fs::write(
        &recipe,
        serde_json::json!({
            "preset": "tiny-pooled", "variant": "no-vg", "memory": "gru",
            "backbone": {"weights": encoder, "cnn_width": 4, "feature": 8},
            "rollout": {"segments": 2, "segment_len": 4, "continue_episodes": true,
                        "sampled_states": 4},
            "rate_limit": {"samples_per_insert": 1.0, "tolerance_steps": 16, "queue": true}
        })
        .to_string(),
    )
    .unwrap();
    let recipe = recipe.to_str().unwrap();
    let mut cmd = Command::new(BIN);
    cmd.args(["learner", "--listen", "127.0.0.1:0", "--data"])
        .arg(&data)
        .arg("--run")
        .arg(&run)
        .args(["--recipe", recipe, "--steps", "40", "--policy-every", "2"]);
    let (_learner, url) = announced(cmd, "learner");
    let log = tmp.path().join("worker.log");
    let w = Proc(
        Command::new(BIN)
            .args(["worker", "--learner", &url, "--id", "w", "--data"])
            .arg(&data)
            .args(["--recipe", recipe, "--window", "4"])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let mut checked = 0;
    wait_for("40 updates", Duration::from_secs(180), || {
        let s = status(&url);
        assert_eq!(
            s.replay_steps + s.steps_trained,
            s.steps_received,
            "held and trained are what arrived, each step once: {s:?}"
        );
        checked += 1;
        s.step >= 40
    });
    assert!(checked > 0);
    let s = status(&url);
    assert!(s.policy_version > 10, "policies were published: {s:?}");
    term(w.0.id());
    let c = worker_counters(w);
    assert_eq!(c["pending"], 0, "{c}");
    let log = std::fs::read_to_string(&log).unwrap();
    assert_eq!(
        log.matches("frozen encoder inputs cached").count(),
        1,
        "encoded once for every policy: {log}"
    );
}

/// Pushes the probe's shards `sequences` one by one; what each ack said.
fn push_probe(url: &str, sequences: impl IntoIterator<Item = u64>) -> Vec<AckStatus> {
    rt().block_on(async {
        let mut client = neonav_proto::Remote::new(url, None)
            .learner()
            .await
            .unwrap();
        let mut said = Vec::new();
        for seq in sequences {
            let ack = client
                .push_shard(seal(seq, &shard_data()))
                .await
                .unwrap()
                .into_inner();
            said.push(AckStatus::try_from(ack.status).unwrap());
        }
        said
    })
}

/// SIGTERM, and the clean exit it should bring.
fn stop_cleanly(mut p: Proc) {
    term(p.0.id());
    let exit = p.0.wait().unwrap();
    assert!(exit.success(), "a clean stop: {exit:?}");
}

#[test]
fn a_clean_stop_keeps_every_acked_shard_and_a_later_sigkill_keeps_only_the_saved_ones() {
    use AckStatus::{Accepted, Duplicate};
    let (_tmp, data, run) = fixture();
    let saved = run.join("checkpoints").join("replay.bin");
    // `--steps 0`: a learner that never trains, so the replay is all it holds.
    let never_trains = ["--steps", "0"];
    let (first, url) = learner(&data, &run, &never_trains);
    assert_eq!(push_probe(&url, 1..=5), vec![Accepted; 5]);
    assert_eq!(status(&url).replay_steps, 5);
    stop_cleanly(first);
    assert!(
        saved.is_file(),
        "the replay was saved beside the final checkpoint"
    );

    let (second, url) = learner(&data, &run, &never_trains);
    let s = status(&url);
    assert_eq!((s.replay_steps, s.shards_restored), (5, 5), "{s:?}");
    assert_eq!(s.shards_accepted, 0, "nothing came over the network");
    // The table came back with them: a resend is answered Duplicate, a new shard is not.
    assert_eq!(push_probe(&url, [3, 6]), vec![Duplicate, Accepted]);
    // SIGKILL: shard 6, acked after the restart, is lost, but the table that comes back is
    // the saved one, so a resend of it is taken as new rather than answered Duplicate.
    let mut second = second;
    second.0.kill().unwrap();
    second.0.wait().unwrap();
    let (third, url) = learner(&data, &run, &never_trains);
    let s = status(&url);
    assert_eq!((s.replay_steps, s.shards_restored), (5, 5), "{s:?}");
    assert_eq!(push_probe(&url, [6, 5]), vec![Accepted, Duplicate]);
    stop_cleanly(third);

    // Training from the restored shards writes a newer checkpoint, which retires the saved
    // replay; the next clean stop saves the replay again beside that one.
    let (fourth, url) = learner(&data, &run, &["--steps", "2", "--checkpoint-every", "2"]);
    assert_eq!(status(&url).shards_restored, 6);
    assert_eq!(push_probe(&url, 7..=30), vec![Accepted; 24]);
    wait_for("two updates", Duration::from_secs(60), || {
        status(&url).latest_checkpoint == "step-0000000002"
    });
    assert!(
        !saved.exists(),
        "the newer checkpoint retired the saved replay"
    );
    let held = status(&url).replay_steps;
    stop_cleanly(fourth);
    let (_fifth, url) = learner(&data, &run, &["--steps", "2"]);
    let s = status(&url);
    assert_eq!(s.latest_checkpoint, "step-0000000002");
    assert_eq!((s.replay_steps, s.shards_restored), (held, 30), "{s:?}");
}
