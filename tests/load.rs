//! The service under load, bounded in count and time: 32 workers' shard streams at once
//! against one learner, then 50 evaluation requests with a watcher each against one
//! evaluator. Nothing may fail and no ack may go missing; the latency of the learner's
//! `GetStatus` while the load runs is printed (`cargo test --test load -- --nocapture`).
//! The 50 jobs then list a page at a time.

use std::path::Path;
use std::time::{Duration, Instant};

use neonav_proto::v1::{
    AckStatus, GetStatusRequest, JobState, ListEvaluationsRequest, RequestEvaluationRequest,
    WatchEvaluationRequest,
};
use tokio_stream::StreamExt;

mod harness;

use harness::*;

const STREAMS: usize = 32;
const SHARDS_PER_STREAM: u64 = 1000;
const EVALUATIONS: usize = 50;
/// Each phase must end within this, or the test fails.
const PHASE_LIMIT: Duration = Duration::from_secs(180);

/// Polls the learner's `GetStatus` until `done` fires; the latencies, sorted.
async fn status_latencies(url: String, done: tokio::sync::watch::Receiver<bool>) -> Vec<f64> {
    let mut client = neonav_proto::Remote::new(url, None)
        .learner()
        .await
        .unwrap();
    // The first call opens the connection; it is not what is measured.
    client.get_status(GetStatusRequest {}).await.unwrap();
    let mut latencies = Vec::new();
    while !*done.borrow() {
        let started = Instant::now();
        client.get_status(GetStatusRequest {}).await.unwrap();
        latencies.push(started.elapsed().as_secs_f64() * 1e3);
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    latencies.sort_by(f64::total_cmp);
    latencies
}

fn report(what: &str, latencies: &[f64]) {
    assert!(!latencies.is_empty(), "no GetStatus call completed");
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    println!(
        "GetStatus under {what}: {} calls, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        latencies.len(),
        at(0.5),
        at(0.99),
        at(1.0)
    );
}

/// One worker's stream: every shard sealed under its own id, each acked accepted.
async fn push_stream(url: String, worker: usize) -> u64 {
    let sender = neonav_worker::shard::Sender {
        worker_id: format!("load-{worker:02}"),
        incarnation: 1,
    };
    let data = shard_data();
    let shards: Vec<_> = (1..=SHARDS_PER_STREAM)
        .map(|seq| neonav_worker::shard::seal(&sender, seq, &data))
        .collect();
    let mut client = neonav_proto::Remote::new(url, None)
        .learner()
        .await
        .unwrap();
    let mut acks = client
        .push_shards(tokio_stream::iter(shards))
        .await
        .unwrap()
        .into_inner();
    let mut accepted = 0;
    while accepted < SHARDS_PER_STREAM {
        let ack = acks.next().await.expect("an ack for every shard").unwrap();
        assert_eq!(ack.status, AckStatus::Accepted as i32, "{ack:?}");
        accepted += 1;
    }
    accepted
}

/// Requests one evaluation and watches it to its end; its final state.
async fn evaluate_and_watch(url: String, seed: u64) -> i32 {
    let mut client = neonav_proto::Remote::new(url, None)
        .evaluator()
        .await
        .unwrap();
    let job = client
        .request_evaluation(RequestEvaluationRequest {
            checkpoint: "latest".into(),
            split: "test".into(),
            tasks: 2,
            seed,
            greedy: false,
            // Every episode stops at once: the load is the service's, not the model's.
            stop_threshold: Some(0.0),
            revisit_penalty: None,
        })
        .await
        .unwrap()
        .into_inner()
        .job_id;
    let mut progress = client
        .watch_evaluation(WatchEvaluationRequest { job_id: job })
        .await
        .unwrap()
        .into_inner();
    let mut last = JobState::Unspecified as i32;
    while let Some(p) = progress.next().await {
        last = p.unwrap().state;
    }
    last
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
        .unwrap()
}

fn checkpoint_written(run: &Path) -> bool {
    checkpoint_ids(run).iter().any(|c| c.starts_with("step-"))
}

/// Both loads at once against one learner and one evaluator, as a busy cluster meets them;
/// the counters checked at the end cover the whole run, so it stays one test.
#[test]
fn thirty_two_shard_streams_and_fifty_watched_evaluations_lose_nothing() {
    let (tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--checkpoint-every", "1", "--steps", "2"]);
    let rt = runtime();

    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
    let accepted = rt.block_on(async {
        let poller = tokio::spawn(status_latencies(url.clone(), done_rx.clone()));
        let streams: Vec<_> = (0..STREAMS)
            .map(|w| tokio::spawn(push_stream(url.clone(), w)))
            .collect();
        let pushed = tokio::time::timeout(PHASE_LIMIT, async {
            let mut total = 0;
            for s in streams {
                total += s.await.unwrap();
            }
            total
        })
        .await
        .expect("the shard streams end in time");
        done_tx.send(true).unwrap();
        report("32 shard streams", &poller.await.unwrap());
        pushed
    });
    let expected = STREAMS as u64 * SHARDS_PER_STREAM;
    assert_eq!(accepted, expected);
    let st = status(&url);
    assert_eq!(st.shards_accepted, expected, "{st:?}");
    assert_eq!((st.shards_rejected, st.shards_duplicate), (0, 0), "{st:?}");

    wait_for("a checkpoint", Duration::from_secs(60), || {
        checkpoint_written(&run)
    });
    let (_evaluator, eval_url) = evaluator(&url, &data, &tmp.path().join("store"));
    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
    let states = rt.block_on(async {
        let poller = tokio::spawn(status_latencies(url.clone(), done_rx));
        let watchers: Vec<_> = (0..EVALUATIONS)
            .map(|i| tokio::spawn(evaluate_and_watch(eval_url.clone(), i as u64)))
            .collect();
        let states = tokio::time::timeout(PHASE_LIMIT, async {
            let mut states = Vec::new();
            for w in watchers {
                states.push(w.await.unwrap());
            }
            states
        })
        .await
        .expect("the evaluations end in time");
        done_tx.send(true).unwrap();
        report("50 watched evaluations", &poller.await.unwrap());
        states
    });
    assert_eq!(states.len(), EVALUATIONS);
    assert!(
        states.iter().all(|&s| s == JobState::Done as i32),
        "every evaluation ends done: {states:?}"
    );

    // The jobs list a page at a time, each once, newest first.
    let pages = rt.block_on(async {
        let mut client = neonav_proto::Remote::new(eval_url.clone(), None)
            .evaluator()
            .await
            .unwrap();
        let mut pages = Vec::new();
        let mut page_token = String::new();
        loop {
            let page = client
                .list_evaluations(ListEvaluationsRequest {
                    page_size: 20,
                    page_token,
                })
                .await
                .unwrap()
                .into_inner();
            pages.push(
                page.evaluations
                    .into_iter()
                    .map(|e| (e.job_id, e.overall.map(|m| m.episodes)))
                    .collect::<Vec<_>>(),
            );
            if page.next_page_token.is_empty() {
                break;
            }
            page_token = page.next_page_token;
        }
        for (request, field) in [
            (
                ListEvaluationsRequest {
                    page_size: 5000,
                    page_token: String::new(),
                },
                "page_size",
            ),
            (
                ListEvaluationsRequest {
                    page_size: 0,
                    page_token: "not-a-token".into(),
                },
                "page_token",
            ),
        ] {
            let err = client.list_evaluations(request).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::InvalidArgument, "{err:?}");
            assert!(err.message().starts_with(field), "{err:?}");
        }
        pages
    });
    assert_eq!(pages.iter().map(Vec::len).collect::<Vec<_>>(), [20, 20, 10]);
    let ids: Vec<&String> = pages.iter().flatten().map(|(id, _)| id).collect();
    let mut sorted = ids.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), EVALUATIONS, "each job once");
    assert!(ids.windows(2).all(|w| w[0] > w[1]), "newest first");
    assert!(
        pages.iter().flatten().all(|(_, n)| *n == Some(2)),
        "{pages:?}"
    );
}
