//! Jobs the evaluator runs from its own store, with no learner to reach: one the evaluator
//! did not finish (it was killed) resumes when it starts again, with the episodes already
//! stored kept; one whose checkpoint it has no copy of tries again behind the others and
//! fails at its retry deadline, holding none of them up.

use std::path::{Path, PathBuf};
use std::time::Duration;

use burn::tensor::Device;
use neonav_evaluator::store::{Job, JobSpec, Row, State, StoreHandle};
use neonav_evaluator::{EvaluatorConfig, serve};
use neonav_model::checkpoint;
use neonav_model::config::{LossConfig, NetworkConfig};
use neonav_model::training::trainer::{OptimConfig, Trainer};

/// A tiny checkpoint copied into the evaluator's store as a job pins it: under its
/// meta.json's SHA-256. Returns its id and that hash.
fn pinned_copy(store: &Path) -> (String, String) {
    let trainer = Trainer::new(
        NetworkConfig::preset("tiny").unwrap(),
        LossConfig::new(),
        OptimConfig::default(),
        &Device::flex().autodiff(),
    )
    .unwrap();
    let scratch = tempfile::tempdir().unwrap();
    let ckpt = checkpoint::save(scratch.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    let sha = checkpoint::sha256_hex(&std::fs::read(ckpt.join(checkpoint::META)).unwrap());
    let copies = store.join("checkpoints");
    std::fs::create_dir_all(&copies).unwrap();
    std::fs::rename(&ckpt, copies.join(&sha)).unwrap();
    (
        ckpt.file_name().unwrap().to_string_lossy().into_owned(),
        sha,
    )
}

fn spec(checkpoint: &str, sha: &str, tasks: u32) -> JobSpec {
    JobSpec {
        checkpoint: checkpoint.into(),
        split: "test".into(),
        tasks,
        seed: 3,
        greedy: false,
        stop_threshold: neonav_model::acting::agent::DEFAULT_STOP_THRESHOLD,
        revisit_penalty: neonav_model::acting::agent::DEFAULT_REVISIT_PENALTY,
        run_id: "run-a".into(),
        checkpoint_sha256: sha.into(),
    }
}

/// An evaluator on `store` whose learner address answers nothing; stop it with the sender.
fn evaluator(
    data: &Path,
    store: &Path,
    retry_deadline: Duration,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<neonav_evaluator::Result<()>>,
) {
    let config = EvaluatorConfig {
        learner: "http://127.0.0.1:9".into(),
        token: None,
        tls: None,
        learner_tls_ca: None,
        data: data.to_path_buf(),
        store: store.to_path_buf(),
        follow: None,
        retry_deadline,
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        serve(config, listener, Device::flex(), async {
            let _ = stopped.await;
        })
        .await
    });
    (stop, server)
}

async fn wait_until_finished(store: &StoreHandle, id: &str) -> (Job, Vec<Row>) {
    for _ in 0..600 {
        let (job, rows) = store.get(id).await.unwrap().unwrap();
        if job.state.finished() {
            return (job, rows);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("job {id} did not finish");
}

fn tiny_data() -> (tempfile::TempDir, PathBuf) {
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), 30).unwrap();
    let path = data.path().to_path_buf();
    (data, path)
}

/// A job interrupted half-way, then resumed by a new evaluator on the same store: one
/// story, whose second half reads what the first stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interrupted_job_resumes_with_its_stored_episodes() {
    let (_data, data) = tiny_data();
    let store_dir = tempfile::tempdir().unwrap();
    let (id, sha) = pinned_copy(store_dir.path());

    // The state a killed evaluator leaves: a running job with some episodes stored.
    let tasks =
        neonav_env::io::read_json::<neonav_env::tasks::TaskFile>(&data.join("tasks/test.json"))
            .unwrap()
            .tasks;
    let db = store_dir.path().join("results.sqlite");
    {
        let store = StoreHandle::open(&db).unwrap();
        let job = store.create(spec(&id, &sha, 20)).await.unwrap();
        store.started(&job.id, 0, "ours", 20).await.unwrap();
        // A marker no real episode produces proves these rows were kept, not recomputed.
        let rows: Vec<Row> = tasks[..5]
            .iter()
            .map(|t| Row {
                scene: t.scene.clone(),
                task: t.id,
                success: false,
                spl: 0.0,
                collisions: 999,
                actions: 1,
                shortest: 1,
            })
            .collect();
        let store2 = store.clone();
        let job_id = job.id.clone();
        tokio::task::spawn_blocking(move || store2.add_rows_blocking(&job_id, rows))
            .await
            .unwrap()
            .unwrap();
    }

    let (stop, server) = evaluator(&data, store_dir.path(), Duration::from_secs(60));
    let store = StoreHandle::open(&db).unwrap();
    let (job, rows) = wait_until_finished(&store, "eval-000001").await;
    assert_eq!(job.state, State::Done, "{}", job.error);
    assert_eq!(rows.len(), 20);
    assert_eq!(rows.iter().filter(|r| r.collisions == 999).count(), 5);
    let _ = stop.send(());
    server.await.unwrap().unwrap();
}

/// The first job names a checkpoint the store has no copy of, and the learner cannot be
/// reached; the second's copy is there. The second finishes while the first is still
/// trying, and the first fails at its deadline with the cause.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_waiting_on_the_learner_holds_no_other_and_gives_up_at_its_deadline() {
    let (_data, data) = tiny_data();
    let store_dir = tempfile::tempdir().unwrap();
    let (id, sha) = pinned_copy(store_dir.path());
    let db = store_dir.path().join("results.sqlite");
    {
        let store = StoreHandle::open(&db).unwrap();
        let missing = "ab".repeat(32);
        store
            .create(spec("step-0000000099", &missing, 5))
            .await
            .unwrap();
        store.create(spec(&id, &sha, 5)).await.unwrap();
    }
    let deadline = Duration::from_secs(4);
    let started = std::time::Instant::now();
    let (stop, server) = evaluator(&data, store_dir.path(), deadline);
    let store = StoreHandle::open(&db).unwrap();
    let (second, rows) = wait_until_finished(&store, "eval-000002").await;
    assert_eq!(second.state, State::Done, "{}", second.error);
    assert_eq!(rows.len(), 5);
    let (first, _) = store.get("eval-000001").await.unwrap().unwrap();
    assert!(
        !first.state.finished(),
        "the second job ran while the first was still trying: {first:?}"
    );
    let (first, _) = wait_until_finished(&store, "eval-000001").await;
    assert_eq!(first.state, State::Failed);
    assert!(
        first.error.contains("gave up") && first.error.contains("unreachable"),
        "{}",
        first.error
    );
    assert!(
        started.elapsed() >= deadline - Duration::from_secs(2),
        "not before its deadline"
    );
    let _ = stop.send(());
    server.await.unwrap().unwrap();
}
