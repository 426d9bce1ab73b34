//! `--device`: which burn backend runs the network.

use anyhow::Result;
use burn::tensor::Device;

#[derive(Clone, Copy, Debug, clap::ValueEnum, PartialEq, Eq)]
pub enum DeviceKind {
    /// burn's flex CPU backend.
    Cpu,
    /// burn's wgpu backend (build with `--features wgpu`).
    Wgpu,
}

/// The plain (inference) device for a kind.
pub fn device(kind: DeviceKind) -> Result<Device> {
    match kind {
        DeviceKind::Cpu => Ok(Device::flex()),
        DeviceKind::Wgpu => wgpu_device(),
    }
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device> {
    anyhow::bail!(
        "this neonav was built without the wgpu backend; rebuild with `cargo build --release --features wgpu`"
    )
}
