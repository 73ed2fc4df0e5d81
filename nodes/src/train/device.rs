//! The training loop on the GPU: the Gaussians, Adam's moments, the targets, the loss and
//! the densification statistics stay on the device, and a step submits the forward, the
//! L_GS loss and its gradient, the backward, the optional opacity penalty, the statistics
//! and Adam without waiting. The host reads back only what it needs: the Gaussians, moments
//! and statistics when density control runs (on its schedule, on the host as the CPU
//! trainer does it), each step's loss and PSNR every `READ_EVERY` steps (progress and the
//! divergence check), and the Gaussians at the end.
//!
//! It follows `trainer::train` step for step (view order, random backgrounds, SH schedule,
//! density control), with the GS loss; only the floating-point results differ from the CPU
//! rasteriser's, within the conformance suite's tolerances.

use std::collections::BTreeMap;

use anyhow::{Result, bail, ensure};
use rand::{Rng, SeedableRng};

use crate::node::Progress;
use crate::raster::gpu::GpuContext;
use crate::raster::gpu::adam::GpuAdam;
use crate::raster::gpu::background::GpuRecomposite;
use crate::raster::gpu::backward;
use crate::raster::gpu::buffers;
use crate::raster::gpu::forward;
use crate::raster::gpu::layout::{GpuGaussians, GpuView};
use crate::raster::gpu::loss::GpuLoss;
use crate::raster::gpu::opacity_reg::GpuOpacityPenalty;
use crate::raster::gpu::rasterizer::GpuRasterizer;
use crate::raster::gpu::stats::{GpuDensifyStats, Mean2dGrad};
use crate::splat::Gaussians;
use crate::train::adam::Adam;
use crate::train::densify;
use crate::train::densify::DensifyStats;
use crate::train::loss::{pixel_weights, target_rgb};
use crate::train::trainer::{self, DensityStep, TrainConfig, TrainSummary, TrainView};

/// Losses and PSNRs are read back (one small copy) this often.
const READ_EVERY: u64 = 100;

/// Everything density control changes the size of.
struct DeviceState {
    params: GpuGaussians,
    adam: GpuAdam,
    stats: GpuDensifyStats,
    trainable: Option<wgpu::Buffer>,
}

impl DeviceState {
    /// `g` on the device with `adam`; `stats` carried over, or fresh ones (zero) when None.
    fn upload(
        ctx: &GpuContext,
        g: &Gaussians<f32>,
        adam: GpuAdam,
        stats: Option<GpuDensifyStats>,
        trainable: Option<&[bool]>,
    ) -> Result<Self> {
        let mask = trainable.map(|t| {
            let flags: Vec<u32> = t.iter().map(|&b| b as u32).collect();
            buffers::upload(ctx, "trainable", &flags)
        });
        let stats = match stats {
            Some(s) => s,
            None => GpuDensifyStats::new(ctx, g.len())?,
        };
        Ok(DeviceState { params: GpuGaussians::upload(ctx, g), adam, stats, trainable: mask })
    }
}

/// `trainer::train` with the GS loss (`lambda` weighs D-SSIM), on the GPU.
pub fn train_on_device(
    gpu: &GpuRasterizer,
    gaussians: &mut Gaussians<f32>,
    views: &[TrainView],
    lambda: f32,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<TrainSummary> {
    trainer::check_views(views)?;
    gaussians.check_shapes()?;
    ensure!(cfg.extent > 0.0 && cfg.extent.is_finite(), "scene extent {} must be positive", cfg.extent);
    ensure!((0.0..=1.0).contains(&lambda), "loss lambda {lambda} is outside 0..=1");
    let ctx = gpu.context();
    let mut trainable = cfg.trainable.clone();
    if let Some(t) = &trainable {
        ensure!(t.len() == gaussians.len(), "{} trainable flags for {} Gaussians", t.len(), gaussians.len());
    }
    // Targets and loss weights live on the device for the whole run.
    let targets: Vec<wgpu::Buffer> =
        views.iter().map(|v| buffers::upload(ctx, "target", &target_rgb(v.target))).collect();
    let weights: Vec<Option<wgpu::Buffer>> = views
        .iter()
        .map(|v| v.mask.map(|m| buffers::upload(ctx, "loss weight", &pixel_weights(Some(m), v.target.pixel_count()).0)))
        .collect();
    let alphas: Vec<Option<wgpu::Buffer>> = views
        .iter()
        .map(|v| v.alpha.filter(|_| cfg.random_background).map(|a| buffers::upload(ctx, "target alpha", &a.data)))
        .collect();
    // Kernels and scratch per image size.
    let mut losses: BTreeMap<(u32, u32), (GpuLoss, GpuRecomposite)> = BTreeMap::new();
    for v in views {
        let size = (v.camera.width, v.camera.height);
        if let std::collections::btree_map::Entry::Vacant(e) = losses.entry(size) {
            e.insert((GpuLoss::new(ctx, size.0, size.1)?, GpuRecomposite::new(ctx, size.0, size.1)?));
        }
    }
    let mut penalty = if cfg.opacity_reg > 0.0 { Some(GpuOpacityPenalty::new(ctx)?) } else { None };

    let mut rng = rand_pcg::Pcg64::seed_from_u64(cfg.seed);
    let mut background_rng = rand_pcg::Pcg64::seed_from_u64(cfg.seed ^ 0xb6c0_u64);
    let mut state = {
        let adam = GpuAdam::upload(ctx, &Adam::new(cfg.adam.clone(), gaussians))?;
        DeviceState::upload(ctx, gaussians, adam, None, trainable.as_deref())?
    };
    // Each step's loss and PSNR, copied on the device into these and read in batches.
    let history = |label| buffers::zeros(ctx, label, cfg.iters.max(1) * 4);
    let (loss_history, psnr_history) = (history("loss history"), history("psnr history"));
    let (mut values, mut psnrs): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    let mut totals = densify::DensifyReport::default();
    let mut order = trainer::ViewOrder::default();
    // The host copy is stale between read-backs; only its length and SH degree are used.
    let mut count = gaussians.len();
    progress.set_steps(cfg.iters);
    for step in 0..cfg.iters {
        let view_index = order.next(views.len(), &mut rng);
        let view = views[view_index];
        let mut rs = trainer::settings(cfg, gaussians, step);
        let (loss, recomposite) =
            losses.get_mut(&(view.camera.width, view.camera.height)).expect("kernels per view size");
        let target = match &alphas[view_index] {
            Some(alpha) => {
                let bg: [f64; 3] = std::array::from_fn(|_| background_rng.random());
                rs.background = bg;
                recomposite.run(ctx, &targets[view_index], alpha, cfg.background, bg)?
            }
            None => &targets[view_index],
        };
        let degree = rs.sh_degree(gaussians.sh_degree);
        let gv = GpuView::new(view.camera, &rs, degree, gaussians.coeffs_per_channel() as u32, count as u32, 0);
        let (frame, saved) = forward::forward(ctx, &state.params, &gv, None)?;
        let out = loss.l_gs(ctx, &frame.color, target, weights[view_index].as_ref(), lambda)?;
        let grads = backward::backward(ctx, &state.params, &saved, out.grad, None, None)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(out.value, 0, &loss_history, step * 4, 4);
        ctx.queue.submit([enc.finish()]);
        let psnr = loss.psnr(ctx, &frame.color, target)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(psnr, 0, &psnr_history, step * 4, 4);
        ctx.queue.submit([enc.finish()]);
        if let Some(p) = penalty.as_mut() {
            p.add(ctx, &grads.params, &state.params, cfg.opacity_reg)?;
        }
        let s = step + 1;
        if let Some(d) = &cfg.densify
            && s < d.until_step
        {
            state.stats.accumulate(
                ctx,
                &saved.splats,
                Mean2dGrad::Vector(&grads.mean2d),
                view.camera.width,
                view.camera.height,
                state.trainable.as_ref(),
            )?;
        }
        state.adam.step(ctx, &state.params, &grads.params, state.trainable.as_ref())?;
        if let Some(due) = DensityStep::after(cfg, s) {
            // Density control on the host, with the CPU trainer's code.
            let mut g = state.params.download(ctx)?;
            let mut adam = state.adam.download(ctx)?;
            // Read back only when densifying (an opacity reset alone does not use them).
            let mut stats = if due.densify { state.stats.read(ctx)? } else { DensifyStats::new(0) };
            due.apply(cfg, s, &mut g, &mut adam, &mut stats, &mut rng, trainable.as_mut(), &mut totals);
            count = g.len();
            let adam = GpuAdam::upload(ctx, &adam)?;
            // Density control starts the statistics afresh; an opacity reset alone keeps them.
            let stats = if due.densify { None } else { Some(state.stats) };
            state = DeviceState::upload(ctx, &g, adam, stats, trainable.as_deref())?;
            *gaussians = g;
        }
        if s % READ_EVERY == 0 || s == cfg.iters {
            let from = values.len();
            let n = s as usize;
            values = read_prefix(ctx, &loss_history, n)?;
            psnrs = read_prefix(ctx, &psnr_history, n)?;
            if let Some(bad) = values[from..].iter().position(|v| !v.is_finite()) {
                bail!("training diverged at step {}: loss is {}", from + bad + 1, values[from + bad]);
            }
            progress.step(s, &format!("loss {:.4}  psnr {:.2}  gaussians {count}", values[n - 1], psnrs[n - 1]));
        }
    }
    *gaussians = state.params.download(ctx)?;
    let mut ema = 0.0;
    for (i, &v) in values.iter().enumerate() {
        ema = if i == 0 { v as f64 } else { 0.4 * v as f64 + 0.6 * ema };
    }
    let recent = &psnrs[psnrs.len().saturating_sub(views.len())..];
    Ok(TrainSummary {
        steps: cfg.iters,
        loss_ema: ema,
        train_psnr: recent.iter().map(|&p| p as f64).sum::<f64>() / recent.len().max(1) as f64,
        gaussians: gaussians.len(),
        cloned: totals.cloned,
        split: totals.split,
        pruned: totals.pruned,
    })
}

fn read_prefix(ctx: &GpuContext, b: &wgpu::Buffer, n: usize) -> Result<Vec<f32>> {
    buffers::read::<f32>(ctx, b, n)
}
