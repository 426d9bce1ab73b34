//! The whole service on one machine. `local` starts a learner, workers and an evaluator as
//! separate processes on loopback and supervises them: the main job, `neonav cluster
//! local`. `intake` measures how fast a learner takes shards in against a bare tonic stream
//! and raw TCP in the same run: `neonav bench ingest`.
//!
//! Both sit above the three services (they start or drive all of them), which is why they
//! are here and not in any one service's crate.

pub mod error;
pub mod intake;
pub mod local;
pub mod process;
mod sink;

pub use error::{ClusterError, Result};
pub use local::{LocalCluster, LocalSpec};
