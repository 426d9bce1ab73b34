//! One error type for everything the environment reads, writes and checks.
//!
//! Every variant names the file (and, where there is one, the field) so that a user who
//! hands neonav a broken scene learns exactly what to fix.

use std::path::PathBuf;

/// Errors of the environment crate.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: field `{field}`: {reason}")]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("{path}: tensor `{tensor}`: {reason}")]
    Tensor {
        path: PathBuf,
        tensor: String,
        reason: String,
    },
    #[error("{path}: image: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("{path}: MATLAB file: {reason}")]
    Matlab { path: PathBuf, reason: String },
    #[error("invalid {what}: {reason}")]
    Config { what: String, reason: String },
    #[error("scene generation failed: {0}")]
    Generation(String),
    #[error("unknown {kind} `{name}`")]
    Unknown { kind: &'static str, name: String },
}

impl EnvError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn invalid(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn config(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Config {
            what: what.into(),
            reason: reason.into(),
        }
    }
}

pub type Result<T, E = EnvError> = std::result::Result<T, E>;
