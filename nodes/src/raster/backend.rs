//! Which rasteriser a node runs on: the `backend` param (`cpu`, `gpu`, `auto`) and the
//! rasteriser it resolves to on this machine.

use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::cpu::{CpuRasterizer, CpuSaved};
use super::gpu::{self, GpuRasterizer, GpuSavedView};
use super::{ApplyGrads, GaussianGrads, OutputGrads, Rasterizer, RenderSettings, Rendered};
use crate::camera::Camera;
use crate::splat::Gaussians;

/// The `backend` param of the kinds that rasterise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The CPU rasteriser (the specification; same bytes for any thread count).
    Cpu,
    /// The wgpu rasteriser; an error when no GPU adapter exists.
    Gpu,
    /// The GPU when one exists that is not a software adapter, else the CPU.
    #[default]
    Auto,
}

impl Backend {
    /// The rasteriser this choice means here (the GPU device is created on first use).
    pub fn rasterizer(self) -> Result<AnyRasterizer> {
        Ok(match self {
            Backend::Cpu => AnyRasterizer::Cpu(CpuRasterizer),
            Backend::Gpu => AnyRasterizer::Gpu(GpuRasterizer::new(gpu::shared()?)?),
            Backend::Auto if gpu::context::hardware_available() => {
                AnyRasterizer::Gpu(GpuRasterizer::new(gpu::shared()?)?)
            }
            Backend::Auto => AnyRasterizer::Cpu(CpuRasterizer),
        })
    }

    /// What the results depend on, for cache keys: `raster=cpu`, or `raster=gpu` with the
    /// adapter (GPUs differ from the CPU, and from each other, in the last bits).
    pub fn environment(self) -> String {
        let gpu = || match gpu::shared() {
            Ok(ctx) => format!("raster=gpu:{}", ctx.describe()),
            Err(_) => "raster=gpu:unavailable".to_string(),
        };
        match self {
            Backend::Cpu => "raster=cpu".to_string(),
            Backend::Gpu => gpu(),
            Backend::Auto if gpu::context::hardware_available() => gpu(),
            Backend::Auto => "raster=cpu".to_string(),
        }
    }
}

/// A rasteriser chosen at run time.
#[derive(Clone, Copy)]
pub enum AnyRasterizer {
    Cpu(CpuRasterizer),
    Gpu(GpuRasterizer),
}

impl AnyRasterizer {
    pub const CPU: AnyRasterizer = AnyRasterizer::Cpu(CpuRasterizer);

    pub fn name(&self) -> &'static str {
        match self {
            AnyRasterizer::Cpu(_) => "cpu",
            AnyRasterizer::Gpu(_) => "gpu",
        }
    }
}

impl std::fmt::Debug for AnyRasterizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Rasterisers are equal when they are the same backend (there is one GPU device per process).
impl PartialEq for AnyRasterizer {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

pub enum AnySaved {
    // Boxed, so the enum is small whichever variant it holds.
    Cpu(Box<CpuSaved<f32>>),
    Gpu(Box<GpuSavedView>),
}

impl Rasterizer<f32> for AnyRasterizer {
    type Saved = AnySaved;

    fn forward(
        &self,
        gaussians: &Gaussians<f32>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
    ) -> (Rendered<f32>, AnySaved) {
        match self {
            AnyRasterizer::Cpu(r) => {
                let (out, saved) = r.forward(gaussians, camera, settings, features);
                (out, AnySaved::Cpu(Box::new(saved)))
            }
            AnyRasterizer::Gpu(r) => {
                let (out, saved) = r.forward(gaussians, camera, settings, features);
                (out, AnySaved::Gpu(Box::new(saved)))
            }
        }
    }

    fn backward(
        &self,
        gaussians: &Gaussians<f32>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
        saved: &AnySaved,
        grads: &OutputGrads<f32>,
    ) -> GaussianGrads<f32> {
        match (self, saved) {
            (AnyRasterizer::Cpu(r), AnySaved::Cpu(s)) => r.backward(gaussians, camera, settings, features, s, grads),
            (AnyRasterizer::Gpu(r), AnySaved::Gpu(s)) => r.backward(gaussians, camera, settings, features, s, grads),
            _ => panic!("backward given another backend's forward"),
        }
    }

    fn backward_apply(
        &self,
        gaussians: &mut Gaussians<f32>,
        state: [&mut Gaussians<f32>; 2],
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
        saved: &AnySaved,
        grads: &OutputGrads<f32>,
        apply: &ApplyGrads<f32>,
    ) -> GaussianGrads<f32> {
        match (self, saved) {
            (AnyRasterizer::Cpu(r), AnySaved::Cpu(s)) => {
                r.backward_apply(gaussians, state, camera, settings, features, s, grads, apply)
            }
            (AnyRasterizer::Gpu(r), AnySaved::Gpu(s)) => {
                r.backward_apply(gaussians, state, camera, settings, features, s, grads, apply)
            }
            _ => panic!("backward given another backend's forward"),
        }
    }

    fn device(&self) -> Option<&GpuRasterizer> {
        match self {
            AnyRasterizer::Gpu(r) => Some(r),
            AnyRasterizer::Cpu(_) => None,
        }
    }
}
