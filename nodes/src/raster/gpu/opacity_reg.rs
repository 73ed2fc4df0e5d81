//! The opacity regulariser's gradient on the device (`shaders/opacity_reg.wgsl`): the
//! trainer's `add_opacity_penalty`, the gradient of weight * mean(sigmoid(logit)) added to
//! the opacity gradients.

use anyhow::{Result, ensure};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::layout::GpuGaussians;

/// WGSL `Penalty`.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Penalty {
    count: u32,
    k: f32,
    _pad: [u32; 2],
}

pub struct GpuOpacityPenalty {
    kernel: Kernel,
    cfg: wgpu::Buffer,
}

impl GpuOpacityPenalty {
    pub fn new(ctx: &GpuContext) -> Result<GpuOpacityPenalty> {
        let module = buffers::shader(ctx, "opacity_reg.wgsl", include_str!("../../../../shaders/opacity_reg.wgsl"))?;
        Ok(GpuOpacityPenalty {
            kernel: Kernel::new(ctx, &module, "add_penalty"),
            cfg: buffers::uniform(ctx, "opacity penalty", &Penalty::default()),
        })
    }

    /// Adds d(weight * mean opacity)/d(logit) of `params` to `grads.opacity_logits`, for every
    /// Gaussian as the CPU trainer does (a frozen one is left alone by the masked Adam step).
    /// Submits without waiting.
    pub fn add(&mut self, ctx: &GpuContext, grads: &GpuGaussians, params: &GpuGaussians, weight: f64) -> Result<()> {
        let n = params.count;
        ensure!(grads.count == n, "opacity penalty got {} gradients for {n} Gaussians", grads.count);
        if n == 0 {
            return Ok(());
        }
        let cfg = Penalty { count: n as u32, k: (weight / n as f64) as f32, _pad: [0; 2] };
        ctx.queue.write_buffer(&self.cfg, 0, bytemuck::bytes_of(&cfg));
        let mut enc =
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("opacity penalty") });
        let bound = [&self.cfg, &grads.opacity_logits, &params.opacity_logits];
        self.kernel.dispatch(ctx, &mut enc, &bound, buffers::groups_1d(n, 256));
        ctx.queue.submit([enc.finish()]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::adam::zeros_like;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_penalty_matches_the_cpu_formula() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let mut g = crate::splat::Gaussians::<f32>::with_capacity(0, 0);
        for _ in 0..3000 {
            g.means.push([0.0; 3]);
            g.log_scales.push([0.0; 3]);
            g.rotations.push([1.0, 0.0, 0.0, 0.0]);
            g.opacity_logits.push(rng.random::<f32>() * 16.0 - 8.0);
            g.sh.extend([0.0; 3]);
        }
        let mut grads = zeros_like(&g);
        grads.opacity_logits.iter_mut().for_each(|v| *v = rng.random::<f32>() * 1e-3 - 5e-4);
        let (params, device_grads) = (GpuGaussians::upload(ctx, &g), GpuGaussians::upload(ctx, &grads));
        let weight = 0.01;
        GpuOpacityPenalty::new(ctx).unwrap().add(ctx, &device_grads, &params, weight).unwrap();
        let got = device_grads.download(ctx).unwrap().opacity_logits;
        // trainer::add_opacity_penalty, term for term.
        let k = (weight / g.len() as f64) as f32;
        for (i, (&l, &g0)) in g.opacity_logits.iter().zip(&grads.opacity_logits).enumerate() {
            let s = 1.0 / (1.0 + (-l).exp());
            let want = g0 + k * s * (1.0 - s);
            assert!((got[i] - want).abs() <= 1e-6 * want.abs().max(k * 1e-3), "logit {l}: {} vs {want}", got[i]);
        }
        let fewer = GpuGaussians::upload(ctx, &zeros_like(&crate::splat::Gaussians::<f32>::with_capacity(0, 0)));
        assert!(GpuOpacityPenalty::new(ctx).unwrap().add(ctx, &fewer, &params, weight).is_err());
    }
}
