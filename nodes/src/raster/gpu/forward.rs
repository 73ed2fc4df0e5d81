//! The GPU forward pass: projection, binning (two radix sorts around one readback of the
//! pair count) and per-tile compositing, leaving on the device the images and what the
//! backward needs (`GpuSaved`). Same results as `CpuRasterizer::forward` in f32 (see the
//! parity tests below); deterministic: integer sorts and scans, per-pixel sums in list order.

use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, anyhow, bail};

use super::bin::Binner;
use super::buffers;
use super::composite::{CompositeIo, Compositor};
use super::context::GpuContext;
use super::layout::{GpuGaussians, GpuSaved, GpuSplat, GpuView};
use super::project::Projector;
use crate::raster::Rendered;
use crate::raster::consts::TILE_SIZE;
use crate::splat::sh_coeffs;

/// A rendered view on the device, row-major like [`Rendered`]: `color` h*w*3, `alpha` and
/// `depth` h*w, `features` h*w*F when per-Gaussian features were given.
pub struct GpuFrame {
    pub width: u32,
    pub height: u32,
    pub feature_channels: usize,
    pub color: wgpu::Buffer,
    pub alpha: wgpu::Buffer,
    pub depth: wgpu::Buffer,
    pub features: Option<wgpu::Buffer>,
}

impl GpuFrame {
    /// Copies the images to the host (waits for the GPU).
    pub fn download(&self, ctx: &GpuContext) -> Result<Rendered<f32>> {
        let px = self.width as usize * self.height as usize;
        let features = match &self.features {
            Some(f) => Some(buffers::read::<f32>(ctx, f, px * self.feature_channels)?),
            None => None,
        };
        Ok(Rendered {
            width: self.width,
            height: self.height,
            color: buffers::read(ctx, &self.color, px * 3)?,
            alpha: buffers::read(ctx, &self.alpha, px)?,
            depth: buffers::read(ctx, &self.depth, px)?,
            features,
            feature_channels: self.feature_channels,
        })
    }
}

/// Every forward kernel, compiled once per device (see [`ForwardKernels::cached`]).
pub struct ForwardKernels {
    projector: Projector,
    binner: Binner,
    compositor: Compositor,
}

/// Workgroup memory the compositing kernel declares (composite.wgsl: 256 splats of 15
/// words, plus two counters); checked up front for a clear error.
const COMPOSITE_WORKGROUP_BYTES: u32 = 256 * 15 * 4 + 8;

impl ForwardKernels {
    /// Compiles the kernels; a device that rejects one is an error naming it, not a panic.
    pub fn new(ctx: &GpuContext) -> Result<ForwardKernels> {
        let have = ctx.limits.max_compute_workgroup_storage_size;
        if have < COMPOSITE_WORKGROUP_BYTES {
            bail!(
                "GPU {} offers {have} bytes of workgroup memory; the rasteriser needs {COMPOSITE_WORKGROUP_BYTES}",
                ctx.describe()
            );
        }
        let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let built = (|| {
            Ok::<_, anyhow::Error>(ForwardKernels {
                projector: Projector::new(ctx)?,
                binner: Binner::new(ctx)?,
                compositor: Compositor::new(ctx)?,
            })
        })();
        let error = pollster::block_on(scope.pop());
        let kernels = built?;
        if let Some(e) = error {
            bail!("GPU {} rejected a rasteriser kernel: {e}", ctx.describe());
        }
        Ok(kernels)
    }

    /// The kernels for `ctx`'s device, compiled on its first use and kept for the process.
    pub fn cached(ctx: &GpuContext) -> Result<Arc<ForwardKernels>> {
        // Keyed by the device (wgpu compares devices by identity); pipelines belong to one.
        static CACHE: Mutex<Vec<(wgpu::Device, Arc<ForwardKernels>)>> = Mutex::new(Vec::new());
        let mut cache = CACHE.lock().map_err(|_| anyhow!("the GPU kernel cache was poisoned by a panic"))?;
        if let Some((_, k)) = cache.iter().find(|(d, _)| *d == ctx.device) {
            return Ok(k.clone());
        }
        let kernels = Arc::new(ForwardKernels::new(ctx)?);
        cache.push((ctx.device.clone(), kernels.clone()));
        Ok(kernels)
    }

    /// Renders `g` with `view` (made for these Gaussians: count, coefficients, degree,
    /// feature channels), optionally compositing `features` (N*F f32 in scene order,
    /// F = `view.feature_channels`).
    pub fn forward(
        &self,
        ctx: &GpuContext,
        g: &GpuGaussians,
        view: &GpuView,
        features: Option<&wgpu::Buffer>,
    ) -> Result<(GpuFrame, GpuSaved)> {
        check_inputs(ctx, g, view, features)?;
        // Device errors (validation, out of memory) become errors of this call.
        let (result, error) = buffers::with_device_errors(ctx, || self.record_and_run(ctx, g, view, features));
        let out = result?;
        if let Some(e) = error {
            bail!("GPU forward on {} failed: {e}", ctx.describe());
        }
        Ok(out)
    }

    fn record_and_run(
        &self,
        ctx: &GpuContext,
        g: &GpuGaussians,
        view: &GpuView,
        features: Option<&wgpu::Buffer>,
    ) -> Result<(GpuFrame, GpuSaved)> {
        let n = view.count;
        let view_buffer = buffers::uniform(ctx, "view", view);

        // Part 1: project, sort by depth, count and scan the pairs; read back their number.
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let projected = self.projector.record(ctx, &mut encoder, g, &view_buffer);
        let pair_offsets = self.binner.record_counts(ctx, &mut encoder, &projected, n)?;
        let total = buffers::zeros(ctx, "pair count", 4);
        encoder.copy_buffer_to_buffer(&pair_offsets, n as u64 * 4, &total, 0, 4);
        ctx.queue.submit([encoder.finish()]);
        let pairs = buffers::read::<u32>(ctx, &total, 1).context("reading the number of tile pairs")?[0];
        if pairs == u32::MAX {
            bail!("GPU forward: the scene covers 2^32 or more (tile, Gaussian) pairs");
        }
        check_bytes(ctx, "the (tile, Gaussian) pairs", pairs as u64 * 4)?;

        // Part 2: emit and sort the pairs, composite every tile.
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let tiles = view.tiles() as u32;
        let lists =
            self.binner.record_lists(ctx, &mut encoder, &projected, &pair_offsets, n, pairs, view.tiles_x, tiles)?;
        let px = view.width as u64 * view.height as u64;
        let ch = view.feature_channels as u64;
        let color = buffers::zeros(ctx, "color", px * 12);
        let alpha = buffers::zeros(ctx, "alpha", px * 4);
        let depth = buffers::zeros(ctx, "depth", px * 4);
        let final_trans = buffers::zeros(ctx, "final transmittance", px * 4);
        let last = buffers::zeros(ctx, "last contributor", px * 4);
        let out_features = buffers::zeros(ctx, "features out", px * ch * 4);
        let placeholder = buffers::zeros(ctx, "no features", 16);
        self.compositor.record(
            ctx,
            &mut encoder,
            &CompositeIo {
                view: &view_buffer,
                splats: &projected.splats,
                tile_offsets: &lists.offsets,
                tile_ids: &lists.ids,
                features: features.unwrap_or(&placeholder),
                color: &color,
                alpha: &alpha,
                depth: &depth,
                out_features: &out_features,
                final_trans: &final_trans,
                last: &last,
            },
            view.tiles_x,
            view.tiles_y,
        );
        ctx.queue.submit([encoder.finish()]);
        let frame = GpuFrame {
            width: view.width,
            height: view.height,
            feature_channels: ch as usize,
            color,
            alpha,
            depth,
            features: features.map(|_| out_features),
        };
        let saved = GpuSaved {
            view: *view,
            splats: projected.splats,
            tile_offsets: lists.offsets,
            tile_ids: lists.ids,
            pair_count: lists.pair_count,
            final_trans,
            last,
            features: features.cloned(),
        };
        Ok((frame, saved))
    }
}

/// [`ForwardKernels::forward`] with the kernels cached for `ctx`.
pub fn forward(
    ctx: &GpuContext,
    g: &GpuGaussians,
    view: &GpuView,
    features: Option<&wgpu::Buffer>,
) -> Result<(GpuFrame, GpuSaved)> {
    ForwardKernels::cached(ctx)?.forward(ctx, g, view, features)
}

/// A buffer of `bytes` must fit one storage binding and one buffer of this device.
fn check_bytes(ctx: &GpuContext, what: &str, bytes: u64) -> Result<()> {
    let limit = ctx.limits.max_storage_buffer_binding_size.min(ctx.limits.max_buffer_size);
    if bytes > limit {
        bail!(
            "GPU forward: {what} need {bytes} bytes, over the {limit}-byte storage buffer limit of {}; \
             render fewer Gaussians or a smaller image, or use the CPU backend",
            ctx.describe()
        );
    }
    Ok(())
}

/// The view must describe these Gaussians, and every buffer and dispatch must fit the device.
fn check_inputs(ctx: &GpuContext, g: &GpuGaussians, view: &GpuView, features: Option<&wgpu::Buffer>) -> Result<()> {
    if view.count as usize != g.count {
        bail!("GPU forward: the view is for {} Gaussians but {} were given", view.count, g.count);
    }
    if view.coeffs as usize != sh_coeffs(g.sh_degree) {
        bail!(
            "GPU forward: the view says {} SH coefficients, the Gaussians (degree {}) have {}",
            view.coeffs,
            g.sh_degree,
            sh_coeffs(g.sh_degree)
        );
    }
    if view.degree > g.sh_degree {
        bail!("GPU forward: SH degree {} requested of Gaussians of degree {}", view.degree, g.sh_degree);
    }
    if view.width == 0 || view.height == 0 {
        bail!("GPU forward: the camera has an empty image ({}x{})", view.width, view.height);
    }
    if view.tiles_x != view.width.div_ceil(TILE_SIZE) || view.tiles_y != view.height.div_ceil(TILE_SIZE) {
        bail!("GPU forward: the view's tile grid does not match its {}x{} image", view.width, view.height);
    }
    let ch = view.feature_channels as u64;
    let n = g.count as u64;
    match features {
        Some(f) if ch == 0 => {
            bail!("GPU forward: features given ({} bytes) but the view has 0 feature channels", f.size())
        }
        Some(f) if f.size() < n * ch * 4 => {
            bail!("GPU forward: features hold {} bytes, {n} Gaussians x {ch} channels need {}", f.size(), n * ch * 4)
        }
        None if ch > 0 => bail!("GPU forward: the view has {ch} feature channels but no features were given"),
        _ => {}
    }
    let px = view.width as u64 * view.height as u64;
    check_bytes(ctx, "the SH coefficients", n * view.coeffs as u64 * 12)?;
    check_bytes(ctx, "the projected splats", n * size_of::<GpuSplat>() as u64)?;
    check_bytes(ctx, "the per-Gaussian features", n * ch * 4)?;
    check_bytes(ctx, "the colour image", px * 12)?;
    check_bytes(ctx, "the feature image", px * ch * 4)?;
    let max_groups = ctx.limits.max_compute_workgroups_per_dimension;
    if view.tiles_x > max_groups || view.tiles_y > max_groups {
        bail!(
            "GPU forward: a {}x{} image has {}x{} tiles, over the device's {max_groups} workgroups per dimension",
            view.width,
            view.height,
            view.tiles_x,
            view.tiles_y
        );
    }
    if buffers::groups_1d(g.count, 256)[1] > max_groups {
        bail!("GPU forward: {} Gaussians need more workgroups than the device dispatches", g.count);
    }
    Ok(())
}
