//! The distributed service with real processes on loopback, tiny preset: a learner, workers,
//! restarts, malformed shards and damaged checkpoints. Faults of the links between them are
//! in `faults.rs`.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use neonav_proto::v1::{AckStatus, GetStatusRequest, Shard};

mod harness;

use harness::*;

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

/// A valid one-step shard of a 16×16 depth observation.
#[test]
fn malformed_shards_get_invalid_argument_naming_the_field_and_training_goes_on() {
    let (_tmp, data, run) = fixture();
    let metrics_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let metrics_addr = format!("127.0.0.1:{metrics_port}");
    let (_learner, url) = learner(&data, &run, &["--metrics-listen", &metrics_addr]);
    let mut cases: Vec<(&str, Shard)> = Vec::new();
    let mut d = shard_data();
    d.observations[0].depth_mm = vec![0u8; 100].into();
    cases.push(("payload.observations[0].depth_mm", seal(1, &d)));
    let mut d = shard_data();
    d.steps[0].label = 9;
    cases.push(("payload.steps[0].label", seal(2, &d)));
    let mut d = shard_data();
    d.max_depth_m = f32::NAN;
    cases.push(("payload.max_depth_m", seal(3, &d)));
    let mut d = shard_data();
    d.steps[0].panorama = vec![0, 0, 7, 0];
    cases.push(("payload.steps[0].panorama[2]", seal(4, &d)));
    let mut s = seal(5, &shard_data());
    s.payload_crc32c = s.payload_crc32c.map(|c| c ^ 1);
    cases.push(("payload_crc32c", s));
    let mut d = shard_data();
    d.observations = vec![d.observations[0].clone(); 8];
    d.scene = "x".repeat(17 << 20);
    cases.push(("payload", seal(6, &d)));

    rt().block_on(async {
        let mut client = neonav_proto::Remote::new(&url, None)
            .learner()
            .await
            .unwrap();
        for (field, shard) in &cases {
            let err = client.push_shard(shard.clone()).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::InvalidArgument, "{field}: {err}");
            assert!(
                err.message().starts_with(field),
                "{field}: {}",
                err.message()
            );
        }
        // The same over the stream: acks say REJECTED, the stream stays open and a good
        // shard after them is accepted.
        let mut shards: Vec<Shard> = cases.iter().map(|(_, s)| s.clone()).collect();
        shards.push(seal(100, &shard_data()));
        let mut acks = client
            .push_shards(tokio_stream::iter(shards))
            .await
            .unwrap()
            .into_inner();
        for (field, _) in &cases {
            let ack = acks.message().await.unwrap().unwrap();
            assert_eq!(ack.status, AckStatus::Rejected as i32);
            assert_eq!(ack.code, tonic::Code::InvalidArgument as i32);
            assert_eq!(&ack.field, field);
        }
        let ack = acks.message().await.unwrap().unwrap();
        assert_eq!(ack.status, AckStatus::Accepted as i32, "{ack:?}");
        // A resend is recognised.
        let again = client
            .push_shard(seal(100, &shard_data()))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(again.status, AckStatus::Duplicate as i32);
        for seq in 101..120 {
            client.push_shard(seal(seq, &shard_data())).await.unwrap();
        }
    });
    wait_for(
        "training on the good shards",
        Duration::from_secs(60),
        || status(&url).step > 0,
    );
    let s = status(&url);
    assert_eq!(s.shards_rejected, 2 * cases.len() as u64);
    assert_eq!(s.shards_accepted, 20);
    assert_eq!(s.shards_duplicate, 1);
    // The same counts for Prometheus.
    let want = format!(
        "neonav_learner_shards_total{{outcome=\"rejected\"}} {}",
        2 * cases.len()
    );
    wait_for("the metrics", Duration::from_secs(10), || {
        scrape(&metrics_addr).contains(&want)
    });
    assert!(scrape(&metrics_addr).contains("neonav_learner_updates_total"));
}

/// GET /metrics over a plain socket.
fn scrape(addr: &str) -> String {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect(addr) else {
        return String::new();
    };
    let _ = write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    );
    let mut body = String::new();
    let _ = s.read_to_string(&mut body);
    body
}

#[test]
fn with_a_token_a_call_without_it_or_with_another_is_unauthenticated() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--token", "s3cret"]);
    rt().block_on(async {
        for token in [None, Some("guess".to_string())] {
            let mut c = neonav_proto::Remote::new(&url, token.clone())
                .learner()
                .await
                .unwrap();
            let err = c.get_status(GetStatusRequest {}).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::Unauthenticated, "{token:?}: {err}");
            let err = c.push_shard(seal(1, &shard_data())).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::Unauthenticated);
        }
        let mut c = neonav_proto::Remote::new(&url, Some("s3cret".into()))
            .learner()
            .await
            .unwrap();
        let ack = c
            .push_shard(seal(1, &shard_data()))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(ack.status, AckStatus::Accepted as i32);
    });
    // The CLI takes the token from the environment too.
    let denied = Command::new(BIN)
        .args(["status", "--learner", &url])
        .env_remove("NEONAV_TOKEN")
        .output()
        .unwrap();
    assert!(!denied.status.success());
    assert!(String::from_utf8_lossy(&denied.stderr).contains("bearer token"));
    let allowed = succeeds(
        Command::new(BIN)
            .args(["status", "--json", "--learner", &url])
            .env("NEONAV_TOKEN", "s3cret"),
    );
    let s: serde_json::Value = serde_json::from_slice(&allowed.stdout).unwrap();
    assert_eq!(s["shards_accepted"], 1);
}

#[test]
fn worker_and_client_tokens_are_each_refused_outside_their_role() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--worker-token",
            "for-workers",
            "--client-token",
            "for-clients",
        ],
    );
    let client = |token: &str| {
        let remote = neonav_proto::Remote::new(&url, Some(token.into()));
        async move { remote.learner().await.unwrap() }
    };
    rt().block_on(async {
        let mut worker = client("for-workers").await;
        let ack = worker.push_shard(seal(1, &shard_data())).await.unwrap();
        assert_eq!(ack.into_inner().status, AckStatus::Accepted as i32);
        let err = worker.get_status(GetStatusRequest {}).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");
        assert!(err.message().contains("GetStatus"), "{err}");
        let err = worker
            .list_checkpoints(neonav_proto::v1::ListCheckpointsRequest {})
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");

        let mut reader = client("for-clients").await;
        let status = reader.get_status(GetStatusRequest {}).await.unwrap();
        assert_eq!(status.into_inner().shards_accepted, 1);
        let err = reader.push_shard(seal(2, &shard_data())).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");

        let err = client("neither")
            .await
            .get_status(GetStatusRequest {})
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated, "{err}");
    });
    // A worker process with its role's token trains the learner.
    let w = Proc(
        Command::new(BIN)
            .args([
                "worker",
                "--learner",
                &url,
                "--id",
                "w",
                "--max-shards",
                "5",
                "--data",
            ])
            .arg(&data)
            .env("NEONAV_TOKEN", "for-workers")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    assert_eq!(worker_counters(w)["accepted"], 5);
}

/// A certificate authority and a `localhost` certificate it signed: (ca, cert, key) PEM.
fn tls_files(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = CertificateParams::new(vec!["localhost".to_string()])
        .unwrap()
        .signed_by(&key, &ca)
        .unwrap();
    let paths = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, cert.pem()).unwrap();
    std::fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

#[test]
fn a_learner_serves_tls_to_clients_that_trust_its_authority() {
    let (tmp, data, run) = fixture();
    let (ca, cert, key) = tls_files(tmp.path());
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
        ],
    );
    let https = url.replace("http://127.0.0.1", "https://localhost");
    succeeds(Command::new(BIN).args([
        "status",
        "--json",
        "--learner",
        &https,
        "--tls-ca",
        ca.to_str().unwrap(),
    ]));
    let untrusted = Command::new(BIN)
        .args(["status", "--learner", &https])
        .output()
        .unwrap();
    assert!(
        !untrusted.status.success(),
        "plaintext to a TLS server must fail"
    );
    // A worker reaches it with the same authority.
    let w = Proc(
        Command::new(BIN)
            .args([
                "worker",
                "--learner",
                &https,
                "--id",
                "tls",
                "--max-shards",
                "10",
            ])
            .args(["--tls-ca", ca.to_str().unwrap(), "--data"])
            .arg(&data)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    assert_eq!(worker_counters(w)["accepted"], 10);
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
    let req = succeeds(Command::new(BIN).args([
        "eval",
        "request",
        "--json",
        "--tasks",
        "5000",
        "--evaluator",
        &eval_url,
    ]));
    let job: serde_json::Value = serde_json::from_slice(&req.stdout).unwrap();
    let job = job["job_id"].as_str().unwrap().to_string();
    let show = |url: &str| -> serde_json::Value {
        let out =
            succeeds(Command::new(BIN).args(["eval", "show", "--json", "--evaluator", url, &job]));
        serde_json::from_slice(&out.stdout).unwrap()
    };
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

/// The services a server lists through reflection in version `$v` (`v1` or `v1alpha`).
macro_rules! reflected_services {
    ($v:ident, $url:expr) => {{
        use tonic_reflection::pb::$v::{
            ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        };
        rt().block_on(async {
            let channel = tonic::transport::Channel::from_shared($url.to_string())
                .unwrap()
                .connect()
                .await
                .unwrap();
            let request = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::ListServices(String::new())),
            };
            let mut answers = ServerReflectionClient::new(channel)
                .server_reflection_info(tokio_stream::iter([request]))
                .await
                .unwrap()
                .into_inner();
            let answer = answers.message().await.unwrap().unwrap();
            match answer.message_response {
                Some(MessageResponse::ListServicesResponse(list)) => list
                    .service
                    .into_iter()
                    .map(|s| s.name)
                    .collect::<Vec<String>>(),
                other => panic!("not a service list: {other:?}"),
            }
        })
    }};
}

#[test]
fn reflection_answers_v1_and_v1alpha_clients_even_with_a_token() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--token", "secret"]);
    for services in [
        reflected_services!(v1, url),
        reflected_services!(v1alpha, url),
    ] {
        assert!(
            services.iter().any(|s| s == "neonav.v1.Learner"),
            "{services:?}"
        );
        assert!(
            services.iter().any(|s| s == "grpc.health.v1.Health"),
            "{services:?}"
        );
    }
}
