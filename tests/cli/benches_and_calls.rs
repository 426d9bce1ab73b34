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
