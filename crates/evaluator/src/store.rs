//! The results store: one SQLite database (through `rusqlite`, SQLite bundled) owned by an
//! actor on its own thread. Jobs and their episodes are written as they happen, so a
//! restarted evaluator keeps its history and resumes an unfinished job where it stopped.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use neonav_env::episode::EpisodeResult;
use neonav_env::metrics::Metrics;
use rusqlite::{Connection, OptionalExtension, params};
use tokio::sync::{mpsc, oneshot};

use crate::error::{EvaluatorError, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Queued,
    Running,
    Done,
    Failed,
}

impl State {
    pub fn code(self) -> i64 {
        match self {
            State::Queued => 1,
            State::Running => 2,
            State::Done => 3,
            State::Failed => 4,
        }
    }
    fn from_code(c: i64) -> Option<State> {
        match c {
            1 => Some(State::Queued),
            2 => Some(State::Running),
            3 => Some(State::Done),
            4 => Some(State::Failed),
            _ => None,
        }
    }
    pub fn finished(self) -> bool {
        matches!(self, State::Done | State::Failed)
    }
}

/// What was asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct JobSpec {
    pub checkpoint: String,
    pub split: String,
    pub tasks: u32,
    pub seed: u64,
    pub greedy: bool,
    /// The target checker's probability above which the agent stops.
    pub stop_threshold: f32,
}

/// A job as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    pub id: String,
    pub spec: JobSpec,
    pub state: State,
    pub step: u64,
    pub variant: String,
    pub episodes_total: u32,
    pub episodes_done: u32,
    pub error: String,
    pub created: i64,
}

/// One stored episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub scene: String,
    pub task: u32,
    pub success: bool,
    pub spl: f64,
    pub collisions: u32,
    pub actions: u32,
    pub shortest: u32,
}

impl From<&EpisodeResult> for Row {
    fn from(r: &EpisodeResult) -> Self {
        Row {
            scene: r.scene.clone(),
            task: r.task,
            success: r.success,
            spl: r.spl,
            collisions: r.collisions,
            actions: r.actions,
            shortest: r.shortest_actions,
        }
    }
}

impl Row {
    /// As an episode result (without its trace), for the shared metrics code.
    pub fn to_result(&self) -> EpisodeResult {
        EpisodeResult {
            scene: self.scene.clone(),
            task: self.task,
            success: self.success,
            spl: self.spl,
            collisions: self.collisions,
            actions: self.actions,
            shortest_actions: self.shortest,
            stopped: self.success,
            final_view: 0,
            trace: Vec::new(),
        }
    }
}

/// A job and its stored episodes.
pub type JobWithRows = (Job, Vec<Row>);

/// A job and the metrics of its stored episodes per scene, aggregated by the database.
pub type JobWithMetrics = (Job, BTreeMap<String, Metrics>);

enum Command {
    Create(JobSpec, oneshot::Sender<Result<Job>>),
    Started {
        id: String,
        step: u64,
        variant: String,
        total: u32,
        reply: oneshot::Sender<Result<()>>,
    },
    Finish {
        id: String,
        state: State,
        error: String,
        reply: oneshot::Sender<Result<()>>,
    },
    AddRows(String, Vec<Row>, oneshot::Sender<Result<()>>),
    Get(String, oneshot::Sender<Result<Option<JobWithRows>>>),
    Job(String, oneshot::Sender<Result<Option<Job>>>),
    List(oneshot::Sender<Result<Vec<Job>>>),
    Page {
        before: Option<i64>,
        size: usize,
        reply: oneshot::Sender<Result<JobPage>>,
    },
    Unfinished(oneshot::Sender<Result<Vec<Job>>>),
    Evaluated(oneshot::Sender<Result<BTreeSet<String>>>),
}

#[derive(Clone)]
pub struct StoreHandle {
    tx: mpsc::Sender<Command>,
}

fn db_err(path: &Path) -> impl Fn(rusqlite::Error) -> EvaluatorError + '_ {
    move |e| EvaluatorError::Store {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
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
CREATE TABLE IF NOT EXISTS episodes (
    job TEXT NOT NULL,
    scene TEXT NOT NULL,
    task INTEGER NOT NULL,
    success INTEGER NOT NULL,
    spl REAL NOT NULL,
    collisions INTEGER NOT NULL,
    actions INTEGER NOT NULL,
    shortest INTEGER NOT NULL,
    PRIMARY KEY (job, scene, task)
);
";

/// Per (job, scene) sums of the episode rows, kept up to date with every chunk of rows
/// stored, so that listing jobs reads one row per scene instead of every episode.
const SUMMARIES: &str = "
CREATE TABLE scene_summaries (
    job TEXT NOT NULL,
    scene TEXT NOT NULL,
    episodes INTEGER NOT NULL,
    success REAL NOT NULL,
    spl REAL NOT NULL,
    collisions REAL NOT NULL,
    PRIMARY KEY (job, scene)
);
";

/// Recomputes the summary of one (job, scene) from its rows.
const RESUMMARISE: &str = "INSERT OR REPLACE INTO scene_summaries (job, scene, episodes, success, spl, collisions) SELECT job, scene, COUNT(*), SUM(success), SUM(spl), SUM(collisions) FROM episodes WHERE job = ?1 AND scene = ?2 GROUP BY job, scene";

/// Creates the summaries table of a store that predates it, from the rows it holds.
fn add_summaries(conn: &Connection) -> rusqlite::Result<()> {
    let present: i64 = conn.query_row(
        "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'scene_summaries'",
        [],
        |r| r.get(0),
    )?;
    if present == 0 {
        conn.execute_batch(SUMMARIES)?;
        let built = conn.execute(
            "INSERT INTO scene_summaries (job, scene, episodes, success, spl, collisions) SELECT job, scene, COUNT(*), SUM(success), SUM(spl), SUM(collisions) FROM episodes GROUP BY job, scene",
            [],
        )?;
        tracing::debug!(summaries = built, "results store: scene summaries built");
    }
    Ok(())
}

/// The most jobs one page of a listing holds, and how many a page holds when the caller
/// does not say.
pub const MAX_PAGE_SIZE: usize = 1000;
pub const DEFAULT_PAGE_SIZE: usize = 100;

/// One page of jobs, newest first, and where the next page starts (`None` after the last).
#[derive(Debug, Clone, PartialEq)]
pub struct JobPage {
    pub jobs: Vec<JobWithMetrics>,
    pub next: Option<i64>,
}

/// Columns added after the first schema (`SCHEMA`), with the definition that gives a store
/// written before them its old behaviour (0.5 is `DEFAULT_STOP_THRESHOLD`, the only
/// threshold there was). A new store gets them the same way.
const ADDED_JOB_COLUMNS: [(&str, &str); 1] = [("stop_threshold", "REAL NOT NULL DEFAULT 0.5")];

/// Adds to the `jobs` table the columns it lacks.
fn add_missing_columns(conn: &Connection) -> rusqlite::Result<()> {
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info('jobs')")?;
    let present = stmt
        .query_map([], |r| r.get::<_, String>(0))?
        .collect::<rusqlite::Result<BTreeSet<String>>>()?;
    for (name, definition) in ADDED_JOB_COLUMNS {
        if !present.contains(name) {
            conn.execute_batch(&format!("ALTER TABLE jobs ADD COLUMN {name} {definition}"))?;
            tracing::debug!(column = name, "results store: column added");
        }
    }
    Ok(())
}

const JOB_COLUMNS: &str = "id, checkpoint, split, tasks, seed, greedy, state, step, variant, total, error, created, (SELECT COALESCE(SUM(episodes), 0) FROM scene_summaries s WHERE s.job = jobs.id), stop_threshold, seq";

fn job_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Job> {
    Ok(Job {
        id: r.get(0)?,
        spec: JobSpec {
            checkpoint: r.get(1)?,
            split: r.get(2)?,
            tasks: r.get(3)?,
            seed: r.get::<_, i64>(4)? as u64,
            greedy: r.get::<_, i64>(5)? != 0,
            stop_threshold: r.get::<_, f64>(13)? as f32,
        },
        state: {
            let code: i64 = r.get(6)?;
            // A code this build does not know (a store written by another version, or
            // edited by hand) is an error naming it, never a job silently read as failed.
            State::from_code(code).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    6,
                    rusqlite::types::Type::Integer,
                    format!("jobs.state: unknown state code {code}").into(),
                )
            })?
        },
        step: r.get::<_, i64>(7)? as u64,
        variant: r.get(8)?,
        episodes_total: r.get(9)?,
        error: r.get(10)?,
        created: r.get(11)?,
        episodes_done: r.get(12)?,
    })
}

struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    fn create(&mut self, spec: JobSpec) -> rusqlite::Result<Job> {
        let next: i64 =
            self.conn
                .query_row("SELECT COALESCE(MAX(seq), 0) + 1 FROM jobs", [], |r| {
                    r.get(0)
                })?;
        let id = format!("eval-{next:06}");
        let created = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs() as i64)
            .unwrap_or(0);
        self.conn.execute(
            "INSERT INTO jobs (id, checkpoint, split, tasks, seed, greedy, state, created, stop_threshold) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            params![id, spec.checkpoint, spec.split, spec.tasks, spec.seed as i64, spec.greedy as i64, State::Queued.code(), created, f64::from(spec.stop_threshold)],
        )?;
        self.job(&id)?.ok_or(rusqlite::Error::QueryReturnedNoRows)
    }

    fn job(&self, id: &str) -> rusqlite::Result<Option<Job>> {
        self.conn
            .query_row(
                &format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1"),
                [id],
                job_from_row,
            )
            .optional()
    }

    fn get(&self, id: &str) -> rusqlite::Result<Option<JobWithRows>> {
        let Some(job) = self.job(id)? else {
            return Ok(None);
        };
        let mut stmt = self.conn.prepare(
            "SELECT scene, task, success, spl, collisions, actions, shortest FROM episodes WHERE job = ?1 ORDER BY scene, task",
        )?;
        let rows = stmt
            .query_map([id], |r| {
                Ok(Row {
                    scene: r.get(0)?,
                    task: r.get(1)?,
                    success: r.get::<_, i64>(2)? != 0,
                    spl: r.get(3)?,
                    collisions: r.get(4)?,
                    actions: r.get(5)?,
                    shortest: r.get(6)?,
                })
            })?
            .collect::<rusqlite::Result<Vec<_>>>()?;
        Ok(Some((job, rows)))
    }

    fn jobs(&self, filter: &str) -> rusqlite::Result<Vec<Job>> {
        let mut stmt = self.conn.prepare(&format!(
            "SELECT {JOB_COLUMNS} FROM jobs {filter} ORDER BY seq DESC"
        ))?;
        stmt.query_map([], job_from_row)?.collect()
    }

    /// One job's per-scene metrics, from its summaries.
    fn scene_metrics(&self, job: &str) -> rusqlite::Result<BTreeMap<String, Metrics>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT scene, episodes, success, spl, collisions FROM scene_summaries WHERE job = ?1",
        )?;
        stmt.query_map([job], |r| {
            let episodes = r.get::<_, i64>(1)?.max(0) as usize;
            let mean = |sum: f64| sum / episodes.max(1) as f64;
            Ok((
                r.get::<_, String>(0)?,
                Metrics {
                    episodes,
                    success: mean(r.get(2)?),
                    spl: mean(r.get(3)?),
                    collisions: mean(r.get(4)?),
                },
            ))
        })?
        .collect()
    }

    /// Up to `size` jobs older than `before` (a job's `seq`; `None`: from the newest),
    /// newest first, with their per-scene metrics.
    fn page(&self, before: Option<i64>, size: usize) -> rusqlite::Result<JobPage> {
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE seq < ?1 ORDER BY seq DESC LIMIT ?2"
        ))?;
        let mut rows: Vec<(Job, i64)> = stmt
            .query_map(params![before.unwrap_or(i64::MAX), size as i64 + 1], |r| {
                Ok((job_from_row(r)?, r.get::<_, i64>(14)?))
            })?
            .collect::<rusqlite::Result<_>>()?;
        let next = (rows.len() > size).then(|| rows[size - 1].1);
        rows.truncate(size);
        let jobs = rows
            .into_iter()
            .map(|(job, _)| {
                let scenes = self.scene_metrics(&job.id)?;
                Ok((job, scenes))
            })
            .collect::<rusqlite::Result<_>>()?;
        Ok(JobPage { jobs, next })
    }

    fn add_rows(&mut self, id: &str, rows: &[Row]) -> rusqlite::Result<()> {
        let tx = self.conn.transaction()?;
        {
            let mut stmt = tx.prepare(
                "INSERT OR REPLACE INTO episodes (job, scene, task, success, spl, collisions, actions, shortest) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )?;
            for r in rows {
                stmt.execute(params![
                    id,
                    r.scene,
                    r.task,
                    r.success as i64,
                    r.spl,
                    r.collisions,
                    r.actions,
                    r.shortest
                ])?;
            }
            // A resumed job may store a chunk again; recomputing keeps the sums exact.
            let scenes: BTreeSet<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
            let mut resummarise = tx.prepare(RESUMMARISE)?;
            for scene in scenes {
                resummarise.execute(params![id, scene])?;
            }
        }
        tx.commit()
    }

    fn handle(&mut self, command: Command) {
        let path = self.path.clone();
        let err = db_err(&path);
        match command {
            Command::Create(spec, reply) => {
                let _ = reply.send(self.create(spec).map_err(err));
            }
            Command::Started {
                id,
                step,
                variant,
                total,
                reply,
            } => {
                let r = self.conn.execute(
                    "UPDATE jobs SET state = ?2, step = ?3, variant = ?4, total = ?5 WHERE id = ?1",
                    params![id, State::Running.code(), step as i64, variant, total],
                );
                let _ = reply.send(r.map(|_| ()).map_err(err));
            }
            Command::Finish {
                id,
                state,
                error,
                reply,
            } => {
                let r = self.conn.execute(
                    "UPDATE jobs SET state = ?2, error = ?3 WHERE id = ?1",
                    params![id, state.code(), error],
                );
                let _ = reply.send(r.map(|_| ()).map_err(err));
            }
            Command::AddRows(id, rows, reply) => {
                let _ = reply.send(self.add_rows(&id, &rows).map_err(err));
            }
            Command::Get(id, reply) => {
                let _ = reply.send(self.get(&id).map_err(err));
            }
            Command::Job(id, reply) => {
                let _ = reply.send(self.job(&id).map_err(err));
            }
            Command::List(reply) => {
                let _ = reply.send(self.jobs("").map_err(err));
            }
            Command::Page {
                before,
                size,
                reply,
            } => {
                let _ = reply.send(self.page(before, size).map_err(err));
            }
            Command::Unfinished(reply) => {
                let _ = reply.send(
                    self.jobs(&format!(
                        "WHERE state IN ({}, {})",
                        State::Queued.code(),
                        State::Running.code()
                    ))
                    .map(|mut v| {
                        v.reverse();
                        v
                    })
                    .map_err(err),
                );
            }
            Command::Evaluated(reply) => {
                let r = self.jobs("").map(|jobs| {
                    jobs.into_iter()
                        .map(|j| j.spec.checkpoint)
                        .collect::<BTreeSet<_>>()
                });
                let _ = reply.send(r.map_err(err));
            }
        }
    }
}

impl StoreHandle {
    /// Opens (or creates) the database at `path` and starts its thread.
    pub fn open(path: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| EvaluatorError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let conn = Connection::open(path).map_err(db_err(path))?;
        conn.execute_batch("PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;")
            .map_err(db_err(path))?;
        conn.execute_batch(SCHEMA).map_err(db_err(path))?;
        add_missing_columns(&conn).map_err(db_err(path))?;
        add_summaries(&conn).map_err(db_err(path))?;
        let mut store = Store {
            conn,
            path: path.to_path_buf(),
        };
        let (tx, mut rx) = mpsc::channel::<Command>(64);
        std::thread::Builder::new()
            .name("results-store".into())
            .spawn(move || {
                while let Some(command) = rx.blocking_recv() {
                    store.handle(command);
                }
            })
            .map_err(|source| EvaluatorError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self { tx })
    }

    async fn ask<T>(&self, make: impl FnOnce(oneshot::Sender<Result<T>>) -> Command) -> Result<T> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(make(reply))
            .await
            .map_err(|_| EvaluatorError::Stopped("results store"))?;
        rx.await
            .map_err(|_| EvaluatorError::Stopped("results store"))?
    }

    fn ask_blocking<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<Result<T>>) -> Command,
    ) -> Result<T> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .blocking_send(make(reply))
            .map_err(|_| EvaluatorError::Stopped("results store"))?;
        rx.blocking_recv()
            .map_err(|_| EvaluatorError::Stopped("results store"))?
    }

    pub async fn create(&self, spec: JobSpec) -> Result<Job> {
        self.ask(|r| Command::Create(spec, r)).await
    }
    pub async fn started(&self, id: &str, step: u64, variant: &str, total: u32) -> Result<()> {
        self.ask(|reply| Command::Started {
            id: id.into(),
            step,
            variant: variant.into(),
            total,
            reply,
        })
        .await
    }
    pub async fn finish(&self, id: &str, state: State, error: &str) -> Result<()> {
        self.ask(|reply| Command::Finish {
            id: id.into(),
            state,
            error: error.into(),
            reply,
        })
        .await
    }
    /// From the episode threads.
    pub fn add_rows_blocking(&self, id: &str, rows: Vec<Row>) -> Result<()> {
        self.ask_blocking(|r| Command::AddRows(id.into(), rows, r))
    }
    pub async fn get(&self, id: &str) -> Result<Option<JobWithRows>> {
        self.ask(|r| Command::Get(id.into(), r)).await
    }
    /// A job without its episodes (progress, state).
    pub async fn job(&self, id: &str) -> Result<Option<Job>> {
        self.ask(|r| Command::Job(id.into(), r)).await
    }
    pub fn get_blocking(&self, id: &str) -> Result<Option<JobWithRows>> {
        self.ask_blocking(|r| Command::Get(id.into(), r))
    }
    pub async fn list(&self) -> Result<Vec<Job>> {
        self.ask(Command::List).await
    }
    /// Up to `size` jobs (at most [`MAX_PAGE_SIZE`]) older than the job with sequence
    /// number `before` (`None`: from the newest), newest first, each with its per-scene
    /// metrics from the stored summaries (no episode rows are read).
    pub async fn page(&self, before: Option<i64>, size: usize) -> Result<JobPage> {
        let size = size.clamp(1, MAX_PAGE_SIZE);
        self.ask(|reply| Command::Page {
            before,
            size,
            reply,
        })
        .await
    }
    /// Queued and running jobs, oldest first.
    pub async fn unfinished(&self) -> Result<Vec<Job>> {
        self.ask(Command::Unfinished).await
    }
    /// Checkpoint ids that have a job.
    pub async fn evaluated(&self) -> Result<BTreeSet<String>> {
        self.ask(Command::Evaluated).await
    }
}
