//! The store's actor: a thread that owns the connection and answers commands one at a
//! time, in the order they came, each with its own reply channel. Async callers await the
//! reply; the episode threads block on it.

use std::collections::BTreeSet;
use std::path::Path;

use tokio::sync::{mpsc, oneshot};

use super::queries::Store;
use super::schema;
use super::{CheckpointKey, Job, JobPage, JobSpec, JobWithRows, MAX_PAGE_SIZE, Row, State};
use crate::error::{EvaluatorError, Result};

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
    Evaluated(oneshot::Sender<Result<BTreeSet<CheckpointKey>>>),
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

impl Store {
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
                let _ = reply.send(self.started(&id, step, &variant, total).map_err(err));
            }
            Command::Finish {
                id,
                state,
                error,
                reply,
            } => {
                let _ = reply.send(self.finish(&id, state, &error).map_err(err));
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
                let _ = reply.send(self.all_jobs().map_err(err));
            }
            Command::Page {
                before,
                size,
                reply,
            } => {
                let _ = reply.send(self.page(before, size).map_err(err));
            }
            Command::Unfinished(reply) => {
                let _ = reply.send(self.unfinished_jobs().map_err(err));
            }
            Command::Evaluated(reply) => {
                let _ = reply.send(self.evaluated_checkpoints().map_err(err));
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
        let conn = schema::open(path).map_err(db_err(path))?;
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
    /// The checkpoints (name, meta.json hash) that have a job.
    pub async fn evaluated(&self) -> Result<BTreeSet<CheckpointKey>> {
        self.ask(Command::Evaluated).await
    }
}
