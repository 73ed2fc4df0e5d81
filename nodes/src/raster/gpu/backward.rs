//! Backward of the GPU rasteriser, from what a forward left on the device (`GpuSaved`) and
//! the output gradients to raw-parameter gradients in the host layout. Three kernels, as
//! the CPU backward's three stages (raster::cpu):
//! 1. `composite_backward.wgsl`, one workgroup per tile: back-to-front walks per pixel, each
//!    (tile, Gaussian) pair's pixel terms summed in lane order in workgroup memory;
//! 2. `reduce_pairs.wgsl`, one invocation per Gaussian: its pair records summed in ascending
//!    tile order, each found by binary search in the tile's sorted list (no second sort);
//! 3. `project_backward.wgsl`, one invocation per Gaussian: chain rule through projection/SH.
//!
//! Deterministic: no float atomics anywhere (the only atomics are integer max/count flags),
//! every sum has one fixed order, so a run gives the same bits every time.

use std::sync::OnceLock;
use std::time::Instant;

use anyhow::{Result, anyhow, bail};
use bytemuck::{Pod, Zeroable};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::layout::{GpuGaussians, GpuSaved, GpuSplat};
use crate::raster::GaussianGrads;
use crate::raster::composite::PAIR_GRAD_FIXED;
use crate::raster::cpu::BackwardTimes;

const COMPOSITE_WGSL: &str = include_str!("../../../../shaders/composite_backward.wgsl");
const REDUCE_WGSL: &str = include_str!("../../../../shaders/reduce_pairs.wgsl");
const PROJECT_WGSL: &str = include_str!("../../../../shaders/project_backward.wgsl");

/// `BATCH` of composite_backward.wgsl: list entries per round of sums.
const COMPOSITE_BATCH: usize = 7;

/// Invocations per workgroup of the per-Gaussian kernels (their `@workgroup_size`).
const PER_GAUSSIAN_WG: u32 = 64;

/// WGSL `Opts` of the composite and reduce kernels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Opts {
    has_alpha: u32,
    channels: u32,
    _pad: [u32; 2],
}

/// The backward's compiled pipelines (compile once per device, reuse every call).
pub struct BackwardKernels {
    composite: Kernel,
    reduce: Kernel,
    project: Kernel,
}

impl BackwardKernels {
    pub fn new(ctx: &GpuContext) -> Result<BackwardKernels> {
        let compile = |name: &str, src: &str, entry: &'static str| -> Result<Kernel> {
            let module = buffers::shader(ctx, name, &format!("{}\n{src}", super::COMMON_WGSL))?;
            checked(ctx, name, || Kernel::new(ctx, &module, entry))
        };
        Ok(BackwardKernels {
            composite: compile("composite_backward.wgsl", COMPOSITE_WGSL, "main")?,
            reduce: compile("reduce_pairs.wgsl", REDUCE_WGSL, "main")?,
            project: compile("project_backward.wgsl", PROJECT_WGSL, "main")?,
        })
    }

    /// The kernels of the shared context (`gpu::shared()`), compiled on first use.
    pub fn shared() -> Result<&'static BackwardKernels> {
        static KERNELS: OnceLock<std::result::Result<BackwardKernels, String>> = OnceLock::new();
        let ctx = super::shared()?;
        KERNELS
            .get_or_init(|| BackwardKernels::new(ctx).map_err(|e| format!("{e:#}")))
            .as_ref()
            .map_err(|e| anyhow!("{e}"))
    }
}

/// Gradients on the device: `params` in the layout of `GpuGaussians`, plus the
/// densification statistics and feature gradients.
pub struct GpuGrads {
    pub params: GpuGaussians,
    /// dL/d(mean2d) in pixels, N*2 f32.
    pub mean2d: wgpu::Buffer,
    /// |dL/d(mean2d)|, N f32.
    pub mean2d_norm: wgpu::Buffer,
    /// dL/d(features), N*F f32, when the forward rendered features.
    pub features: Option<wgpu::Buffer>,
    pub feature_channels: usize,
    /// The forward's splats (radius 0 = culled), for `visible` and `radius`.
    pub splats: wgpu::Buffer,
    /// Per Gaussian, its summed 2D gradient record (N*9: d mean2d, d conic, d opacity, d colour).
    pub grad2d: wgpu::Buffer,
    /// Per (tile, Gaussian) pair, its record (pairs * (9 + channels with a gradient)).
    pub pair_grads: wgpu::Buffer,
}

impl GpuGrads {
    /// Reads everything back as the CPU backward returns it (waits for the GPU).
    pub fn download(&self, ctx: &GpuContext) -> Result<GaussianGrads<f32>> {
        let n = self.params.count;
        let splats: Vec<GpuSplat> = buffers::read(ctx, &self.splats, n)?;
        Ok(GaussianGrads {
            params: self.params.download(ctx)?,
            mean2d_norm: buffers::read(ctx, &self.mean2d_norm, n)?,
            mean2d: buffers::read(ctx, &self.mean2d, n)?,
            visible: splats.iter().map(|s| s.radius != 0).collect(),
            radius: splats.iter().map(|s| s.radius as f32).collect(),
            features: match &self.features {
                Some(b) => Some(buffers::read(ctx, b, n * self.feature_channels)?),
                None => None,
            },
        })
    }
}

/// [`BackwardKernels::run`] with the shared context's kernels.
pub fn backward(
    ctx: &GpuContext,
    gaussians: &GpuGaussians,
    saved: &GpuSaved,
    d_color: &wgpu::Buffer,
    d_alpha: Option<&wgpu::Buffer>,
    d_features: Option<&wgpu::Buffer>,
) -> Result<GpuGrads> {
    if !std::ptr::eq(ctx, super::shared()?) {
        bail!("gpu::backward runs on the shared context; use BackwardKernels::new for another device");
    }
    BackwardKernels::shared()?.run(ctx, gaussians, saved, d_color, d_alpha, d_features)
}

/// Runs `f` with the device's validation and out-of-memory errors returned as an error
/// naming `what`.
fn checked<T>(ctx: &GpuContext, what: &str, f: impl FnOnce() -> T) -> Result<T> {
    match buffers::with_device_errors(ctx, f) {
        (_, Some(e)) => Err(anyhow!("{what} on {}: {e}", ctx.info.name)),
        (out, None) => Ok(out),
    }
}

/// Buffer of at least `count` f32, or an error naming it.
fn check_len(name: &str, b: &wgpu::Buffer, count: usize) -> Result<()> {
    if b.size() < (count * 4) as u64 {
        bail!("{name}: a buffer of {} bytes, the view needs {count} f32", b.size());
    }
    Ok(())
}

impl BackwardKernels {
    /// dL/d(raw parameters) from dL/d(colour) (h*w*3), optionally dL/d(alpha) (h*w) and
    /// dL/d(features) (h*w*F, needs features in `saved`), given the forward's `saved`.
    /// Records and submits the three kernels; nothing is read back.
    pub fn run(
        &self,
        ctx: &GpuContext,
        gaussians: &GpuGaussians,
        saved: &GpuSaved,
        d_color: &wgpu::Buffer,
        d_alpha: Option<&wgpu::Buffer>,
        d_features: Option<&wgpu::Buffer>,
    ) -> Result<GpuGrads> {
        Ok(checked(ctx, "GPU backward", || self.record(ctx, gaussians, saved, d_color, d_alpha, d_features, false))??.0)
    }

    /// [`Self::run`], waiting for each kernel in turn and returning its wall time (a
    /// benchmark's per-stage split; slower than `run`, which submits all three at once).
    pub fn run_timed(
        &self,
        ctx: &GpuContext,
        gaussians: &GpuGaussians,
        saved: &GpuSaved,
        d_color: &wgpu::Buffer,
        d_alpha: Option<&wgpu::Buffer>,
        d_features: Option<&wgpu::Buffer>,
    ) -> Result<(GpuGrads, BackwardTimes)> {
        checked(ctx, "GPU backward", || self.record(ctx, gaussians, saved, d_color, d_alpha, d_features, true))?
    }

    #[allow(clippy::too_many_arguments)]
    fn record(
        &self,
        ctx: &GpuContext,
        gaussians: &GpuGaussians,
        saved: &GpuSaved,
        d_color: &wgpu::Buffer,
        d_alpha: Option<&wgpu::Buffer>,
        d_features: Option<&wgpu::Buffer>,
        timed: bool,
    ) -> Result<(GpuGrads, BackwardTimes)> {
        let view = &saved.view;
        let n = gaussians.count;
        let pixels = view.width as usize * view.height as usize;
        let f_all = view.feature_channels as usize;
        if view.count as usize != n {
            bail!("backward: the forward saw {} Gaussians, {n} given", view.count);
        }
        if view.coeffs as usize != gaussians.coeffs_per_channel() {
            bail!(
                "backward: the forward used {} SH coefficients per channel, the Gaussians have {}",
                view.coeffs,
                gaussians.coeffs_per_channel()
            );
        }
        check_len("colour gradient", d_color, pixels * 3)?;
        if let Some(a) = d_alpha {
            check_len("alpha gradient", a, pixels)?;
        }
        let feature_buffer = match (&saved.features, f_all) {
            (Some(f), c) if c > 0 => {
                check_len("features", f, n * c)?;
                Some(f)
            }
            _ => None,
        };
        if let Some(df) = d_features {
            if feature_buffer.is_none() {
                bail!("backward: a feature gradient was given but the forward rendered no features");
            }
            check_len("feature gradient", df, pixels * f_all)?;
        }
        let channels = if d_features.is_some() { f_all } else { 0 };
        let stride = PAIR_GRAD_FIXED + channels;
        let limits = &ctx.limits;
        let pair_bytes = (saved.pair_count * stride * 4) as u64;
        if pair_bytes > limits.max_storage_buffer_binding_size || pair_bytes > limits.max_buffer_size {
            bail!(
                "backward: {} (tile, Gaussian) pairs x {stride} gradients ({pair_bytes} bytes) exceed the GPU's \
                 storage buffer limit ({} bytes) on {}",
                saved.pair_count,
                limits.max_storage_buffer_binding_size,
                ctx.info.name
            );
        }
        let max_groups = limits.max_compute_workgroups_per_dimension;
        if view.tiles_x > max_groups || view.tiles_y > max_groups {
            bail!(
                "backward: {}x{} tiles exceed the GPU's {max_groups} workgroups per dimension",
                view.tiles_x,
                view.tiles_y
            );
        }

        let view_buf = buffers::uniform(ctx, "view", view);
        let opts = Opts { has_alpha: d_alpha.is_some() as u32, channels: channels as u32, _pad: [0; 2] };
        let opts_buf = buffers::uniform(ctx, "backward opts", &opts);
        let unused = buffers::zeros(ctx, "unused", 16);
        let pair_grads = buffers::zeros(ctx, "pair_grads", pair_bytes);
        let feature_behind = buffers::zeros(ctx, "feature_behind", (pixels * channels * 4) as u64);
        // Unbound when no feature has a gradient (a minimal buffer: bindings are never empty).
        let weight_bytes = if channels > 0 { pixels * COMPOSITE_BATCH * 4 } else { 0 };
        let batch_weights = buffers::zeros(ctx, "batch_weights", weight_bytes as u64);
        let grad2d = buffers::zeros(ctx, "grad2d", (n * PAIR_GRAD_FIXED * 4) as u64);
        let feature_grads = feature_buffer.map(|_| buffers::zeros(ctx, "feature_grads", (n * f_all * 4) as u64));
        let mean2d = buffers::zeros(ctx, "mean2d", (n * 2 * 4) as u64);
        let mean2d_norm = buffers::zeros(ctx, "mean2d_norm", (n * 4) as u64);
        let params = GpuGaussians::zeros_like(ctx, n, gaussians.sh_degree);

        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("backward") });
        let mut times = [0.0f64; 3];
        let mut clock = Instant::now();
        // In timed runs: submits what is recorded, waits, and books the time to `stage`.
        let mut mark = |enc: &mut wgpu::CommandEncoder, stage: usize| -> Result<()> {
            if timed {
                let done = std::mem::replace(enc, ctx.device.create_command_encoder(&Default::default()));
                ctx.queue.submit([done.finish()]);
                ctx.wait()?;
                times[stage] = clock.elapsed().as_secs_f64();
                clock = Instant::now();
            }
            Ok(())
        };
        if saved.pair_count > 0 {
            self.composite.dispatch(
                ctx,
                &mut enc,
                &[
                    &view_buf,
                    &opts_buf,
                    &saved.splats,
                    &saved.tile_offsets,
                    &saved.tile_ids,
                    &saved.final_trans,
                    &saved.last,
                    d_color,
                    d_alpha.unwrap_or(&unused),
                    feature_buffer.unwrap_or(&unused),
                    d_features.unwrap_or(&unused),
                    &feature_behind,
                    &pair_grads,
                    &batch_weights,
                ],
                [view.tiles_x, view.tiles_y, 1],
            );
        }
        mark(&mut enc, 0)?;
        if n > 0 {
            let groups = buffers::groups_1d(n, PER_GAUSSIAN_WG);
            self.reduce.dispatch(
                ctx,
                &mut enc,
                &[
                    &view_buf,
                    &opts_buf,
                    &saved.splats,
                    &saved.tile_offsets,
                    &saved.tile_ids,
                    &pair_grads,
                    &grad2d,
                    feature_grads.as_ref().unwrap_or(&unused),
                    &mean2d,
                    &mean2d_norm,
                ],
                groups,
            );
            mark(&mut enc, 1)?;
            self.project.dispatch(
                ctx,
                &mut enc,
                &[
                    &view_buf,
                    &saved.splats,
                    &grad2d,
                    &gaussians.means,
                    &gaussians.log_scales,
                    &gaussians.rotations,
                    &gaussians.opacity_logits,
                    &gaussians.sh,
                    &params.means,
                    &params.log_scales,
                    &params.rotations,
                    &params.opacity_logits,
                    &params.sh,
                ],
                groups,
            );
        }
        mark(&mut enc, 2)?;
        ctx.queue.submit([enc.finish()]);
        let times = BackwardTimes { tiles: times[0], reduce: times[1], project: times[2] };
        let grads = GpuGrads {
            params,
            mean2d,
            mean2d_norm,
            features: feature_grads,
            feature_channels: f_all,
            splats: saved.splats.clone(),
            grad2d,
            pair_grads,
        };
        Ok((grads, times))
    }
}

#[cfg(test)]
#[path = "backward_tests.rs"]
mod tests;
