//! The projection kernel (shaders/project.wgsl): per Gaussian, its projected splat, SH
//! colour, depth sort key and tile rectangle, in scene order, from the device Gaussians.

use anyhow::Result;

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::layout::{GpuGaussians, GpuSplat};
use crate::raster::sh;

const SOURCE: &str = include_str!("../../../../shaders/project.wgsl");
const WORKGROUP: u32 = 256;

/// What projection leaves on the device, all indexed by scene index.
pub struct Projected {
    /// N `GpuSplat`, radius 0 where culled.
    pub splats: wgpu::Buffer,
    /// N u32: the bits of the camera depth (order-preserving for the positive depths of
    /// visible splats), u32::MAX where culled. Sorted in place by the forward.
    pub depth_keys: wgpu::Buffer,
    /// N u32: 0..N, the payload of the depth sort.
    pub scene_ids: wgpu::Buffer,
    /// N x [x0, x1, y0, y1] u32: the tiles a splat touches (`bin::tile_rect`), empty where culled.
    pub rects: wgpu::Buffer,
}

/// The SH basis constants of raster/sh.rs as WGSL (printed from the f64 values, so each
/// becomes the same f32 the CPU's `lit` rounds to).
pub fn sh_constants_wgsl() -> String {
    let mut s = format!("const SH_C0: f32 = {:?};\nconst SH_C1: f32 = {:?};\n", sh::SH_C0, sh::SH_C1);
    for (k, c) in sh::SH_C2.iter().enumerate() {
        s += &format!("const SH_C2_{k}: f32 = {c:?};\n");
    }
    for (k, c) in sh::SH_C3.iter().enumerate() {
        s += &format!("const SH_C3_{k}: f32 = {c:?};\n");
    }
    s
}

/// The compiled projection kernel.
pub struct Projector {
    kernel: Kernel,
}

impl Projector {
    pub fn new(ctx: &GpuContext) -> Result<Projector> {
        let source = format!("{}\n{}\n{SOURCE}", super::COMMON_WGSL, sh_constants_wgsl());
        let module = buffers::shader(ctx, "project.wgsl", &source)?;
        Ok(Projector { kernel: Kernel::new(ctx, &module, "project") })
    }

    /// Records the projection of all `g.count` Gaussians with the view in `view` (a
    /// uniform holding a `GpuView` for these Gaussians).
    pub fn record(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        g: &GpuGaussians,
        view: &wgpu::Buffer,
    ) -> Projected {
        let n = g.count as u64;
        let out = Projected {
            // At least one record: a binding smaller than its element type is invalid.
            splats: buffers::zeros(ctx, "splats", n.max(1) * size_of::<GpuSplat>() as u64),
            depth_keys: buffers::zeros(ctx, "depth keys", n * 4),
            scene_ids: buffers::zeros(ctx, "depth order", n * 4),
            rects: buffers::zeros(ctx, "tile rects", n * 16),
        };
        self.kernel.dispatch(
            ctx,
            encoder,
            &[
                view,
                &g.means,
                &g.log_scales,
                &g.rotations,
                &g.opacity_logits,
                &g.sh,
                &out.splats,
                &out.depth_keys,
                &out.scene_ids,
                &out.rects,
            ],
            buffers::groups_1d(g.count, WORKGROUP),
        );
        out
    }
}
