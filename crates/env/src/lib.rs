//! The navigation environment of neonav.
//!
//! A scene is a graph of camera views (AVD's shape): each view has a position, a heading,
//! six move transitions and a depth, RGB and class image. This crate makes such scenes
//! (procedural homes with an exact prism renderer), imports real AVD scenes, reads and
//! writes them with full validation, computes the expert (all optimal actions to a target),
//! samples training and evaluation tasks, and runs episodes of any [`episode::Policy`] with
//! the paper's metrics. It knows nothing of tensor libraries, async runtimes or networks.

pub mod action;
pub mod assemble;
pub mod avd;
pub mod bench;
pub mod dataset;
pub mod episode;
pub mod error;
pub mod expert;
pub mod generator;
pub mod geometry;
pub mod graph;
pub mod io;
pub mod metrics;
pub mod picture;
pub mod render;
pub mod reward;
pub mod rng;
pub mod scene;
pub mod stats;
pub mod task_list;
pub mod tasks;
pub mod testing;

pub use action::{Action, ActionSet, NUM_ACTIONS, NUM_MOVES};
pub use error::{EnvError, Result};
pub use scene::{Modality, Scene, SceneMeta, Target, View};
