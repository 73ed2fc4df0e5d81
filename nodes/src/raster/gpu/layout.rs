//! Host mirrors of the records in `shaders/common.wgsl` (keep both in step), and the
//! device-side data one forward leaves for its backward.

use bytemuck::{Pod, Zeroable};

use crate::camera::Camera;
use crate::raster::project::{Cam, Splat2d};
use crate::raster::{RenderSettings, consts::TILE_SIZE};

/// WGSL `View`: one camera and its render settings.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct GpuView {
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub rot: [f32; 9],
    pub trans: [f32; 3],
    pub center: [f32; 3],
    pub lim_x_neg: f32,
    pub lim_x_pos: f32,
    pub lim_y_neg: f32,
    pub lim_y_pos: f32,
    pub background: [f32; 3],
    pub degree: u32,
    pub coeffs: u32,
    pub count: u32,
    pub feature_channels: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

impl GpuView {
    /// The view for `count` Gaussians with `coeffs` SH coefficients per channel, rendered at
    /// SH degree `degree`, with `feature_channels` per-Gaussian features (0 = none).
    pub fn new(
        camera: &Camera,
        settings: &RenderSettings,
        degree: u32,
        coeffs: u32,
        count: u32,
        feature_channels: u32,
    ) -> Self {
        // The same f32 conversions the CPU path makes (Cam::new), so projections agree.
        let cam = Cam::<f32>::new(camera);
        let mut rot = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                rot[r * 3 + c] = cam.rot[r][c];
            }
        }
        GpuView {
            width: cam.width,
            height: cam.height,
            tiles_x: cam.width.div_ceil(TILE_SIZE),
            tiles_y: cam.height.div_ceil(TILE_SIZE),
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            rot,
            trans: cam.trans,
            center: cam.center,
            lim_x_neg: cam.lim_x.0,
            lim_x_pos: cam.lim_x.1,
            lim_y_neg: cam.lim_y.0,
            lim_y_pos: cam.lim_y.1,
            background: settings.background.map(|v| v as f32),
            degree,
            coeffs,
            count,
            feature_channels,
            _pad0: 0,
            _pad1: 0,
        }
    }

    pub fn tiles(&self) -> usize {
        (self.tiles_x * self.tiles_y) as usize
    }
}

/// WGSL `Splat`: one projected Gaussian; `radius == 0` marks a culled one.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuSplat {
    pub mean: [f32; 2],
    pub conic: [f32; 3],
    pub depth: f32,
    pub opacity: f32,
    pub color: [f32; 3],
    pub radius: u32,
    /// x0, x1, y0, y1 (inclusive), as `Splat2d::pixel_box`.
    pub pixel_box: [i32; 4],
    pub _pad: u32,
}

impl From<&Splat2d<f32>> for GpuSplat {
    fn from(s: &Splat2d<f32>) -> Self {
        GpuSplat {
            mean: s.mean,
            conic: s.conic,
            depth: s.depth,
            opacity: s.opacity,
            color: s.color,
            radius: s.radius,
            pixel_box: s.pixel_box,
            _pad: 0,
        }
    }
}

/// What a GPU forward leaves on the device for its backward, all indexed as the CPU's
/// `CpuSaved` but with splats in scene order (index = Gaussian index):
/// - `splats`: N `GpuSplat`;
/// - `tile_offsets`: tiles + 1 u32, tile t's pairs are `tile_ids[offsets[t]..offsets[t+1]]`;
/// - `tile_ids`: scene indices, each tile's front to back by (depth bits, scene index);
/// - `final_trans`: h*w f32; `last`: h*w u32 (entries walked up to the last contributor).
pub struct GpuSaved {
    pub view: GpuView,
    pub splats: wgpu::Buffer,
    pub tile_offsets: wgpu::Buffer,
    pub tile_ids: wgpu::Buffer,
    pub pair_count: usize,
    pub final_trans: wgpu::Buffer,
    pub last: wgpu::Buffer,
    /// Per-Gaussian features in scene order (N*F), when rendered.
    pub features: Option<wgpu::Buffer>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_have_the_wgsl_sizes() {
        // common.wgsl: View has 36 four-byte fields (144 bytes, a multiple of 16), Splat 16.
        assert_eq!(std::mem::size_of::<GpuView>(), 36 * 4);
        assert_eq!(std::mem::size_of::<GpuSplat>(), 16 * 4);
    }
}
