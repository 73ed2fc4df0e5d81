//! Random backgrounds on the device (`shaders/recomposite.wgsl`): a view's target, composited
//! over the training background, moved onto the step's drawn one (trainer::recomposite), so
//! the per-step target never crosses the bus.

use anyhow::Result;

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::loss::check_len;

/// WGSL `Recomposite`.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct RecompositeCfg {
    pixels: u32,
    _pad: [u32; 3],
    shift: [f32; 4],
}

/// The kernel and the output image for one size, made once.
pub struct GpuRecomposite {
    width: u32,
    height: u32,
    kernel: Kernel,
    cfg: wgpu::Buffer,
    out: wgpu::Buffer,
}

impl GpuRecomposite {
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<GpuRecomposite> {
        let module = buffers::shader(ctx, "recomposite.wgsl", include_str!("../../../../shaders/recomposite.wgsl"))?;
        let pixels = width as u64 * height as u64;
        Ok(GpuRecomposite {
            width,
            height,
            kernel: Kernel::new(ctx, &module, "recomposite"),
            cfg: buffers::uniform(ctx, "recomposite", &RecompositeCfg::default()),
            out: buffers::zeros(ctx, "recomposited target", pixels * 3 * 4),
        })
    }

    /// `target` (h*w*3, composited over `old`) with coverage `alpha` (h*w) moved onto `new`.
    /// The result is overwritten by the next call. Submits without waiting.
    pub fn run(
        &mut self,
        ctx: &GpuContext,
        target: &wgpu::Buffer,
        alpha: &wgpu::Buffer,
        old: [f64; 3],
        new: [f64; 3],
    ) -> Result<&wgpu::Buffer> {
        let pixels = self.width as usize * self.height as usize;
        let (w, h) = (self.width, self.height);
        check_len("target colour", target, pixels * 3, &format!("a {w}x{h} RGB image"))?;
        check_len("target alpha", alpha, pixels, &format!("a {w}x{h} one-channel image"))?;
        let shift = [0, 1, 2].map(|c| (new[c] - old[c]) as f32);
        let cfg =
            RecompositeCfg { pixels: pixels as u32, shift: [shift[0], shift[1], shift[2], 0.0], ..Default::default() };
        ctx.queue.write_buffer(&self.cfg, 0, bytemuck::bytes_of(&cfg));
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("recomposite") });
        self.kernel.dispatch(
            ctx,
            &mut enc,
            &[&self.cfg, target, alpha, &self.out],
            buffers::groups_1d(pixels * 3, 256),
        );
        ctx.queue.submit([enc.finish()]);
        Ok(&self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recomposite_matches_the_trainer() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let (w, h) = (37u32, 23u32);
        let n = (w * h) as usize;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let target: Vec<f32> = (0..n * 3).map(|_| rng.random()).collect();
        let alpha: Vec<f32> = (0..n).map(|_| rng.random()).collect();
        let (old, new) = ([1.0, 1.0, 1.0], [0.25, 0.5, 0.875]);
        let mut r = GpuRecomposite::new(ctx, w, h).unwrap();
        let (t, a) = (buffers::upload(ctx, "target", &target), buffers::upload(ctx, "alpha", &alpha));
        let got: Vec<f32> = buffers::read(ctx, r.run(ctx, &t, &a, old, new).unwrap(), n * 3).unwrap();
        // trainer::recomposite, term for term.
        let shift = [0, 1, 2].map(|c| (new[c] - old[c]) as f32);
        for (i, &g) in got.iter().enumerate() {
            let want = target[i] + (1.0 - alpha[i / 3]) * shift[i % 3];
            assert!((g - want).abs() <= 1e-7, "entry {i}: {g} vs {want}");
        }
        let e = r.run(ctx, &t, &t, old, new).unwrap_err();
        assert!(e.to_string().contains("alpha"), "{e}");
    }
}
