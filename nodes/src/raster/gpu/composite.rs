//! The per-tile compositing kernel (shaders/composite.wgsl) and the WGSL copy of the CPU's
//! f32 exp (raster/fastmath.rs), so both backends compute the same alphas.

use anyhow::Result;

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use crate::raster::fastmath as fm;

const SOURCE: &str = include_str!("../../../../shaders/composite.wgsl");

/// `exp_fast` in WGSL with the constants of raster/fastmath.rs (each printed as the exact
/// f64 value of the f32, so WGSL gets the same bits). One difference: n is converted from
/// the integer instead of computed as `shifted - ROUND`, which a shader compiler may fold
/// to `x * LOG2E` (reassociating constants), losing the rounding; both give the same n.
pub fn fastmath_wgsl() -> String {
    let c = |v: f32| format!("{:?}", v as f64);
    format!(
        "const EXP_LO: f32 = {};\nconst EXP_HI: f32 = {};\nconst LOG2E: f32 = {};\nconst LN2_HI: f32 = {};\n\
         const LN2_LO: f32 = {};\nconst EXP_ROUND: f32 = {};\nconst C6: f32 = {};\nconst C24: f32 = {};\n\
         const C120: f32 = {};\nconst C720: f32 = {};\n\
         fn exp_fast(x_in: f32) -> f32 {{\n\
             let x = clamp(x_in, EXP_LO, EXP_HI);\n\
             let shifted = x * LOG2E + EXP_ROUND;\n\
             let n_int = bitcast<i32>(shifted) - bitcast<i32>(EXP_ROUND);\n\
             let n = f32(n_int);\n\
             let r = (x - n * LN2_HI) - n * LN2_LO;\n\
             let p = 1.0 + r * (1.0 + r * (0.5 + r * (C6 + r * (C24 + r * (C120 + r * C720)))));\n\
             return p * bitcast<f32>(u32(n_int + 127) << 23u);\n\
         }}\n",
        c(fm::EXP_LO),
        c(fm::EXP_HI),
        c(fm::LOG2E),
        c(fm::LN2_HI),
        c(fm::LN2_LO),
        c(fm::ROUND),
        c(fm::C6),
        c(fm::C24),
        c(fm::C120),
        c(fm::C720),
    )
}

/// The compiled compositing kernel.
pub struct Compositor {
    kernel: Kernel,
}

/// Buffers the compositing kernel reads and writes, in binding order.
pub struct CompositeIo<'a> {
    pub view: &'a wgpu::Buffer,
    pub splats: &'a wgpu::Buffer,
    pub tile_offsets: &'a wgpu::Buffer,
    pub tile_ids: &'a wgpu::Buffer,
    pub features: &'a wgpu::Buffer,
    pub color: &'a wgpu::Buffer,
    pub alpha: &'a wgpu::Buffer,
    pub depth: &'a wgpu::Buffer,
    /// Zero on entry.
    pub out_features: &'a wgpu::Buffer,
    pub final_trans: &'a wgpu::Buffer,
    pub last: &'a wgpu::Buffer,
}

impl Compositor {
    pub fn new(ctx: &GpuContext) -> Result<Compositor> {
        let source = format!("{}\n{}\n{SOURCE}", super::COMMON_WGSL, fastmath_wgsl());
        let module = buffers::shader(ctx, "composite.wgsl", &source)?;
        Ok(Compositor { kernel: Kernel::new(ctx, &module, "composite") })
    }

    /// Records one workgroup per tile of the `tiles_x` x `tiles_y` grid.
    pub fn record(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        io: &CompositeIo,
        tiles_x: u32,
        tiles_y: u32,
    ) {
        let buffers = [
            io.view,
            io.splats,
            io.tile_offsets,
            io.tile_ids,
            io.features,
            io.color,
            io.alpha,
            io.depth,
            io.out_features,
            io.final_trans,
            io.last,
        ];
        self.kernel.dispatch(ctx, encoder, &buffers, [tiles_x, tiles_y, 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROBE: &str = "
@group(0) @binding(0) var<storage, read> xs: array<f32>;
@group(0) @binding(1) var<storage, read_write> ys: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x < arrayLength(&xs) { ys[gid.x] = exp_fast(xs[gid.x]); }
}";

    #[test]
    fn wgsl_exp_matches_the_cpu_exp() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let xs: Vec<f32> = (0..4000).map(|i| -90.0 + i as f32 * 0.0451).chain([0.0, -0.5, 88.0, -87.0]).collect();
        let module = buffers::shader(ctx, "exp probe", &format!("{}{PROBE}", fastmath_wgsl())).unwrap();
        let kernel = Kernel::new(ctx, &module, "main");
        let (src, dst) = (buffers::upload(ctx, "xs", &xs), buffers::zeros(ctx, "ys", xs.len() as u64 * 4));
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        kernel.dispatch(ctx, &mut enc, &[&src, &dst], buffers::groups_1d(xs.len(), 64));
        ctx.queue.submit([enc.finish()]);
        let ys: Vec<f32> = buffers::read(ctx, &dst, xs.len()).unwrap();
        for (x, y) in xs.iter().zip(&ys) {
            let want = fm::exp_f32(*x);
            // Bit-identical unless the driver fuses a multiply-add (then within 2 ulp).
            let ulps = (want.to_bits() as i64 - y.to_bits() as i64).abs();
            assert!(ulps <= 2, "exp({x}): GPU {y}, CPU {want}");
        }
    }
}
