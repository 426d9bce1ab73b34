//! The Enhanced NeoNav model in burn: the network exactly as docs/design.md specifies it, its
//! loss, the training step with on-policy rollouts and expert relabelling, checkpoints, and
//! a policy that acts in the environment crate's episodes.
//!
//! The backend is chosen at run time through burn's `Device` (flex on the CPU by default,
//! wgpu with the `wgpu` feature). Nothing here knows of gRPC or async runtimes.

pub mod config;
pub mod conv;
pub mod encoder;
pub mod error;
pub mod im2col;
pub mod init;
pub mod linear;
pub mod loss;
pub mod network;
pub mod spectral_norm;

pub use config::{Fusion, LatentStd, LossConfig, NetworkConfig, Variant};
pub use error::{ModelError, Result};
pub use network::NeoNav;
pub use recipe::{LossWeights, Preset, Recipe};
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod data;
pub mod decision;
pub mod diagnose;
pub mod evaluate;
pub mod policy;
pub mod pooled;
pub mod recipe;
pub mod run;
pub mod train;
