//! The benchmarks' JSON lines, and a call to a service that never answers.

use super::*;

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
fn bench_replay_writes_a_replay_and_reads_every_shard_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "bench",
        "replay",
        "--mb",
        "2",
        "--image",
        "16",
        "--dir",
        dir.path().to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    // 41 views of 16×16 RGB-D (5 bytes a pixel), 52 kB, a shard: 2 MiB takes about 40,
    // and the file holds about what the replay held.
    let (shards, mb) = (v["shards"].as_u64().unwrap(), v["mb"].as_f64().unwrap());
    assert!((35..=45).contains(&shards), "{v}");
    assert!((1.9..2.2).contains(&mb), "{v}");
    assert!(v["save_s"].as_f64().unwrap() > 0.0 && v["restore_s"].as_f64().unwrap() > 0.0);
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "its temporary directory is gone"
    );
    let refused = neonav(&["bench", "replay", "--mb", "0"]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--mb"));
}

#[test]
fn model_benchmarks_print_their_figures() {
    let out = ok(&[
        "bench", "train", "--preset", "tiny", "--batch", "6", "--iters", "1", "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(v["train_samples_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["on_thread"], false, "{v}");
    let out = ok(&[
        "bench",
        "train",
        "--preset",
        "tiny",
        "--batch",
        "6",
        "--iters",
        "1",
        "--on-thread",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(v["on_thread"], true, "{v}");
    assert!(v["train_samples_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["minor_faults"].as_u64().is_some(), "{v}");
    let out = ok(&["bench", "act", "--preset", "tiny", "--iters", "3", "--json"]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(v["decision_ms"].as_f64().unwrap() > 0.0);
    assert!(v["decision_cached_ms"].as_f64().unwrap() > 0.0);
}
