//! The results store's listing reads per-scene summaries kept beside the episode rows; its
//! figures must be the ones computed from the rows themselves, page after page, whatever
//! order the rows came in and however often a chunk was stored again.

use neonav_env::metrics::{Metrics, Summary};
use neonav_evaluator::store::{JobSpec, Row, StoreHandle};

fn spec(checkpoint: &str) -> JobSpec {
    JobSpec {
        checkpoint: checkpoint.into(),
        split: "test".into(),
        tasks: 10,
        seed: 0,
        greedy: false,
        stop_threshold: neonav_model::acting::agent::DEFAULT_STOP_THRESHOLD,
        revisit_penalty: neonav_model::acting::agent::DEFAULT_REVISIT_PENALTY,
        run_id: String::new(),
        checkpoint_sha256: String::new(),
    }
}

fn row(scene: &str, task: u32, success: bool, spl: f64, collisions: u32) -> Row {
    Row {
        scene: scene.into(),
        task,
        success,
        spl,
        collisions,
        actions: 9,
        shortest: 4,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listed_metrics_equal_those_of_the_stored_rows() {
    let dir = tempfile::tempdir().unwrap();
    let store = StoreHandle::open(&dir.path().join("results.sqlite")).unwrap();
    let first = store.create(spec("step-0000000100")).await.unwrap();
    let second = store.create(spec("step-0000000200")).await.unwrap();
    let empty = store.create(spec("step-0000000300")).await.unwrap();
    let rows = vec![
        vec![
            row("test_000", 0, true, 0.8, 0),
            row("test_000", 1, false, 0.0, 3),
            row("test_001", 2, true, 0.45, 1),
        ],
        vec![
            row("test_001", 0, false, 0.0, 7),
            row("test_002", 1, true, 1.0 / 3.0, 2),
        ],
    ];
    for (job, rows) in [&first, &second].into_iter().zip(rows) {
        let (store, id) = (store.clone(), job.id.clone());
        tokio::task::spawn_blocking(move || store.add_rows_blocking(&id, rows))
            .await
            .unwrap()
            .unwrap();
    }

    // A resumed job stores a chunk again: the summaries must not count it twice.
    let (again, id) = (store.clone(), first.id.clone());
    tokio::task::spawn_blocking(move || {
        again.add_rows_blocking(&id, vec![row("test_000", 1, false, 0.0, 3)])
    })
    .await
    .unwrap()
    .unwrap();

    let page = store.page(None, 100).await.unwrap();
    assert_eq!(page.next, None);
    let listed = page.jobs;
    let ids: Vec<&str> = listed.iter().map(|(job, _)| job.id.as_str()).collect();
    assert_eq!(ids, [&empty.id, &second.id, &first.id], "newest first");
    for (job, per_scene) in &listed {
        let (_, rows) = store.get(&job.id).await.unwrap().unwrap();
        let results: Vec<_> = rows.iter().map(Row::to_result).collect();
        let expected = Summary::of(&results);
        assert_eq!(
            per_scene.keys().collect::<Vec<_>>(),
            expected.per_scene.keys().collect::<Vec<_>>()
        );
        for (scene, m) in per_scene {
            let e = expected.per_scene[scene];
            assert_eq!(m.episodes, e.episodes, "{} {scene}", job.id);
            for (got, want) in [
                (m.success, e.success),
                (m.spl, e.spl),
                (m.collisions, e.collisions),
            ] {
                assert!(
                    (got - want).abs() < 1e-12,
                    "{} {scene}: {got} vs {want}",
                    job.id
                );
            }
        }
        let overall = Metrics::pooled(per_scene.values());
        assert_eq!(overall.episodes, expected.overall.episodes);
        assert!((overall.spl - expected.overall.spl).abs() < 1e-12);
        assert!((overall.success - expected.overall.success).abs() < 1e-12);
        assert_eq!(job.episodes_done as usize, rows.len());
    }
    assert!(
        listed[0].1.is_empty(),
        "a job without episodes lists no scenes"
    );
    assert_eq!(listed[2].1["test_000"].collisions, 1.5);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_written_before_the_stop_threshold_reads_its_jobs_at_the_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.sqlite");
    {
        // The jobs table as the first schema had it.
        let conn = rusqlite::Connection::open(&path).unwrap();
        conn.execute_batch(
            "CREATE TABLE jobs (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                id TEXT NOT NULL UNIQUE,
                checkpoint TEXT NOT NULL,
                split TEXT NOT NULL,
                tasks INTEGER NOT NULL,
                seed INTEGER NOT NULL,
                greedy INTEGER NOT NULL,
                state INTEGER NOT NULL,
                step INTEGER NOT NULL DEFAULT 0,
                variant TEXT NOT NULL DEFAULT '',
                total INTEGER NOT NULL DEFAULT 0,
                error TEXT NOT NULL DEFAULT '',
                created INTEGER NOT NULL
            );
            INSERT INTO jobs (id, checkpoint, split, tasks, seed, greedy, state, created)
                VALUES ('eval-000001', 'step-0000000100', 'test', 10, 0, 0, 3, 0);",
        )
        .unwrap();
    }
    let store = StoreHandle::open(&path).unwrap();
    let old = store.job("eval-000001").await.unwrap().unwrap();
    assert_eq!(
        old.spec.stop_threshold,
        neonav_model::acting::agent::DEFAULT_STOP_THRESHOLD
    );
    assert_eq!(old.spec.revisit_penalty, 0.0);
    let mut asked = spec("step-0000000200");
    asked.stop_threshold = 0.3;
    asked.revisit_penalty = 1.5;
    let new = store.create(asked.clone()).await.unwrap();
    assert_eq!(new.id, "eval-000002");
    assert_eq!(new.spec, asked);
    drop(store);
    // Opening again finds the column and leaves the rows as they are.
    let store = StoreHandle::open(&path).unwrap();
    assert_eq!(store.job(&new.id).await.unwrap().unwrap().spec, asked);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_list_a_page_at_a_time_newest_first() {
    let dir = tempfile::tempdir().unwrap();
    let store = StoreHandle::open(&dir.path().join("results.sqlite")).unwrap();
    let mut ids = Vec::new();
    for i in 0..5 {
        ids.push(
            store
                .create(spec(&format!("step-{i:010}")))
                .await
                .unwrap()
                .id,
        );
    }
    ids.reverse();
    let mut seen = Vec::new();
    let mut before = None;
    let mut pages = 0;
    loop {
        let page = store.page(before, 2).await.unwrap();
        assert!(page.jobs.len() <= 2);
        seen.extend(page.jobs.into_iter().map(|(job, _)| job.id));
        pages += 1;
        match page.next {
            Some(next) => before = Some(next),
            None => break,
        }
    }
    assert_eq!((seen, pages), (ids, 3));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_written_before_the_summaries_gets_them_from_its_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.sqlite");
    {
        let store = StoreHandle::open(&path).unwrap();
        let job = store.create(spec("step-0000000100")).await.unwrap();
        let rows = vec![
            row("test_000", 0, true, 0.5, 2),
            row("test_000", 1, false, 0.0, 4),
        ];
        tokio::task::spawn_blocking(move || store.add_rows_blocking(&job.id, rows))
            .await
            .unwrap()
            .unwrap();
    }
    rusqlite::Connection::open(&path)
        .unwrap()
        .execute_batch("DROP TABLE scene_summaries")
        .unwrap();
    let store = StoreHandle::open(&path).unwrap();
    let listed = store.page(None, 10).await.unwrap().jobs;
    let (job, per_scene) = &listed[0];
    assert_eq!(job.episodes_done, 2);
    let m = per_scene["test_000"];
    assert_eq!(
        (m.episodes, m.success, m.spl, m.collisions),
        (2, 0.5, 0.25, 3.0)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_state_code_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.sqlite");
    let job = {
        let store = StoreHandle::open(&path).unwrap();
        store.create(spec("step-0000000100")).await.unwrap()
    };
    rusqlite::Connection::open(&path)
        .unwrap()
        .execute("UPDATE jobs SET state = 9 WHERE id = ?1", [&job.id])
        .unwrap();
    let store = StoreHandle::open(&path).unwrap();
    let err = store.job(&job.id).await.unwrap_err().to_string();
    assert!(err.contains("unknown state code 9"), "{err}");
}
