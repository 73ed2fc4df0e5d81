//! The process's wgpu device: one instance, adapter and device shared by every GPU
//! kernel, created on first use. Headless (no surface), instance from the environment
//! (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, `WGPU_POWER_PREF`).

use std::sync::OnceLock;

use anyhow::{Result, anyhow, bail};

/// A GPU device and its queue, plus what was chosen and why.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
}

impl GpuContext {
    /// A software rasteriser (llvmpipe, WARP, SwiftShader): correct but no faster than the CPU path.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// One line naming the adapter, for logs and errors.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {})",
            self.info.name, self.info.backend, self.info.device_type, self.info.driver
        )
    }

    /// Blocks until every submitted command has finished.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| anyhow!("waiting for the GPU ({}): {e}", self.info.name))
    }
}

const HOW_TO_GET_ONE: &str = "install a GPU driver with Vulkan (or Metal / DX12) support, or Mesa's \
software Vulkan (Debian/Ubuntu: apt install mesa-vulkan-drivers libvulkan1); WGPU_BACKEND picks a \
backend (vulkan, metal, dx12) and WGPU_ADAPTER_NAME an adapter by name";

/// The shared context, created on the first call. A missing adapter is an error (kept, so
/// every later call reports the same), never a panic.
pub fn shared() -> Result<&'static GpuContext> {
    static CONTEXT: OnceLock<std::result::Result<GpuContext, String>> = OnceLock::new();
    CONTEXT.get_or_init(|| create().map_err(|e| format!("{e:#}"))).as_ref().map_err(|e| anyhow!("{e}"))
}

/// Whether the adapter `shared()` would choose is a GPU, not a software one (the `auto`
/// backend's test). Looks at the adapters only: no device is created for a software one.
pub fn hardware_available() -> bool {
    static HARDWARE: OnceLock<bool> = OnceLock::new();
    *HARDWARE.get_or_init(|| choose(adapters()).is_ok_and(|a| a.get_info().device_type != wgpu::DeviceType::Cpu))
}

fn instance() -> &'static wgpu::Instance {
    static INSTANCE: OnceLock<wgpu::Instance> = OnceLock::new();
    INSTANCE.get_or_init(|| wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env()))
}

fn backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all())
}

fn adapters() -> Vec<wgpu::Adapter> {
    pollster::block_on(instance().enumerate_adapters(backends()))
}

fn create() -> Result<GpuContext> {
    let backends = backends();
    let adapters = adapters();
    if adapters.is_empty() {
        bail!("no GPU adapter found for backends {backends:?}: {HOW_TO_GET_ONE}");
    }
    let adapter = choose(adapters)?;
    let info = adapter.get_info();
    let limits = adapter.limits();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("iceg"),
        required_features: wgpu::Features::empty(),
        // Splat scenes need big storage buffers: take all the adapter offers.
        required_limits: limits.clone(),
        ..Default::default()
    }))
    .map_err(|e| anyhow!("GPU adapter {} refused a device: {e}; {HOW_TO_GET_ONE}", info.name))?;
    Ok(GpuContext { device, queue, info, limits })
}

/// `WGPU_ADAPTER_NAME` (a case-insensitive substring) when set, else the most capable kind
/// (discrete, integrated, virtual, then software).
fn choose(adapters: Vec<wgpu::Adapter>) -> Result<wgpu::Adapter> {
    if let Ok(wanted) = std::env::var("WGPU_ADAPTER_NAME") {
        let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
        return adapters
            .into_iter()
            .find(|a| a.get_info().name.to_lowercase().contains(&wanted.to_lowercase()))
            .ok_or_else(|| anyhow!("WGPU_ADAPTER_NAME={wanted:?} matches none of the adapters found: {names:?}"));
    }
    let rank = |t: wgpu::DeviceType| match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    adapters
        .into_iter()
        .min_by_key(|a| rank(a.get_info().device_type))
        .ok_or_else(|| anyhow!("no GPU adapter found for backends {:?}: {HOW_TO_GET_ONE}", backends()))
}
