//! The devices a run can name. The CPU (flex) always exists; the wgpu device exists only in a
//! build with the `wgpu` feature and on a machine with an adapter (a GPU, or a software
//! Vulkan device such as Mesa's lavapipe).
//!
//! burn brings its wgpu runtime up on the first tensor a device sees and panics where no
//! adapter answers. So the runtime is brought up here, once per process and before any
//! tensor, through burn's fallible initialisation: a machine without one gets an error that
//! says what to install, and every later caller gets the same device (or the same error).

use burn::tensor::Device;

use crate::error::{ModelError, Result};

/// The flex CPU device.
pub fn cpu() -> Device {
    Device::flex()
}

/// The wgpu device on the best adapter the machine has (a GPU before a software device),
/// brought up on first use; an error where the build lacks wgpu or no adapter answers.
pub fn wgpu() -> Result<Device> {
    wgpu_up().map(|(device, _)| device)
}

/// What the machine reports of an adapter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Adapter {
    /// `"llvmpipe (LLVM 15.0.6, 256 bits)"`, `"NVIDIA H100 80GB HBM3"`.
    pub name: String,
    /// The graphics API: `"Vulkan"`, `"Gl"`, `"Metal"`, `"Dx12"`.
    pub api: String,
    /// A software device on the CPU (lavapipe, llvmpipe, WARP): its timings say nothing
    /// about GPUs.
    pub software: bool,
}

/// The adapter the runtime chooses as the machine reports it (the runtime keeps its own
/// to itself): the first GPU in the graphics APIs' order, else the first software device.
/// Listed once, when the device comes up; for figures printed beside it.
pub fn wgpu_adapter() -> Result<Adapter> {
    wgpu_up().map(|(_, adapter)| adapter)
}

#[cfg(feature = "wgpu")]
fn wgpu_up() -> Result<(Device, Adapter)> {
    use std::sync::OnceLock;
    static UP: OnceLock<std::result::Result<(Device, Adapter), String>> = OnceLock::new();
    UP.get_or_init(|| {
        let device = Device::wgpu_options().init().map_err(|e| e.to_string())?;
        let adapter = best_adapter().ok_or("the runtime came up, but no adapter is listed")?;
        tracing::info!(adapter = %adapter.name, api = %adapter.api,
            software = adapter.software, "wgpu device up");
        Ok((device, adapter))
    })
    .clone()
    .map_err(|e| {
        ModelError::Device(format!(
            "no wgpu adapter: {e}. A GPU needs its Vulkan (or Metal, DirectX 12, OpenGL) driver; \
             on a machine without one, Debian's mesa-vulkan-drivers gives a software Vulkan device; \
             or run on the CPU with --device cpu"
        ))
    })
}

#[cfg(feature = "wgpu")]
fn best_adapter() -> Option<Adapter> {
    use burn::backend::wgpu::wgpu as api;
    let instance = api::Instance::new(api::InstanceDescriptor::new_without_display_handle());
    let adapters =
        futures_lite::future::block_on(instance.enumerate_adapters(api::Backends::all()));
    let mut infos: Vec<api::AdapterInfo> = adapters.iter().map(|a| a.get_info()).collect();
    infos.sort_by_key(|i| matches!(i.device_type, api::DeviceType::Cpu));
    infos.first().map(|i| Adapter {
        name: i.name.clone(),
        api: format!("{:?}", i.backend),
        software: matches!(i.device_type, api::DeviceType::Cpu),
    })
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_up() -> Result<(Device, Adapter)> {
    Err(ModelError::Device(
        "this neonav was built without the wgpu backend; rebuild with `--features wgpu`".into(),
    ))
}
