//! The wgpu rasteriser: WGSL kernels under `shaders/`, tested for parity against the CPU
//! specification (`raster::cpu`).

pub mod buffers;
pub mod context;

pub use context::{GpuContext, shared};
