//! The wgpu rasteriser: WGSL kernels under `shaders/`, tested for parity against the CPU
//! specification (`raster::cpu`).

pub mod buffers;
pub mod context;

pub use context::{GpuContext, shared};
pub mod adam;
pub mod background;
pub mod layout;
pub mod loss;
pub mod opacity_reg;
pub mod reduce;
pub mod stats;

/// Source of `shaders/common.wgsl`, prepended to every rasteriser kernel.
pub const COMMON_WGSL: &str = include_str!("../../../../shaders/common.wgsl");
