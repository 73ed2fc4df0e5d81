//! The GPU rasteriser behind the `Rasterizer` trait: each call uploads the Gaussians, runs
//! the WGSL kernels and reads the outputs back, so every node and trainer that takes a
//! rasteriser can run on the GPU. (The device-resident training loop, `gpu::train`,
//! avoids the per-step transfers.)
//!
//! The trait has no error channel, so a device failure mid-run (lost device, out of
//! memory) panics with the wgpu error; the graph scheduler reports it as the node's error.
//! Shapes and limits are checked by the kernels first and name the problem.

use anyhow::Result;

use super::backward::{self, BackwardKernels};
use super::buffers;
use super::context::GpuContext;
use super::forward::{self, ForwardKernels};
use super::layout::{GpuGaussians, GpuSaved, GpuView};
use crate::camera::Camera;
use crate::raster::{GaussianGrads, OutputGrads, Rasterizer, RenderSettings, Rendered};
use crate::splat::Gaussians;

/// The wgpu rasteriser on the shared device.
#[derive(Clone, Copy)]
pub struct GpuRasterizer {
    ctx: &'static GpuContext,
}

/// What a GPU forward keeps for its backward: the uploaded Gaussians and the device data.
pub struct GpuSavedView {
    pub params: GpuGaussians,
    pub saved: GpuSaved,
}

impl GpuRasterizer {
    /// The rasteriser on `ctx`, with its kernels compiled now (a shader the driver rejects
    /// is an error here, not a panic later).
    pub fn new(ctx: &'static GpuContext) -> Result<GpuRasterizer> {
        ForwardKernels::cached(ctx)?;
        BackwardKernels::shared()?;
        Ok(GpuRasterizer { ctx })
    }

    pub fn context(&self) -> &'static GpuContext {
        self.ctx
    }

    /// The forward, with errors.
    pub fn try_forward(
        &self,
        g: &Gaussians<f32>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
    ) -> Result<(Rendered<f32>, GpuSavedView)> {
        let ctx = self.ctx;
        g.check_shapes()?;
        let degree = settings.sh_degree(g.sh_degree);
        let channels = features.map_or(0, |(_, c)| c);
        if let Some((f, c)) = features {
            anyhow::ensure!(
                f.len() == g.len() * c,
                "features: {} values for {} Gaussians x {c} channels",
                f.len(),
                g.len()
            );
        }
        let view =
            GpuView::new(camera, settings, degree, g.coeffs_per_channel() as u32, g.len() as u32, channels as u32);
        let params = GpuGaussians::upload(ctx, g);
        let feature_buffer = features.filter(|(_, c)| *c > 0).map(|(f, _)| buffers::upload(ctx, "features", f));
        let (frame, saved) = forward::forward(ctx, &params, &view, feature_buffer.as_ref())?;
        let mut rendered = frame.download(ctx)?;
        if features.is_some() && rendered.features.is_none() {
            // Zero channels: the CPU returns an empty feature image.
            rendered.features = Some(Vec::new());
            rendered.feature_channels = channels;
        }
        Ok((rendered, GpuSavedView { params, saved }))
    }

    /// The backward, with errors.
    pub fn try_backward(&self, saved: &GpuSavedView, grads: &OutputGrads<f32>) -> Result<GaussianGrads<f32>> {
        let ctx = self.ctx;
        let d_color = buffers::upload(ctx, "d_color", grads.color);
        let d_alpha = grads.alpha.map(|a| buffers::upload(ctx, "d_alpha", a));
        let d_features = match (grads.features, &saved.saved.features) {
            (Some(f), Some(_)) => Some(buffers::upload(ctx, "d_features", f)),
            _ => None,
        };
        let out =
            backward::backward(ctx, &saved.params, &saved.saved, &d_color, d_alpha.as_ref(), d_features.as_ref())?;
        out.download(ctx)
    }
}

impl Rasterizer<f32> for GpuRasterizer {
    type Saved = GpuSavedView;

    fn forward(
        &self,
        g: &Gaussians<f32>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
    ) -> (Rendered<f32>, GpuSavedView) {
        self.try_forward(g, camera, settings, features).unwrap_or_else(|e| panic!("GPU rasteriser forward: {e:#}"))
    }

    fn backward(
        &self,
        _g: &Gaussians<f32>,
        _camera: &Camera,
        _settings: &RenderSettings,
        _features: Option<(&[f32], usize)>,
        saved: &GpuSavedView,
        grads: &OutputGrads<f32>,
    ) -> GaussianGrads<f32> {
        self.try_backward(saved, grads).unwrap_or_else(|e| panic!("GPU rasteriser backward: {e:#}"))
    }

    fn device(&self) -> Option<&GpuRasterizer> {
        Some(self)
    }
}
