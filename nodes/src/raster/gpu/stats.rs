//! Density-control statistics accumulated on the device (`shaders/densify_stats.wgsl`), as
//! `train::densify::DensifyStats::add` does per step, so the trainer reads them back only
//! when density control runs. Sums are f32 on the device (the CPU keeps f64).

use anyhow::{Result, ensure};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::layout::GpuSplat;
use crate::train::densify::DensifyStats;

const WORKGROUP: u32 = 256;

/// WGSL `StatsCfg`.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct StatsCfg {
    count: u32,
    vector: u32,
    has_mask: u32,
    _pad0: u32,
    sx: f32,
    sy: f32,
    s_mean: f32,
    _pad1: f32,
}

/// The backward's view-space positional gradient, in pixels per Gaussian.
#[derive(Clone, Copy)]
pub enum Mean2dGrad<'a> {
    /// dL/d(mean2d) as N (x, y) f32 pairs (`GaussianGrads::mean2d`; what the CPU trainer uses).
    Vector(&'a wgpu::Buffer),
    /// |dL/d(mean2d)| as N f32 (`GaussianGrads::mean2d_norm`).
    Norm(&'a wgpu::Buffer),
}

/// Per-Gaussian sums since the last density-control step: NDC gradient norms, how often
/// each Gaussian was visible, and its largest screen radius.
pub struct GpuDensifyStats {
    count: usize,
    grad_sum: wgpu::Buffer,
    seen: wgpu::Buffer,
    max_radius: wgpu::Buffer,
    kernel: Kernel,
    cfg: wgpu::Buffer,
    placeholder: wgpu::Buffer,
}

fn check_bytes(what: &str, buffer: &wgpu::Buffer, bytes: u64, count: usize) -> Result<()> {
    let want = bytes.max(16);
    ensure!(buffer.size() == want, "{what} buffer has {} bytes but {count} Gaussians need {want}", buffer.size());
    Ok(())
}

impl GpuDensifyStats {
    /// Zeroed statistics for `count` Gaussians.
    pub fn new(ctx: &GpuContext, count: usize) -> Result<GpuDensifyStats> {
        let source = format!("{}\n{}", super::COMMON_WGSL, include_str!("../../../../shaders/densify_stats.wgsl"));
        let module = buffers::shader(ctx, "densify_stats.wgsl", &source)?;
        let bytes = count as u64 * 4;
        Ok(GpuDensifyStats {
            count,
            grad_sum: buffers::zeros(ctx, "densify grad sum", bytes),
            seen: buffers::zeros(ctx, "densify count", bytes),
            max_radius: buffers::zeros(ctx, "densify max radius", bytes),
            kernel: Kernel::new(ctx, &module, "accumulate"),
            cfg: buffers::uniform(ctx, "densify stats", &StatsCfg::default()),
            placeholder: buffers::zeros(ctx, "placeholder", 16),
        })
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Adds one `width` x `height` view: `splats` are the forward's N `GpuSplat` records in
    /// scene order (radius 0 = not visible), `mean2d` the backward's positional gradient.
    /// With `trainable` (one u32 per Gaussian, 0 = frozen) frozen Gaussians add a zero
    /// gradient but still count, as the CPU trainer's zeroed gradients do. Submits without waiting.
    pub fn accumulate(
        &mut self,
        ctx: &GpuContext,
        splats: &wgpu::Buffer,
        mean2d: Mean2dGrad,
        width: u32,
        height: u32,
        trainable: Option<&wgpu::Buffer>,
    ) -> Result<()> {
        let n = self.count;
        check_bytes("splat", splats, (n * std::mem::size_of::<GpuSplat>()) as u64, n)?;
        let (buffer, vector) = match mean2d {
            Mean2dGrad::Vector(b) => (b, true),
            Mean2dGrad::Norm(b) => (b, false),
        };
        check_bytes("mean2d gradient", buffer, n as u64 * if vector { 8 } else { 4 }, n)?;
        if let Some(t) = trainable {
            check_bytes("trainable mask", t, n as u64 * 4, n)?;
        }
        if n == 0 {
            return Ok(());
        }
        let (sx, sy) = (width as f32 / 2.0, height as f32 / 2.0);
        let cfg = StatsCfg {
            count: n as u32,
            vector: vector as u32,
            has_mask: trainable.is_some() as u32,
            sx,
            sy,
            s_mean: (sx + sy) / 2.0,
            ..Default::default()
        };
        ctx.queue.write_buffer(&self.cfg, 0, bytemuck::bytes_of(&cfg));
        let mut enc =
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("densify stats") });
        let bound = [
            &self.cfg,
            splats,
            buffer,
            trainable.unwrap_or(&self.placeholder),
            &self.grad_sum,
            &self.seen,
            &self.max_radius,
        ];
        self.kernel.dispatch(ctx, &mut enc, &bound, buffers::groups_1d(n, WORKGROUP));
        ctx.queue.submit([enc.finish()]);
        Ok(())
    }

    /// The statistics as the host's `DensifyStats` (waits for the GPU).
    pub fn read(&self, ctx: &GpuContext) -> Result<DensifyStats> {
        let n = self.count;
        Ok(DensifyStats {
            grad_sum: buffers::read::<f32>(ctx, &self.grad_sum, n)?.into_iter().map(f64::from).collect(),
            count: buffers::read::<u32>(ctx, &self.seen, n)?,
            max_radius: buffers::read::<f32>(ctx, &self.max_radius, n)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::GaussianGrads;
    use crate::train::adam::zeros_like;
    use rand::{Rng, SeedableRng};

    fn random_view(n: usize, rng: &mut impl Rng) -> (Vec<GpuSplat>, Vec<[f32; 2]>) {
        let splats = (0..n)
            .map(|_| GpuSplat {
                radius: if rng.random::<f32>() < 0.3 { 0 } else { rng.random_range(2..60) },
                ..Default::default()
            })
            .collect();
        let mean2d = (0..n).map(|_| [rng.random::<f32>() * 2e-4 - 1e-4, rng.random::<f32>() * 2e-4 - 1e-4]).collect();
        (splats, mean2d)
    }

    fn cpu_grads(
        splats: &[GpuSplat],
        mean2d: &[[f32; 2]],
        with_vector: bool,
        trainable: Option<&[bool]>,
    ) -> GaussianGrads<f32> {
        let n = splats.len();
        let g = crate::splat::Gaussians::<f32>::with_capacity(0, 0);
        let mut grads = GaussianGrads {
            params: zeros_like(&g),
            mean2d_norm: mean2d.iter().map(|m| m[0].hypot(m[1])).collect(),
            mean2d: if with_vector { mean2d.to_vec() } else { Vec::new() },
            visible: splats.iter().map(|s| s.radius > 0).collect(),
            radius: splats.iter().map(|s| s.radius as f32).collect(),
            features: None,
        };
        if let Some(t) = trainable {
            for i in (0..n).filter(|&i| !t[i]) {
                grads.mean2d_norm[i] = 0.0;
                if with_vector {
                    grads.mean2d[i] = [0.0; 2];
                }
            }
        }
        grads
    }

    #[test]
    fn statistics_match_the_cpu() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let n = 5000;
        let trainable: Vec<bool> = (0..n).map(|i| i % 5 != 2).collect();
        let mask = buffers::upload(ctx, "mask", &trainable.iter().map(|&t| t as u32).collect::<Vec<_>>());
        for (with_vector, masked) in [(true, false), (false, false), (true, true)] {
            let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
            let mut cpu = DensifyStats::new(n);
            let mut gpu = GpuDensifyStats::new(ctx, n).unwrap();
            for (w, h) in [(800u32, 600u32), (37, 23), (800, 600)] {
                let (splats, mean2d) = random_view(n, &mut rng);
                let t = masked.then_some(&trainable[..]);
                cpu.add(&cpu_grads(&splats, &mean2d, with_vector, t), w, h);
                let s = buffers::upload(ctx, "splats", &splats);
                let grad = if with_vector {
                    buffers::upload(ctx, "mean2d", mean2d.as_flattened())
                } else {
                    buffers::upload(ctx, "mean2d", &mean2d.iter().map(|m| m[0].hypot(m[1])).collect::<Vec<_>>())
                };
                let g = if with_vector { Mean2dGrad::Vector(&grad) } else { Mean2dGrad::Norm(&grad) };
                gpu.accumulate(ctx, &s, g, w, h, masked.then_some(&mask)).unwrap();
            }
            let got = gpu.read(ctx).unwrap();
            assert_eq!(got.count, cpu.count, "vector {with_vector} masked {masked}");
            assert_eq!(got.max_radius, cpu.max_radius);
            let mut worst = 0.0f64;
            for (i, &trains) in trainable.iter().enumerate() {
                let (a, b) = (got.grad_sum[i], cpu.grad_sum[i]);
                assert!((a - b).abs() <= 1e-6 * b.abs(), "Gaussian {i}: {a} vs {b}");
                worst = worst.max(if b == 0.0 { 0.0 } else { (a - b).abs() / b });
                if masked && !trains {
                    assert_eq!(a, 0.0);
                }
            }
            eprintln!("vector {with_vector} masked {masked}: grad sums within {worst:e} (relative) of the CPU's f64");
            assert!(cpu.count.contains(&3) && cpu.count.contains(&0));
        }
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut stats = GpuDensifyStats::new(ctx, 10).unwrap();
        let splats = buffers::upload(ctx, "splats", &[GpuSplat::default(); 10]);
        let few = buffers::upload(ctx, "splats", &[GpuSplat::default(); 9]);
        let norm = buffers::zeros(ctx, "norm", 40);
        assert!(stats.accumulate(ctx, &few, Mean2dGrad::Norm(&norm), 8, 8, None).is_err());
        let e = stats.accumulate(ctx, &splats, Mean2dGrad::Vector(&norm), 8, 8, None).unwrap_err();
        assert!(e.to_string().contains("mean2d"), "{e}");
        let e = stats.accumulate(ctx, &splats, Mean2dGrad::Norm(&norm), 8, 8, Some(&splats)).unwrap_err();
        assert!(e.to_string().contains("trainable"), "{e}");
        stats.accumulate(ctx, &splats, Mean2dGrad::Norm(&norm), 8, 8, None).unwrap();
        assert_eq!(stats.read(ctx).unwrap().count, vec![0; 10], "radius 0 is not visible");
    }
}
