use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EvaluatorError {
    #[error(transparent)]
    Model(#[from] neonav_model::ModelError),
    #[error(transparent)]
    Env(#[from] neonav_env::EnvError),
    #[error("results store {path}: {reason}")]
    Store { path: PathBuf, reason: String },
    #[error("the learner: {0}")]
    Learner(String),
    /// The learner could not be reached or did not answer in time: worth trying again.
    #[error("the learner is unreachable: {0}")]
    Unreachable(String),
    /// The learner lists no checkpoint of that id.
    #[error("the learner has no checkpoint {0:?}")]
    NoCheckpoint(String),
    #[error("checkpoint download: {0}")]
    Download(String),
    #[error("configuration: {0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot serve on {addr}: {reason}")]
    Serve { addr: String, reason: String },
    /// The learner's checkpoint of that name is not the one a job was accepted for.
    #[error(
        "the learner's {id} is another checkpoint now (meta.json sha256 {found}, run {run_id:?}) than the job was accepted for ({expected}); it was replaced, or belongs to another learner run"
    )]
    Replaced {
        id: String,
        expected: String,
        found: String,
        run_id: String,
    },
    /// A job met transient errors for longer than its retry deadline.
    #[error("gave up after {seconds} s of retries; the last error: {cause}")]
    GaveUp { seconds: u64, cause: String },
    #[error("the {0} stopped unexpectedly")]
    Stopped(&'static str),
}

impl EvaluatorError {
    /// A learner answering a call with `status`: unreachable for the codes that say
    /// "not now" (the link, the learner's load or restart), otherwise the learner's answer.
    pub fn from_status(status: &tonic::Status) -> Self {
        use tonic::Code::*;
        let text = format!("{}: {}", status.code(), status.message());
        match status.code() {
            Unavailable | DeadlineExceeded | Unknown | Cancelled | Aborted | ResourceExhausted => {
                Self::Unreachable(text)
            }
            _ => Self::Learner(text),
        }
    }

    /// Whether the job that met this error should be tried again rather than failed.
    pub fn is_transient(&self) -> bool {
        matches!(self, Self::Unreachable(_))
    }
}

pub type Result<T> = std::result::Result<T, EvaluatorError>;
