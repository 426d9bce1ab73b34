//! What can go wrong starting, supervising or measuring the local service.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start the {name}: {source}")]
    Spawn {
        name: String,
        source: std::io::Error,
    },
    #[error("the {name} did not start; see {}", log.display())]
    NotStarted { name: String, log: PathBuf },
    #[error("the {name} exited ({status}); see {}", log.display())]
    Exited {
        name: String,
        status: std::process::ExitStatus,
        log: PathBuf,
    },
    #[error(
        "the learner still runs but has not answered its status for {silent_s} s, so the run \
         is given up (a machine this loaded needs a longer --status-patience); see {}: {source}",
        log.display()
    )]
    LearnerSilent {
        silent_s: u64,
        log: PathBuf,
        source: neonav_proto::CallError,
    },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Call(#[from] neonav_proto::CallError),
    #[error(transparent)]
    Remote(#[from] neonav_proto::RemoteError),
    #[error("the {what} failed: {status}")]
    Status { what: String, status: tonic::Status },
    #[error(transparent)]
    Learner(#[from] neonav_learner::LearnerError),
    #[error(transparent)]
    Dataset(#[from] neonav_env::EnvError),
    #[error(transparent)]
    Model(#[from] neonav_model::ModelError),
    #[error("the benchmark: {0}")]
    Measure(String),
}

pub type Result<T, E = ClusterError> = std::result::Result<T, E>;
