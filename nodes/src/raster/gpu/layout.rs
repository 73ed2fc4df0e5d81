//! Host mirrors of the records in `shaders/common.wgsl` (keep both in step), and the
//! device-side data one forward leaves for its backward.

use bytemuck::{Pod, Zeroable};

use anyhow::Result;

use super::buffers;
use super::context::GpuContext;
use crate::camera::Camera;
use crate::raster::project::{Cam, Splat2d};
use crate::raster::{RenderSettings, consts::TILE_SIZE};
use crate::splat::{Gaussians, sh_coeffs};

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

/// Gaussians on the device, in the host layout of `splat::Gaussians<f32>` (flat f32):
/// means N*3, log_scales N*3, rotations N*4 (w, x, y, z as on the host), opacity_logits N,
/// sh N*coeffs*3 (coefficient-major, then channel). Gradients use the same shape.
pub struct GpuGaussians {
    pub count: usize,
    pub sh_degree: u32,
    pub means: wgpu::Buffer,
    pub log_scales: wgpu::Buffer,
    pub rotations: wgpu::Buffer,
    pub opacity_logits: wgpu::Buffer,
    pub sh: wgpu::Buffer,
}

impl GpuGaussians {
    pub fn upload(ctx: &GpuContext, g: &Gaussians<f32>) -> GpuGaussians {
        GpuGaussians {
            count: g.len(),
            sh_degree: g.sh_degree,
            means: buffers::upload(ctx, "means", bytemuck::cast_slice::<[f32; 3], f32>(&g.means)),
            log_scales: buffers::upload(ctx, "log_scales", bytemuck::cast_slice::<[f32; 3], f32>(&g.log_scales)),
            rotations: buffers::upload(ctx, "rotations", bytemuck::cast_slice::<[f32; 4], f32>(&g.rotations)),
            opacity_logits: buffers::upload(ctx, "opacity_logits", &g.opacity_logits),
            sh: buffers::upload(ctx, "sh", &g.sh),
        }
    }

    /// Zero-filled buffers of the same shape (gradients, Adam moments).
    pub fn zeros_like(ctx: &GpuContext, count: usize, sh_degree: u32) -> GpuGaussians {
        let f = 4u64;
        let n = count as u64;
        GpuGaussians {
            count,
            sh_degree,
            means: buffers::zeros(ctx, "means", n * 3 * f),
            log_scales: buffers::zeros(ctx, "log_scales", n * 3 * f),
            rotations: buffers::zeros(ctx, "rotations", n * 4 * f),
            opacity_logits: buffers::zeros(ctx, "opacity_logits", n * f),
            sh: buffers::zeros(ctx, "sh", n * sh_coeffs(sh_degree) as u64 * 3 * f),
        }
    }

    pub fn coeffs_per_channel(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    /// Reads every buffer back into host Gaussians (waits for the GPU).
    pub fn download(&self, ctx: &GpuContext) -> Result<Gaussians<f32>> {
        let n = self.count;
        let v3 = |b: &wgpu::Buffer| -> Result<Vec<[f32; 3]>> { buffers::read::<[f32; 3]>(ctx, b, n) };
        Ok(Gaussians {
            sh_degree: self.sh_degree,
            means: v3(&self.means)?,
            log_scales: v3(&self.log_scales)?,
            rotations: buffers::read::<[f32; 4]>(ctx, &self.rotations, n)?,
            opacity_logits: buffers::read::<f32>(ctx, &self.opacity_logits, n)?,
            sh: buffers::read::<f32>(ctx, &self.sh, n * self.coeffs_per_channel() * 3)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussians_round_trip_through_the_device() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut g = Gaussians::<f32>::with_capacity(1, 3);
        for i in 0..3 {
            let v = i as f32;
            g.means.push([v, v + 0.5, -v]);
            g.log_scales.push([-v, 0.25, v]);
            g.rotations.push([1.0, v, 0.0, -v]);
            g.opacity_logits.push(v - 1.0);
            g.sh.extend((0..12).map(|k| v * 100.0 + k as f32));
        }
        let back = GpuGaussians::upload(ctx, &g).download(ctx).unwrap();
        assert_eq!(back, g);
    }

    #[test]
    fn records_have_the_wgsl_sizes() {
        // common.wgsl: View has 36 four-byte fields (144 bytes, a multiple of 16), Splat 16.
        assert_eq!(std::mem::size_of::<GpuView>(), 36 * 4);
        assert_eq!(std::mem::size_of::<GpuSplat>(), 16 * 4);
    }
}
