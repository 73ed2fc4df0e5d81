//! The 3DGS image loss on the device, (1 - lambda) L1 + lambda (1 - SSIM) with its gradient
//! dL/d(colour), and PSNR: `train::loss::GsLoss` and `loss::psnr` kernel for kernel
//! (shaders/image_loss.wgsl, loss.wgsl, ssim.wgsl), so a training step needs no readback.
//! lambda = 0 is `loss::L1`, lambda = 1 is `loss::DSsim`.

use anyhow::{Result, ensure};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::reduce::{self, Reducer, SumPlan};
use crate::train::ssim;

const WORKGROUP: u32 = 256;
// Slots of the scalars buffer (image_loss.wgsl).
const SLOT_WEIGHT_SUM: u32 = 0;
const SLOT_SSIM_SUM: u32 = 1;
const SLOT_L1_SUM: u32 = 2;
const SLOT_SQUARED_ERROR: u32 = 3;
const SLOT_VALUE: u32 = 4;
const SLOT_PSNR: u32 = 5;
const SCALARS: u64 = 8;
/// Storage buffers one loss kernel binds (image_loss.wgsl).
const STORAGE_BINDINGS: u32 = 9;

/// WGSL `LossParams`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct LossParams {
    width: u32,
    height: u32,
    pixels: u32,
    has_weight: u32,
    lambda: f32,
    one_minus_lambda: f32,
    c1: f32,
    c2: f32,
    window: [[f32; 4]; 3],
    neg_lambda: f32,
    inf: f32,
    _pad: [f32; 2],
}

/// The loss of one call, on the device until read: `grad` is dL/d(colour) (h*w*3 f32),
/// `value` holds the loss as its first f32 ([`read_scalar`]). Both are overwritten by the
/// next call on the same [`GpuLoss`].
pub struct GpuLossOut<'a> {
    pub grad: &'a wgpu::Buffer,
    pub value: &'a wgpu::Buffer,
}

/// Kernels and scratch for one image size, made once and reused every step.
pub struct GpuLoss {
    width: u32,
    height: u32,
    params: wgpu::Buffer,
    /// Bound where no caller buffer is given (a binding cannot be left empty).
    placeholder: wgpu::Buffer,
    weights: wgpu::Buffer,
    scalars: wgpu::Buffer,
    moments: wgpu::Buffer,
    dplanes: wgpu::Buffer,
    terms: wgpu::Buffer,
    partials: wgpu::Buffer,
    grad: wgpu::Buffer,
    value: wgpu::Buffer,
    psnr: wgpu::Buffer,
    prepare_weights: Kernel,
    l1: Kernel,
    value_kernel: Kernel,
    squared_error: Kernel,
    psnr_kernel: Kernel,
    moments_rows: Kernel,
    ssim_map: Kernel,
    grad_rows: Kernel,
    grad_cols: Kernel,
    reducer: Reducer,
    weight_sum: SumPlan,
    ssim_sum: SumPlan,
    l1_sum: SumPlan,
    squared_error_sum: SumPlan,
}

/// Bytes a device buffer of `floats` f32 has (buffers pads tiny ones to 16).
fn buffer_bytes(floats: usize) -> u64 {
    ((floats * 4) as u64).max(16)
}

/// An error naming `what` unless `buffer` holds exactly `floats` f32.
pub(crate) fn check_len(what: &str, buffer: &wgpu::Buffer, floats: usize, shape: &str) -> Result<()> {
    ensure!(
        buffer.size() == buffer_bytes(floats),
        "{what} buffer has {} bytes but {shape} needs {} ({floats} f32)",
        buffer.size(),
        buffer_bytes(floats)
    );
    Ok(())
}

/// Reads the first f32 of `buffer` (a loss value or PSNR); waits for the GPU.
pub fn read_scalar(ctx: &GpuContext, buffer: &wgpu::Buffer) -> Result<f32> {
    Ok(buffers::read::<f32>(ctx, buffer, 1)?[0])
}

impl GpuLoss {
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<GpuLoss> {
        ensure!(width > 0 && height > 0, "GPU loss image size {width}x{height} is empty");
        let pixels = width as usize * height as usize;
        let max_groups = ctx.limits.max_compute_workgroups_per_dimension;
        ensure!(height <= max_groups, "GPU loss image height {height} passes the {max_groups}-workgroup limit");
        ensure!(pixels * 3 < (1 << 31), "GPU loss image {width}x{height} is too large to index in u32");
        // The largest scratch: 5 row-blurred planes per channel.
        let largest = pixels as u64 * 15 * 4;
        ensure!(
            largest <= ctx.limits.max_storage_buffer_binding_size,
            "GPU loss at {width}x{height} needs a {largest}-byte storage buffer but {} allows {}",
            ctx.info.name,
            ctx.limits.max_storage_buffer_binding_size
        );
        ensure!(
            ctx.limits.max_storage_buffers_per_shader_stage >= STORAGE_BINDINGS,
            "GPU loss needs {STORAGE_BINDINGS} storage buffers per kernel but {} allows {}",
            ctx.info.name,
            ctx.limits.max_storage_buffers_per_shader_stage
        );
        let prelude = include_str!("../../../../shaders/image_loss.wgsl");
        let loss = buffers::shader(
            ctx,
            "loss.wgsl",
            &format!("{prelude}\n{}", include_str!("../../../../shaders/loss.wgsl")),
        )?;
        let ssim_module = buffers::shader(
            ctx,
            "ssim.wgsl",
            &format!("{prelude}\n{}", include_str!("../../../../shaders/ssim.wgsl")),
        )?;
        let reducer = Reducer::new(ctx)?;
        let f = |n: usize| (n * 4) as u64;
        let n3 = pixels * 3;
        Ok(GpuLoss {
            width,
            height,
            params: buffers::uniform(ctx, "loss params", &Self::params(width, height, false, 0.0)),
            placeholder: buffers::zeros(ctx, "placeholder", 16),
            weights: buffers::zeros(ctx, "loss weights", f(pixels)),
            scalars: buffers::zeros(ctx, "loss scalars", SCALARS * 4),
            moments: buffers::zeros(ctx, "ssim moments", f(pixels * 15)),
            dplanes: buffers::zeros(ctx, "ssim derivatives", f(pixels * 9)),
            terms: buffers::zeros(ctx, "loss terms", f(n3)),
            partials: buffers::zeros(ctx, "loss partials", f(reduce::blocks(n3))),
            grad: buffers::zeros(ctx, "loss gradient", f(n3)),
            value: buffers::zeros(ctx, "loss value", 16),
            psnr: buffers::zeros(ctx, "psnr", 16),
            prepare_weights: Kernel::new(ctx, &loss, "prepare_weights"),
            l1: Kernel::new(ctx, &loss, "l1"),
            value_kernel: Kernel::new(ctx, &loss, "value"),
            squared_error: Kernel::new(ctx, &loss, "squared_error"),
            psnr_kernel: Kernel::new(ctx, &loss, "psnr"),
            moments_rows: Kernel::new(ctx, &ssim_module, "moments_rows"),
            ssim_map: Kernel::new(ctx, &ssim_module, "ssim_map"),
            grad_rows: Kernel::new(ctx, &ssim_module, "grad_rows"),
            grad_cols: Kernel::new(ctx, &ssim_module, "grad_cols"),
            weight_sum: reducer.plan(ctx, pixels, SLOT_WEIGHT_SUM),
            ssim_sum: reducer.plan(ctx, n3, SLOT_SSIM_SUM),
            l1_sum: reducer.plan(ctx, n3, SLOT_L1_SUM),
            squared_error_sum: reducer.plan(ctx, n3, SLOT_SQUARED_ERROR),
            reducer,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    fn params(width: u32, height: u32, has_weight: bool, lambda: f32) -> LossParams {
        let mut window = [[0.0f32; 4]; 3];
        for (k, &v) in ssim::window().iter().enumerate() {
            window[k / 4][k % 4] = v as f32;
        }
        LossParams {
            width,
            height,
            pixels: width * height,
            has_weight: has_weight as u32,
            lambda,
            one_minus_lambda: 1.0 - lambda,
            c1: ssim::C1 as f32,
            c2: ssim::C2 as f32,
            window,
            neg_lambda: -lambda,
            inf: f32::INFINITY,
            _pad: [0.0; 2],
        }
    }

    fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    fn check_images(&self, pred: &wgpu::Buffer, target: &wgpu::Buffer) -> Result<()> {
        let shape = format!("a {}x{} RGB image", self.width, self.height);
        check_len("rendered colour", pred, self.pixels() * 3, &shape)?;
        check_len("target colour", target, self.pixels() * 3, &shape)
    }

    /// The loss's binding list (image_loss.wgsl), the same for every kernel.
    fn bindings<'a>(
        &'a self,
        pred: &'a wgpu::Buffer,
        target: &'a wgpu::Buffer,
        weight: Option<&'a wgpu::Buffer>,
    ) -> [&'a wgpu::Buffer; 10] {
        [
            &self.params,
            pred,
            target,
            weight.unwrap_or(&self.placeholder),
            &self.weights,
            &self.scalars,
            &self.moments,
            &self.dplanes,
            &self.terms,
            &self.grad,
        ]
    }

    /// (1 - lambda) L1 + lambda (1 - SSIM) of `pred` against `target` (both h*w*3 f32),
    /// optionally weighted per pixel by `weight` (h*w f32; negative counts as 0), with
    /// dL/d(pred). Submits the work and returns without waiting.
    pub fn l_gs(
        &mut self,
        ctx: &GpuContext,
        pred: &wgpu::Buffer,
        target: &wgpu::Buffer,
        weight: Option<&wgpu::Buffer>,
        lambda: f32,
    ) -> Result<GpuLossOut<'_>> {
        ensure!((0.0..=1.0).contains(&lambda), "loss lambda {lambda} is outside 0..=1");
        self.check_images(pred, target)?;
        if let Some(w) = weight {
            check_len("loss weight", w, self.pixels(), &format!("a {}x{} image", self.width, self.height))?;
        }
        let params = Self::params(self.width, self.height, weight.is_some(), lambda);
        ctx.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&params));
        let all = self.bindings(pred, target, weight);
        let pixel_groups = buffers::groups_1d(self.pixels(), WORKGROUP);
        let element_groups = buffers::groups_1d(self.pixels() * 3, WORKGROUP);
        // The SSIM kernels run as an image: 64-wide rows, one layer per channel.
        let image_groups = [self.width.div_ceil(64), self.height, 3];
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("l_gs") });
        let e = &mut enc;
        self.prepare_weights.dispatch(ctx, e, &all, pixel_groups);
        self.reducer.record(ctx, e, &self.weight_sum, &self.weights, &self.partials, &self.scalars);
        self.l1.dispatch(ctx, e, &all, element_groups);
        self.reducer.record(ctx, e, &self.l1_sum, &self.terms, &self.partials, &self.scalars);
        if lambda > 0.0 {
            self.moments_rows.dispatch(ctx, e, &all, image_groups);
            self.ssim_map.dispatch(ctx, e, &all, image_groups);
            self.reducer.record(ctx, e, &self.ssim_sum, &self.terms, &self.partials, &self.scalars);
            self.grad_rows.dispatch(ctx, e, &all, image_groups);
            self.grad_cols.dispatch(ctx, e, &all, image_groups);
        }
        self.value_kernel.dispatch(ctx, e, &all, [1, 1, 1]);
        enc.copy_buffer_to_buffer(&self.scalars, SLOT_VALUE as u64 * 4, &self.value, 0, 4);
        ctx.queue.submit([enc.finish()]);
        Ok(GpuLossOut { grad: &self.grad, value: &self.value })
    }

    /// PSNR in dB of `pred` (clamped to 0..1) against `target`, both h*w*3 f32, as the first
    /// f32 of the returned buffer (+inf when they are equal). Submits without waiting.
    pub fn psnr(&mut self, ctx: &GpuContext, pred: &wgpu::Buffer, target: &wgpu::Buffer) -> Result<&wgpu::Buffer> {
        self.check_images(pred, target)?;
        let all = self.bindings(pred, target, None);
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("psnr") });
        self.squared_error.dispatch(ctx, &mut enc, &all, buffers::groups_1d(self.pixels() * 3, WORKGROUP));
        self.reducer.record(ctx, &mut enc, &self.squared_error_sum, &self.terms, &self.partials, &self.scalars);
        self.psnr_kernel.dispatch(ctx, &mut enc, &all, [1, 1, 1]);
        enc.copy_buffer_to_buffer(&self.scalars, SLOT_PSNR as u64 * 4, &self.psnr, 0, 4);
        ctx.queue.submit([enc.finish()]);
        Ok(&self.psnr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::Image;
    use crate::train::loss::{GsLoss, ImageLoss, psnr};
    use rand::{Rng, SeedableRng};

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        (0..n).map(|_| rng.random::<f32>()).collect()
    }

    fn image(w: u32, h: u32, channels: u8, data: Vec<f32>) -> Image {
        Image { width: w, height: h, channels, data }
    }

    /// Weights in 0..1 with exact zeros and negatives (which count as zero).
    fn weights(n: usize, seed: u64) -> Vec<f32> {
        random(n, seed)
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                if i % 7 == 3 {
                    0.0
                } else if i % 11 == 5 {
                    -v
                } else {
                    v
                }
            })
            .collect()
    }

    struct Gpu {
        grad: Vec<f32>,
        value: f32,
    }

    fn gpu_loss(w: u32, h: u32, pred: &[f32], target: &[f32], weight: Option<&[f32]>, lambda: f32) -> Gpu {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let mut loss = GpuLoss::new(ctx, w, h).unwrap();
        let p = buffers::upload(ctx, "pred", pred);
        let t = buffers::upload(ctx, "target", target);
        let wb = weight.map(|v| buffers::upload(ctx, "weight", v));
        let out = loss.l_gs(ctx, &p, &t, wb.as_ref(), lambda).unwrap();
        Gpu { grad: buffers::read(ctx, out.grad, pred.len()).unwrap(), value: read_scalar(ctx, out.value).unwrap() }
    }

    /// Largest |gpu - cpu| over the gradient, relative to the largest |cpu| entry.
    fn grad_error(gpu: &[f32], cpu: &[f32]) -> f64 {
        let scale = cpu.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        let err = gpu.iter().zip(cpu).fold(0.0f64, |m, (&a, &b)| m.max((a as f64 - b as f64).abs()));
        err / scale
    }

    #[test]
    fn l_gs_matches_the_cpu_loss_with_and_without_weights() {
        for (w, h) in [(37u32, 23u32), (8, 13), (64, 48)] {
            let n = (w * h) as usize;
            let pred = random(n * 3, 1);
            let target = random(n * 3, 2);
            let wts = weights(n, 3);
            let t_img = image(w, h, 3, target.clone());
            let m_img = image(w, h, 1, wts.clone());
            for lambda in [0.2f32, 0.0, 1.0] {
                for weighted in [false, true] {
                    let (cpu_value, cpu_grad) =
                        GsLoss { lambda }.eval(&pred, &t_img, weighted.then_some(&m_img)).unwrap();
                    let gpu = gpu_loss(w, h, &pred, &target, weighted.then_some(&wts[..]), lambda);
                    let rel = (gpu.value as f64 - cpu_value).abs() / cpu_value.abs();
                    let gerr = grad_error(&gpu.grad, &cpu_grad);
                    let case = format!("{w}x{h} lambda {lambda} weighted {weighted}");
                    eprintln!("{case}: value rel error {rel:e}, gradient error {gerr:e} of its scale");
                    assert!(rel < 1e-6, "{case}: value {} vs {cpu_value} (rel {rel:e})", gpu.value);
                    assert!(gerr < 1e-6, "{case}: gradient error {gerr:e} of its scale");
                }
            }
        }
    }

    #[test]
    fn a_transparent_target_region_weights_nothing() {
        // All weights zero: the CPU loss is lambda (SSIM counts as 0) with a zero gradient.
        let (w, h) = (12, 9);
        let n = 12 * 9;
        let pred = random(n * 3, 4);
        let target = random(n * 3, 5);
        let gpu = gpu_loss(w, h, &pred, &target, Some(&vec![-1.0; n]), 0.2);
        let (cpu_value, _) =
            GsLoss { lambda: 0.2 }.eval(&pred, &image(w, h, 3, target), Some(&image(w, h, 1, vec![-1.0; n]))).unwrap();
        assert!((gpu.value as f64 - cpu_value).abs() < 1e-7, "{} vs {cpu_value}", gpu.value);
        assert!(gpu.grad.iter().all(|&g| g == 0.0));
    }

    #[test]
    fn ssim_gradient_matches_finite_differences_of_the_gpu_value() {
        // D-SSIM alone (lambda 1), weighted, on an image small enough for f32 differences.
        let (w, h) = (9u32, 7u32);
        let n = (w * h) as usize;
        let pred = random(n * 3, 6);
        let target = random(n * 3, 7);
        let wts = weights(n, 8);
        let base = gpu_loss(w, h, &pred, &target, Some(&wts), 1.0);
        let eps = 1e-2f32;
        let scale = base.grad.iter().fold(0.0f32, |m, &v| m.max(v.abs()));
        for i in (0..n * 3).step_by(5) {
            let mut x = pred.clone();
            x[i] += eps;
            let up = gpu_loss(w, h, &x, &target, Some(&wts), 1.0).value as f64;
            x[i] -= 2.0 * eps;
            let down = gpu_loss(w, h, &x, &target, Some(&wts), 1.0).value as f64;
            let fd = (up - down) / (2.0 * eps as f64);
            let g = base.grad[i] as f64;
            assert!((fd - g).abs() < 0.02 * scale as f64 + 0.02 * g.abs(), "entry {i}: fd {fd} vs {g}");
        }
    }

    #[test]
    fn the_loss_repeats_bit_for_bit() {
        let (w, h) = (37u32, 23u32);
        let n = (w * h) as usize;
        let (pred, target, wts) = (random(n * 3, 9), random(n * 3, 10), weights(n, 11));
        let a = gpu_loss(w, h, &pred, &target, Some(&wts), 0.2);
        let b = gpu_loss(w, h, &pred, &target, Some(&wts), 0.2);
        assert_eq!(a.value.to_bits(), b.value.to_bits());
        assert!(a.grad.iter().zip(&b.grad).all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    #[test]
    fn psnr_matches_the_cpu() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let (w, h) = (37u32, 23u32);
        let n = (w * h) as usize;
        // Some values outside 0..1, which PSNR clamps.
        let pred: Vec<f32> = random(n * 3, 12).iter().map(|v| v * 1.2 - 0.1).collect();
        let target = random(n * 3, 13);
        let mut loss = GpuLoss::new(ctx, w, h).unwrap();
        let (p, t) = (buffers::upload(ctx, "pred", &pred), buffers::upload(ctx, "target", &target));
        let gpu = read_scalar(ctx, loss.psnr(ctx, &p, &t).unwrap()).unwrap() as f64;
        let cpu = psnr(&pred, &image(w, h, 3, target.clone())).unwrap();
        assert!((gpu - cpu).abs() < 1e-4, "{gpu} vs {cpu}");
        assert_eq!(read_scalar(ctx, loss.psnr(ctx, &t, &t).unwrap()).unwrap(), f32::INFINITY);
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        assert!(GpuLoss::new(ctx, 0, 4).is_err());
        let mut loss = GpuLoss::new(ctx, 5, 4).unwrap();
        let good = buffers::zeros(ctx, "good", 5 * 4 * 3 * 4);
        let short = buffers::zeros(ctx, "short", 5 * 3 * 3 * 4);
        let e = loss.l_gs(ctx, &short, &good, None, 0.2).err().expect("a short rendered buffer");
        assert!(e.to_string().contains("rendered colour"), "{e}");
        let e = loss.l_gs(ctx, &good, &short, None, 0.2).err().expect("a short target buffer");
        assert!(e.to_string().contains("target colour"), "{e}");
        let e = loss.l_gs(ctx, &good, &good, Some(&good), 0.2).err().expect("an RGB-sized weight");
        assert!(e.to_string().contains("weight"), "{e}");
        assert!(loss.l_gs(ctx, &good, &good, None, 1.5).is_err());
        assert!(loss.psnr(ctx, &good, &short).is_err());
        assert!(loss.l_gs(ctx, &good, &good, None, 0.2).is_ok());
    }

    /// Milliseconds per call at 800x800 (a measurement, not a check): run with
    /// `cargo test -p iceg-nodes --lib raster::gpu::loss -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn time_l_gs_and_psnr_at_800x800() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let (w, h) = (800u32, 800u32);
        let n = (w * h) as usize;
        let (p, t) =
            (buffers::upload(ctx, "pred", &random(n * 3, 1)), buffers::upload(ctx, "target", &random(n * 3, 2)));
        let wb = buffers::upload(ctx, "weight", &weights(n, 3));
        let mut loss = GpuLoss::new(ctx, w, h).unwrap();
        let mut time = |label: &str, f: &mut dyn FnMut(&mut GpuLoss)| {
            f(&mut loss);
            ctx.wait().unwrap();
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let start = std::time::Instant::now();
                f(&mut loss);
                ctx.wait().unwrap();
                best = best.min(start.elapsed().as_secs_f64() * 1e3);
            }
            eprintln!("{label} at {w}x{h} on {}: {best:.1} ms (best of 5)", ctx.describe());
        };
        time("l_gs lambda 0.2", &mut |l| {
            l.l_gs(ctx, &p, &t, None, 0.2).unwrap();
        });
        time("l_gs lambda 0.2 weighted", &mut |l| {
            l.l_gs(ctx, &p, &t, Some(&wb), 0.2).unwrap();
        });
        time("l_gs lambda 0 (L1)", &mut |l| {
            l.l_gs(ctx, &p, &t, None, 0.0).unwrap();
        });
        time("psnr", &mut |l| {
            l.psnr(ctx, &p, &t).unwrap();
        });
        let target = Image { width: w, height: h, channels: 3, data: random(n * 3, 2) };
        let pred = random(n * 3, 1);
        let start = std::time::Instant::now();
        GsLoss::default().eval(&pred, &target, None).unwrap();
        eprintln!("CPU GsLoss at {w}x{h}: {:.1} ms (one run)", start.elapsed().as_secs_f64() * 1e3);
    }
}
