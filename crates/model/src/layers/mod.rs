//! The network's building blocks and the kernels under them. The convolutions run on this
//! crate's own im2col kernels on the CPU (see `im2col` for why); everything else is burn.

pub mod conv;
pub mod encoder;
pub mod gru;
pub mod im2col;
pub mod init;
pub mod linear;
pub mod spectral_norm;
