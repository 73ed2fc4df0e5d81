//! Deterministic sums of f32 device buffers (`shaders/reduce.wgsl`): fixed blocks per
//! workgroup, fixed trees, no atomics, so a sum has the same bits on every run.

use anyhow::Result;

use super::buffers::{self, Kernel};
use super::context::GpuContext;

/// Elements one `partial` workgroup adds (LANES * PER_LANE in the shader).
pub const BLOCK: usize = 2048;

/// Partials a sum of `count` elements needs.
pub fn blocks(count: usize) -> usize {
    count.div_ceil(BLOCK)
}

/// WGSL `Reduce`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ReduceCfg {
    count: u32,
    slot: u32,
    _pad: [u32; 2],
}

/// The two reduction kernels, compiled once.
pub struct Reducer {
    partial: Kernel,
    finish: Kernel,
}

/// One sum's fixed shape: `count` elements into `dst[slot]`. Its uniforms are made once.
pub struct SumPlan {
    count: usize,
    partial_cfg: wgpu::Buffer,
    finish_cfg: wgpu::Buffer,
}

impl Reducer {
    pub fn new(ctx: &GpuContext) -> Result<Reducer> {
        let module = buffers::shader(ctx, "reduce.wgsl", include_str!("../../../../shaders/reduce.wgsl"))?;
        Ok(Reducer { partial: Kernel::new(ctx, &module, "partial"), finish: Kernel::new(ctx, &module, "finish") })
    }

    pub fn plan(&self, ctx: &GpuContext, count: usize, slot: u32) -> SumPlan {
        let cfg = |count: usize, slot: u32| ReduceCfg { count: count as u32, slot, _pad: [0; 2] };
        SumPlan {
            count,
            partial_cfg: buffers::uniform(ctx, "reduce partial", &cfg(count, 0)),
            finish_cfg: buffers::uniform(ctx, "reduce finish", &cfg(blocks(count), slot)),
        }
    }

    /// Records `dst[slot] = sum(src[..count])`, using `partials` (at least `blocks(count)` f32).
    pub fn record(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        plan: &SumPlan,
        src: &wgpu::Buffer,
        partials: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) {
        let groups = buffers::groups_1d(plan.count, BLOCK as u32);
        self.partial.dispatch(ctx, encoder, &[&plan.partial_cfg, src, partials], groups);
        self.finish.dispatch(ctx, encoder, &[&plan.finish_cfg, partials, dst], [1, 1, 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn gpu_sum(ctx: &GpuContext, data: &[f32]) -> f32 {
        let r = Reducer::new(ctx).unwrap();
        let src = buffers::upload(ctx, "src", data);
        let partials = buffers::zeros(ctx, "partials", (blocks(data.len()) * 4) as u64);
        let dst = buffers::zeros(ctx, "dst", 16);
        let plan = r.plan(ctx, data.len(), 2);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        r.record(ctx, &mut enc, &plan, &src, &partials, &dst);
        ctx.queue.submit([enc.finish()]);
        buffers::read::<f32>(ctx, &dst, 4).unwrap()[2]
    }

    #[test]
    fn sums_match_f64_and_repeat_bit_for_bit() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        // Sizes around the block edges, and one past a single finish workgroup's lanes.
        for n in [0usize, 1, 7, 2047, 2048, 2049, 256 * 2048 + 5] {
            let data: Vec<f32> = (0..n).map(|_| rng.random::<f32>()).collect();
            let exact: f64 = data.iter().map(|&v| v as f64).sum();
            let s = gpu_sum(ctx, &data);
            assert!((s as f64 - exact).abs() <= 1e-6 * exact.max(1.0), "n {n}: {s} vs {exact}");
            assert_eq!(s.to_bits(), gpu_sum(ctx, &data).to_bits(), "n {n}: a second run differs");
        }
        // Integers below 2^24 add exactly (the loss relies on it for unweighted pixel counts).
        assert_eq!(gpu_sum(ctx, &vec![1.0; 640_000]), 640_000.0);
    }
}
