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
    #[error("the {0} stopped unexpectedly")]
    Stopped(&'static str),
}

pub type Result<T> = std::result::Result<T, EvaluatorError>;
