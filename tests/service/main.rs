//! The distributed service with real processes on loopback, tiny preset: a learner, workers,
//! restarts, malformed shards and damaged checkpoints. Faults of the links between them are
//! in `tests/faults.rs`; the tests are grouped by subject in the modules below.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use neonav_proto::v1::{AckStatus, GetStatusRequest, Shard};

#[path = "../harness/mod.rs"]
mod harness;

use harness::*;

mod access;
mod evaluations;
mod malformed;
mod training;
