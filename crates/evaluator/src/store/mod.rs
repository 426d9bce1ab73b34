//! The results store: one SQLite database (through `rusqlite`, SQLite bundled) owned by an
//! actor on its own thread. Jobs and their episodes are written as they happen, so a
//! restarted evaluator keeps its history and resumes an unfinished job where it stopped.
//!
//! This file holds the types and the handle; `actor` the thread and its commands,
//! `queries` every statement, `schema` the tables and their migrations.

mod actor;
mod queries;
mod schema;

use std::collections::BTreeMap;

use neonav_env::episode::EpisodeResult;
use neonav_env::metrics::Metrics;

pub use actor::StoreHandle;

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
    /// The logit a move loses per earlier time it was taken from the same panorama.
    pub revisit_penalty: f32,
    /// Which weights `checkpoint` named when the job was accepted: the learner run and the
    /// SHA-256 of the checkpoint's meta.json (empty in jobs stored before they were kept).
    pub run_id: String,
    pub checkpoint_sha256: String,
}

/// A checkpoint as follow mode tells them apart: its name and its meta.json's SHA-256.
pub type CheckpointKey = (String, String);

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
            closest_actions: None,
            trace: Vec::new(),
        }
    }
}

/// A job and its stored episodes.
pub type JobWithRows = (Job, Vec<Row>);

/// A job and the metrics of its stored episodes per scene, aggregated by the database.
pub type JobWithMetrics = (Job, BTreeMap<String, Metrics>);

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
