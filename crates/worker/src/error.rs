#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Model(#[from] neonav_model::ModelError),
    #[error(transparent)]
    Env(#[from] neonav_env::EnvError),
    #[error("configuration: {0}")]
    Config(String),
    #[error("the learner answered: {0}")]
    Learner(String),
    #[error("bad policy snapshot: {0}")]
    Policy(String),
    #[error(
        "{pending} shards were not delivered: the learner did not take them within the {deadline_s} s drain deadline after the stop"
    )]
    Undelivered { pending: u64, deadline_s: u64 },
    #[error("the {0} stopped unexpectedly")]
    Stopped(&'static str),
}

pub type Result<T> = std::result::Result<T, WorkerError>;
