//! The Enhanced NeoNav model in burn: the network exactly as docs/design.md specifies it, its
//! loss, the training step with on-policy rollouts and expert relabelling, checkpoints, and
//! a policy that acts in the environment crate's episodes.
//!
//! The backend is chosen at run time through burn's `Device` (flex on the CPU by default,
//! wgpu with the `wgpu` feature). Nothing here knows of gRPC or async runtimes.
//!
//! The modules by role:
//! - [`layers`]: the building blocks and their CPU kernels (convolutions, linear layers,
//!   spectral normalisation, the CNN encoder, initial weights);
//! - [`network`] and [`config`]: the network built from them and its shape;
//! - [`memory`]: the recurrent state unrolled over a batch's segments;
//! - [`training`]: rollouts and their labels, batches, the loss, the optimiser step and the
//!   whole training run;
//! - [`acting`]: the trained network as a policy, its CPU decision path, evaluation and
//!   diagnostic probes;
//! - [`recipe`] and [`checkpoint`]: what a run is asked for and what it leaves behind;
//! - [`bench`]: the speed figures.

pub mod acting;
pub mod averaging;
pub mod backbone;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod error;
pub mod layers;
pub mod memory;
pub mod network;
pub mod recipe;
pub mod training;

pub use config::{Fusion, LatentStd, LossConfig, Memory, NetworkConfig, Variant};
pub use error::{ModelError, Result};
pub use network::NeoNav;
pub use recipe::{LossWeights, Preset, Recipe};
