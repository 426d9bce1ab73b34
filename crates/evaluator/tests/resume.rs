//! A job the evaluator did not finish (it was killed) resumes when it starts again: the
//! episodes already stored are kept, only the missing ones run.

use std::time::Duration;

use burn::tensor::Device;
use neonav_evaluator::store::{JobSpec, Row, State, StoreHandle};
use neonav_evaluator::{EvaluatorConfig, serve};
use neonav_model::checkpoint;
use neonav_model::config::{LossConfig, NetworkConfig};
use neonav_model::training::trainer::{OptimConfig, Trainer};

/// A job interrupted half-way, then resumed by a new evaluator on the same store: one
/// story, whose second half reads what the first stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interrupted_job_resumes_with_its_stored_episodes() {
    let data = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(data.path(), 30).unwrap();
    let store_dir = tempfile::tempdir().unwrap();
    // The checkpoint is already in the evaluator's store, so no learner is needed.
    let trainer = Trainer::new(
        NetworkConfig::preset("tiny").unwrap(),
        LossConfig::new(),
        OptimConfig::default(),
        &Device::flex().autodiff(),
    )
    .unwrap();
    let ckpt = checkpoint::save(
        &store_dir.path().join("checkpoints"),
        &trainer,
        "tiny",
        serde_json::json!({}),
    )
    .unwrap();
    let id = ckpt.file_name().unwrap().to_string_lossy().into_owned();

    // The state a killed evaluator leaves: a running job with some episodes stored.
    let tasks = neonav_env::io::read_json::<neonav_env::tasks::TaskFile>(
        &data.path().join("tasks/test.json"),
    )
    .unwrap()
    .tasks;
    let db = store_dir.path().join("results.sqlite");
    {
        let store = StoreHandle::open(&db).unwrap();
        let job = store
            .create(JobSpec {
                checkpoint: id.clone(),
                split: "test".into(),
                tasks: 20,
                seed: 3,
                greedy: false,
                stop_threshold: neonav_model::acting::agent::DEFAULT_STOP_THRESHOLD,
            })
            .await
            .unwrap();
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

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let config = EvaluatorConfig {
        learner: "http://127.0.0.1:9".into(),
        token: None,
        tls: None,
        learner_tls_ca: None,
        data: data.path().to_path_buf(),
        store: store_dir.path().to_path_buf(),
        follow: None,
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(config, listener, Device::flex(), async {
        let _ = stopped.await;
    }));
    let store = StoreHandle::open(&db).unwrap();
    let mut waited = 0;
    let (job, rows) = loop {
        let (job, rows) = store.get("eval-000001").await.unwrap().unwrap();
        if job.state.finished() {
            break (job, rows);
        }
        waited += 1;
        assert!(waited < 600, "the job did not finish: {job:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(job.state, State::Done, "{}", job.error);
    assert_eq!(rows.len(), 20);
    assert_eq!(rows.iter().filter(|r| r.collisions == 999).count(), 5);
    let _ = stop.send(());
    server.await.unwrap().unwrap();
}
