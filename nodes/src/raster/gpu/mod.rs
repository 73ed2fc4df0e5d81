//! The wgpu rasteriser: WGSL kernels under `shaders/`, tested for parity against the CPU
//! specification (`raster::cpu`).

pub mod adam;
pub mod background;
pub mod backward;
pub mod bin;
pub mod buffers;
pub mod composite;
pub mod context;
pub mod forward;
#[cfg(test)]
mod forward_parity;
pub mod from_cpu;
pub mod layout;
pub mod loss;
pub mod opacity_reg;
pub mod project;
pub mod rasterizer;
pub mod reduce;
pub mod scan;
pub mod sort;
pub mod stats;

pub use context::{GpuContext, shared};
pub use rasterizer::{GpuRasterizer, GpuSavedView};

/// Source of `shaders/common.wgsl`, prepended to every rasteriser kernel.
pub const COMMON_WGSL: &str = include_str!("../../../../shaders/common.wgsl");
