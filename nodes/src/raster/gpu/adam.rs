//! Adam on the device (`shaders/adam.wgsl`): `train::adam::Adam::step` for every parameter
//! group of a [`GpuGaussians`], with the same per-group rates, position schedule, betas,
//! eps and bias corrections (computed on the host exactly as the CPU computes them), and a
//! per-Gaussian trainable mask under which frozen Gaussians keep their bytes and moments.

use anyhow::{Result, ensure};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::layout::GpuGaussians;
use crate::train::adam::{Adam, AdamConfig, Group};

const WORKGROUP: u32 = 256;

/// WGSL `AdamStep`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct AdamStep {
    count: u32,
    stride: u32,
    split: u32,
    has_mask: u32,
    step_a: f32,
    step_b: f32,
    train_a: u32,
    train_b: u32,
    b1: f32,
    one_minus_b1: f32,
    b2: f32,
    one_minus_b2: f32,
    inv_bc2_sqrt: f32,
    eps: f32,
    _pad: [u32; 2],
}

/// One buffer of `GpuGaussians` and the groups its parts belong to.
#[derive(Clone, Copy)]
enum Part {
    Means,
    Scales,
    Rotations,
    Opacity,
    Sh,
}

const PARTS: [Part; 5] = [Part::Means, Part::Scales, Part::Rotations, Part::Opacity, Part::Sh];

impl Part {
    /// Elements per Gaussian, and the groups of the first 3 (or all) and of the rest.
    fn shape(self, coeffs: usize) -> (usize, Group, Group) {
        match self {
            Part::Means => (3, Group::Means, Group::Means),
            Part::Scales => (3, Group::Scales, Group::Scales),
            Part::Rotations => (4, Group::Rotations, Group::Rotations),
            Part::Opacity => (1, Group::Opacity, Group::Opacity),
            Part::Sh => (coeffs * 3, Group::ShDc, Group::ShRest),
        }
    }

    fn buffer(self, g: &GpuGaussians) -> &wgpu::Buffer {
        match self {
            Part::Means => &g.means,
            Part::Scales => &g.log_scales,
            Part::Rotations => &g.rotations,
            Part::Opacity => &g.opacity_logits,
            Part::Sh => &g.sh,
        }
    }
}

/// Adam state on the device: moments shaped like the parameters, and the step count.
pub struct GpuAdam {
    pub config: AdamConfig,
    /// Steps taken so far (as `Adam::step`).
    pub step: u64,
    pub m: GpuGaussians,
    pub v: GpuGaussians,
    kernel: Kernel,
    /// One uniform per part, rewritten each step.
    uniforms: Vec<wgpu::Buffer>,
    placeholder: wgpu::Buffer,
}

impl GpuAdam {
    /// Fresh state (zero moments, step 0) for `params`.
    pub fn new(ctx: &GpuContext, params: &GpuGaussians, config: AdamConfig) -> Result<GpuAdam> {
        let zeros = || GpuGaussians::zeros_like(ctx, params.count, params.sh_degree);
        Self::with_state(ctx, config, 0, zeros(), zeros())
    }

    /// The device copy of a host optimiser (after density control reshaped it on the host).
    pub fn upload(ctx: &GpuContext, adam: &Adam) -> Result<GpuAdam> {
        ensure!(adam.m.len() == adam.v.len(), "Adam moments have {} and {} Gaussians", adam.m.len(), adam.v.len());
        let (m, v) = (GpuGaussians::upload(ctx, &adam.m), GpuGaussians::upload(ctx, &adam.v));
        Self::with_state(ctx, adam.config.clone(), adam.step, m, v)
    }

    fn with_state(ctx: &GpuContext, config: AdamConfig, step: u64, m: GpuGaussians, v: GpuGaussians) -> Result<Self> {
        let module = buffers::shader(ctx, "adam.wgsl", include_str!("../../../../shaders/adam.wgsl"))?;
        Ok(GpuAdam {
            config,
            step,
            m,
            v,
            kernel: Kernel::new(ctx, &module, "step"),
            uniforms: PARTS.iter().map(|_| buffers::uniform(ctx, "adam step", &AdamStep::default())).collect(),
            placeholder: buffers::zeros(ctx, "placeholder", 16),
        })
    }

    /// The host optimiser with this state (for density control on the host). Waits for the GPU.
    pub fn download(&self, ctx: &GpuContext) -> Result<Adam> {
        Ok(Adam { config: self.config.clone(), step: self.step, m: self.m.download(ctx)?, v: self.v.download(ctx)? })
    }

    /// One Adam step of every unfrozen group of `params` along `grads` (same shape). With
    /// `trainable` (one u32 per Gaussian, 0 = frozen), frozen Gaussians are not touched.
    /// Submits without waiting.
    pub fn step(
        &mut self,
        ctx: &GpuContext,
        params: &GpuGaussians,
        grads: &GpuGaussians,
        trainable: Option<&wgpu::Buffer>,
    ) -> Result<()> {
        let n = self.m.count;
        ensure!(params.count == n, "GPU Adam holds moments for {n} Gaussians but got {} parameters", params.count);
        ensure!(grads.count == n, "GPU Adam got {} gradients for {n} Gaussians", grads.count);
        ensure!(
            params.sh_degree == self.m.sh_degree && grads.sh_degree == self.m.sh_degree,
            "GPU Adam moments have SH degree {} but parameters {} and gradients {}",
            self.m.sh_degree,
            params.sh_degree,
            grads.sh_degree
        );
        if let Some(t) = trainable {
            let bytes = (n as u64 * 4).max(16);
            ensure!(
                t.size() == bytes,
                "trainable mask buffer has {} bytes but {n} Gaussians need {bytes} (one u32 each)",
                t.size()
            );
        }
        let c = &self.config;
        // The CPU's constants (Adam::step), bit for bit.
        let t = (self.step + 1) as f64;
        let (b1, b2) = (c.beta1 as f32, c.beta2 as f32);
        let bc1 = (1.0 - (b1 as f64).powf(t)) as f32;
        let base = AdamStep {
            has_mask: trainable.is_some() as u32,
            b1,
            one_minus_b1: 1.0 - b1,
            b2,
            one_minus_b2: 1.0 - b2,
            inv_bc2_sqrt: (1.0 / (1.0 - (b2 as f64).powf(t)).sqrt()) as f32,
            eps: c.eps as f32,
            ..Default::default()
        };
        let step_size = |g: Group| c.lr.at(g, self.step) as f32 / bc1;
        let coeffs = params.coeffs_per_channel();
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("adam") });
        for (part, uniform) in PARTS.iter().zip(&self.uniforms) {
            let (stride, a, b) = part.shape(coeffs);
            let (train_a, train_b) = (!c.is_frozen(a), !c.is_frozen(b));
            if n == 0 || !(train_a || train_b) {
                continue;
            }
            let cfg = AdamStep {
                count: (n * stride) as u32,
                stride: stride as u32,
                split: stride.min(3) as u32,
                step_a: step_size(a),
                step_b: step_size(b),
                train_a: train_a as u32,
                train_b: train_b as u32,
                ..base
            };
            ctx.queue.write_buffer(uniform, 0, bytemuck::bytes_of(&cfg));
            let bound = [
                uniform,
                part.buffer(params),
                part.buffer(grads),
                part.buffer(&self.m),
                part.buffer(&self.v),
                trainable.unwrap_or(&self.placeholder),
            ];
            self.kernel.dispatch(ctx, &mut enc, &bound, buffers::groups_1d(n * stride, WORKGROUP));
        }
        ctx.queue.submit([enc.finish()]);
        self.step += 1;
        Ok(())
    }

    /// Zeroes the opacity moments (after an opacity reset, as `Adam::reset_opacity_state`).
    pub fn reset_opacity_state(&self, ctx: &GpuContext) {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&self.m.opacity_logits, 0, None);
        enc.clear_buffer(&self.v.opacity_logits, 0, None);
        ctx.queue.submit([enc.finish()]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::gpu::layout::GpuSplat;
    use crate::raster::gpu::stats::{GpuDensifyStats, Mean2dGrad};
    use crate::splat::Gaussians;
    use crate::train::adam::zeros_like;
    use rand::{Rng, SeedableRng};

    fn random_gaussians(n: usize, sh_degree: u32, rng: &mut impl Rng) -> Gaussians<f32> {
        let mut v = |scale: f32| rng.random::<f32>() * 2.0 * scale - scale;
        let per = crate::splat::sh_coeffs(sh_degree) * 3;
        let mut g = Gaussians::<f32>::with_capacity(sh_degree, n);
        for _ in 0..n {
            g.means.push([v(3.0), v(3.0), v(3.0)]);
            g.log_scales.push([v(4.0), v(4.0), v(4.0)]);
            g.rotations.push([v(1.0), v(1.0), v(1.0), v(1.0)]);
            g.opacity_logits.push(v(5.0));
            g.sh.extend((0..per).map(|_| v(1.0)));
        }
        g
    }

    /// Gradients over several magnitudes, some exactly zero.
    fn random_grads(like: &Gaussians<f32>, rng: &mut impl Rng) -> Gaussians<f32> {
        let mut g = random_gaussians(like.len(), like.sh_degree, rng);
        let mut scale = |x: &mut f32| {
            let k: f32 = rng.random();
            *x = if k < 0.1 { 0.0 } else { *x * 10f32.powi((k * 8.0) as i32 - 6) };
        };
        g.means.iter_mut().flatten().for_each(&mut scale);
        g.log_scales.iter_mut().flatten().for_each(&mut scale);
        g.rotations.iter_mut().flatten().for_each(&mut scale);
        g.opacity_logits.iter_mut().for_each(&mut scale);
        g.sh.iter_mut().for_each(&mut scale);
        g
    }

    fn flat(g: &Gaussians<f32>) -> Vec<f32> {
        let mut out = g.means.as_flattened().to_vec();
        out.extend(g.log_scales.as_flattened());
        out.extend(g.rotations.as_flattened());
        out.extend(&g.opacity_logits);
        out.extend(&g.sh);
        out
    }

    /// Largest |a - b| / |b| (entries where b is 0 must match exactly) and the share of
    /// entries that are bit-identical.
    fn compare(a: &Gaussians<f32>, b: &Gaussians<f32>) -> (f64, f64) {
        let (a, b) = (flat(a), flat(b));
        let mut worst = 0.0f64;
        let mut same = 0;
        for (&x, &y) in a.iter().zip(&b) {
            same += (x.to_bits() == y.to_bits()) as usize;
            let rel = if y == 0.0 { if x == 0.0 { 0.0 } else { f64::INFINITY } } else { ((x - y) / y).abs() as f64 };
            worst = worst.max(rel);
        }
        (worst, same as f64 / a.len() as f64)
    }

    struct Run {
        params: Gaussians<f32>,
        adam: Adam,
    }

    /// `steps` steps on the CPU and on the GPU from the same start and gradients; the CPU
    /// sees zero gradients for untrainable Gaussians (trainer::keep_trainable).
    fn run_both(config: AdamConfig, trainable: Option<&[bool]>, steps: usize, seed: u64) -> (Run, Run, Gaussians<f32>) {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let start = random_gaussians(1000, 3, &mut rng);
        let mut cpu_params = start.clone();
        let mut cpu = Adam::new(config.clone(), &start);
        let gpu_params = GpuGaussians::upload(ctx, &start);
        let mut gpu = GpuAdam::new(ctx, &gpu_params, config).unwrap();
        let mask =
            trainable.map(|t| buffers::upload(ctx, "trainable", &t.iter().map(|&b| b as u32).collect::<Vec<_>>()));
        for _ in 0..steps {
            let grads = random_grads(&start, &mut rng);
            gpu.step(ctx, &gpu_params, &GpuGaussians::upload(ctx, &grads), mask.as_ref()).unwrap();
            let mut masked = grads.clone();
            if let Some(t) = trainable {
                let k = masked.coeffs_per_channel() * 3;
                for i in (0..t.len()).filter(|&i| !t[i]) {
                    masked.means[i] = [0.0; 3];
                    masked.log_scales[i] = [0.0; 3];
                    masked.rotations[i] = [0.0; 4];
                    masked.opacity_logits[i] = 0.0;
                    masked.sh[i * k..(i + 1) * k].fill(0.0);
                }
            }
            cpu.step(&mut cpu_params, &masked);
        }
        let gpu_run = Run { params: gpu_params.download(ctx).unwrap(), adam: gpu.download(ctx).unwrap() };
        (Run { params: cpu_params, adam: cpu }, gpu_run, start)
    }

    fn config() -> AdamConfig {
        let mut c = AdamConfig::inria(2.5);
        // A schedule short enough to reach its final rate within the run.
        c.lr.means_decay_steps = 6;
        c
    }

    #[test]
    fn ten_steps_match_the_cpu_adam() {
        let (cpu, gpu, _) = run_both(config(), None, 10, 1);
        assert_eq!(gpu.adam.step, 10);
        for (what, a, b) in [
            ("parameters", &gpu.params, &cpu.params),
            ("first moments", &gpu.adam.m, &cpu.adam.m),
            ("second moments", &gpu.adam.v, &cpu.adam.v),
        ] {
            let (worst, same) = compare(a, b);
            eprintln!("{what}: max rel error {worst:e}, {:.4}% bit-identical", same * 100.0);
            assert!(worst < 1e-6, "{what}: max relative error {worst:e}");
        }
    }

    #[test]
    fn frozen_groups_and_gaussians_keep_their_bytes() {
        let mut c = config();
        c.frozen = vec![Group::Means, Group::Opacity, Group::ShRest];
        let trainable: Vec<bool> = (0..1000).map(|i| i % 3 != 1).collect();
        let (cpu, gpu, start) = run_both(c, Some(&trainable), 6, 2);
        let (worst, _) = compare(&gpu.params, &cpu.params);
        assert!(worst < 1e-6, "trainable parts: max relative error {worst:e}");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(gpu.params.means.as_flattened()), bits(start.means.as_flattened()));
        assert_eq!(bits(&gpu.params.opacity_logits), bits(&start.opacity_logits));
        let k = start.coeffs_per_channel() * 3;
        for (i, &trains) in trainable.iter().enumerate() {
            let sh = |g: &Gaussians<f32>| bits(&g.sh[i * k..(i + 1) * k]);
            if trains {
                assert_ne!(sh(&gpu.params)[..3], sh(&start)[..3], "Gaussian {i}: DC trains");
                assert_eq!(sh(&gpu.params)[3..], sh(&start)[3..], "Gaussian {i}: bands 1..3 are frozen");
            } else {
                assert_eq!(sh(&gpu.params), sh(&start), "Gaussian {i} is frozen");
                assert_eq!(bits(&gpu.params.log_scales[i]), bits(&start.log_scales[i]));
                assert_eq!(bits(&gpu.params.rotations[i]), bits(&start.rotations[i]));
                assert!(gpu.adam.m.log_scales[i] == [0.0; 3] && gpu.adam.v.sh[i * k] == 0.0, "no moments");
            }
        }
        assert!(gpu.adam.m.means.iter().all(|m| *m == [0.0; 3]), "frozen groups keep no moments");
    }

    #[test]
    fn steps_repeat_bit_for_bit_and_state_round_trips() {
        let (_, a, _) = run_both(config(), None, 3, 3);
        let (_, b, _) = run_both(config(), None, 3, 3);
        assert_eq!(
            flat(&a.params).iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            flat(&b.params).iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let gpu = GpuAdam::upload(ctx, &a.adam).unwrap();
        let back = gpu.download(ctx).unwrap();
        assert_eq!((back.step, &back.m, &back.v, &back.config), (a.adam.step, &a.adam.m, &a.adam.v, &a.adam.config));
        gpu.reset_opacity_state(ctx);
        let reset = gpu.download(ctx).unwrap();
        assert!(reset.m.opacity_logits.iter().chain(&reset.v.opacity_logits).all(|&v| v == 0.0));
        assert_eq!(reset.m.sh, a.adam.m.sh);
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        let g = random_gaussians(10, 1, &mut rng);
        let params = GpuGaussians::upload(ctx, &g);
        let mut adam = GpuAdam::new(ctx, &params, config()).unwrap();
        let fewer = GpuGaussians::upload(ctx, &random_gaussians(9, 1, &mut rng));
        let e = adam.step(ctx, &params, &fewer, None).unwrap_err();
        assert!(e.to_string().contains("gradients"), "{e}");
        let e = adam.step(ctx, &fewer, &params, None).unwrap_err();
        assert!(e.to_string().contains("parameters"), "{e}");
        let other_degree = GpuGaussians::upload(ctx, &zeros_like(&random_gaussians(10, 2, &mut rng)));
        assert!(adam.step(ctx, &params, &other_degree, None).is_err());
        let short_mask = buffers::upload(ctx, "mask", &[1u32; 9]);
        let e = adam.step(ctx, &params, &params_like(ctx, &g), Some(&short_mask)).unwrap_err();
        assert!(e.to_string().contains("trainable"), "{e}");
        assert_eq!(adam.step, 0, "failed steps do not count");
        adam.step(ctx, &params, &params_like(ctx, &g), None).unwrap();
        assert_eq!(adam.step, 1);
    }

    fn params_like(ctx: &GpuContext, g: &Gaussians<f32>) -> GpuGaussians {
        GpuGaussians::upload(ctx, &zeros_like(g))
    }

    /// Milliseconds per Adam step and per statistics update at 100k Gaussians, SH degree 3
    /// (a measurement, not a check): `-- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn time_a_step_at_100k_gaussians() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let g = random_gaussians(100_000, 3, &mut rng);
        let grads = random_grads(&g, &mut rng);
        let (params, device_grads) = (GpuGaussians::upload(ctx, &g), GpuGaussians::upload(ctx, &grads));
        let mask = buffers::upload(ctx, "mask", &vec![1u32; g.len()]);
        let mut adam = GpuAdam::new(ctx, &params, config()).unwrap();
        let mut stats = GpuDensifyStats::new(ctx, g.len()).unwrap();
        let splats = buffers::upload(ctx, "splats", &vec![GpuSplat { radius: 3, ..Default::default() }; g.len()]);
        let mean2d = buffers::zeros(ctx, "mean2d", g.len() as u64 * 8);
        let mut best = [f64::INFINITY; 3];
        for _ in 0..6 {
            for (k, b) in best.iter_mut().enumerate() {
                let start = std::time::Instant::now();
                match k {
                    0 => adam.step(ctx, &params, &device_grads, None).unwrap(),
                    1 => adam.step(ctx, &params, &device_grads, Some(&mask)).unwrap(),
                    _ => stats.accumulate(ctx, &splats, Mean2dGrad::Vector(&mean2d), 800, 800, None).unwrap(),
                }
                ctx.wait().unwrap();
                *b = b.min(start.elapsed().as_secs_f64() * 1e3);
            }
        }
        eprintln!(
            "on {}, 100k Gaussians SH 3: Adam {:.1} ms, masked Adam {:.1} ms, densify stats {:.2} ms (best of 6)",
            ctx.describe(),
            best[0],
            best[1],
            best[2]
        );
        let mut cpu = Adam::new(config(), &g);
        let mut p = g.clone();
        let start = std::time::Instant::now();
        cpu.step(&mut p, &grads);
        eprintln!("CPU Adam step: {:.1} ms (one run)", start.elapsed().as_secs_f64() * 1e3);
    }
}
