//! `--device`: which burn backend runs the network.

use anyhow::Result;
use burn::tensor::Device;

#[derive(Clone, Copy, Debug, clap::ValueEnum, PartialEq, Eq)]
pub enum DeviceKind {
    /// burn's flex CPU backend.
    Cpu,
    /// burn's wgpu backend (build with `--features wgpu`): a GPU, or a software Vulkan device.
    Wgpu,
}

impl DeviceKind {
    /// The name `--device` takes, as the JSON lines and the PyTorch reference spell it.
    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Cpu => "cpu",
            DeviceKind::Wgpu => "wgpu",
        }
    }
}

/// The plain (inference) device for a kind; for wgpu, an error naming what to install
/// where the machine has no adapter.
pub fn device(kind: DeviceKind) -> Result<Device> {
    Ok(match kind {
        DeviceKind::Cpu => neonav_model::device::cpu(),
        DeviceKind::Wgpu => neonav_model::device::wgpu()?,
    })
}
