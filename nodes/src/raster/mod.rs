//! Gaussian rasterisation: the CPU reference (the specification) and the
//! interface every faster backend (wgpu later) implements.

use crate::camera::Camera;
use crate::splat::{Gaussians, GaussiansMut, GaussiansRef};
use composite::{TileGradIn, TileRect, TileScratch};
use project::{BackwardIn, Cam, RawGradOut, Splat2d};

mod arith;
pub mod backend;
pub mod bin;
#[cfg(target_arch = "x86_64")]
mod bin_x86;
#[cfg(target_arch = "x86_64")]
mod blend_x86;
#[cfg(target_arch = "x86_64")]
mod chords;
pub mod composite;
pub mod cpu;
mod expf_lanes;
pub mod fastmath;
pub mod gpu;
mod lanes;
mod prefetch;
pub mod project;
mod project_lanes;
pub mod scene;
pub mod sh;
pub mod simd;

pub use cpu::{CpuRasterizer, CpuSaved};

/// The float type a rasteriser runs in: f32 for work, f64 for finite-difference tests.
pub trait Real:
    num_traits::Float + num_traits::FromPrimitive + Default + Send + Sync + std::fmt::Debug + std::iter::Sum + 'static
{
    /// exp used for Gaussian falloff: std in f64 (the finite-difference reference); in f32 a
    /// branch-free polynomial (within 2 ulp for the falloff range) that vectorises.
    fn exp_fast(self) -> Self;

    /// sqrt(self^2 + y^2) with libm's bits: in f32 through f64 (exact squares, one rounded sum,
    /// one square root, as glibc's hypotf computes it) so it needs no call; libm's `hypot`
    /// for non-finite values and in f64.
    #[inline(always)]
    fn hypot_fast(self, y: Self) -> Self {
        self.hypot(y)
    }

    /// composite::forward_tile for this float type: the scalar code unless a SIMD build exists.
    fn forward_tile_kernel(
        isa: simd::Isa,
        r: TileRect,
        list: &[u32],
        splats: &[Splat2d<Self>],
        features: Option<(&[Self], usize)>,
        sc: &mut TileScratch<Self>,
    ) {
        let _ = isa;
        composite::forward_tile_scalar(r, list, splats, features, sc)
    }

    /// composite::backward_tile for this float type: the scalar code unless a SIMD build exists.
    #[allow(clippy::too_many_arguments)]
    fn backward_tile_kernel(
        isa: simd::Isa,
        r: TileRect,
        list: &[u32],
        splats: &[Splat2d<Self>],
        features: Option<(&[Self], usize)>,
        g: &TileGradIn<Self>,
        sc: &mut TileScratch<Self>,
        out: &mut [Self],
    ) {
        let _ = isa;
        composite::backward_tile_scalar(r, list, splats, features, g, sc, out)
    }

    /// A key whose order and ties over values of this type are those of `bin::depth_key` of
    /// the value as f64, in as few low bits as the type allows (the depth sort packs it with
    /// the scene index).
    #[inline(always)]
    fn depth_sort_key(self) -> u64 {
        bin::depth_key(self.to_f64().unwrap_or(f64::NAN))
    }

    /// `out[k] = bin::tile_rect(&splats[k], ..)` for every k: the scalar rule unless a SIMD
    /// build exists.
    fn tile_rects_kernel(
        isa: simd::Isa,
        splats: &[Splat2d<Self>],
        tiles_x: u32,
        tiles_y: u32,
        out: &mut [std::mem::MaybeUninit<[u32; 4]>],
    ) {
        let _ = isa;
        bin::tile_rects_scalar(splats, tiles_x, tiles_y, out)
    }

    /// `project::project_range_scalar` for this float type, unless a SIMD build exists.
    fn project_kernel(
        isa: simd::Isa,
        g: &GaussiansRef<'_, Self>,
        first: usize,
        cam: &Cam<Self>,
        degree: u32,
        out: project::ProjectedMut<'_, Self>,
    ) {
        let _ = isa;
        project::project_range_scalar(g, first, cam, degree, out)
    }

    /// `project::backward_range_scalar` for this float type, unless a SIMD build exists.
    fn project_backward_kernel(
        isa: simd::Isa,
        g: &GaussiansRef<'_, Self>,
        first: usize,
        cam: &Cam<Self>,
        degree: u32,
        inp: &BackwardIn<Self>,
        out: RawGradOut<Self>,
    ) {
        let _ = isa;
        project::backward_range_scalar(g, first, cam, degree, inp, out)
    }
}
impl Real for f32 {
    #[inline(always)]
    fn exp_fast(self) -> f32 {
        fastmath::exp_f32(self)
    }

    #[inline(always)]
    fn hypot_fast(self, y: f32) -> f32 {
        if self.is_finite() && y.is_finite() {
            let (x, y) = (self as f64, y as f64);
            (x * x + y * y).sqrt() as f32
        } else {
            self.hypot(y)
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn forward_tile_kernel(
        isa: simd::Isa,
        r: TileRect,
        list: &[u32],
        splats: &[Splat2d<f32>],
        features: Option<(&[f32], usize)>,
        sc: &mut TileScratch<f32>,
    ) {
        blend_x86::forward_tile(isa, r, list, splats, features, sc)
    }

    #[cfg(target_arch = "x86_64")]
    fn backward_tile_kernel(
        isa: simd::Isa,
        r: TileRect,
        list: &[u32],
        splats: &[Splat2d<f32>],
        features: Option<(&[f32], usize)>,
        g: &TileGradIn<f32>,
        sc: &mut TileScratch<f32>,
        out: &mut [f32],
    ) {
        blend_x86::backward_tile(isa, r, list, splats, features, g, sc, out)
    }

    #[inline(always)]
    fn depth_sort_key(self) -> u64 {
        bin::depth_key_f32(self) as u64
    }

    #[cfg(target_arch = "x86_64")]
    fn tile_rects_kernel(
        isa: simd::Isa,
        splats: &[Splat2d<f32>],
        tiles_x: u32,
        tiles_y: u32,
        out: &mut [std::mem::MaybeUninit<[u32; 4]>],
    ) {
        bin_x86::tile_rects(isa, splats, tiles_x, tiles_y, out)
    }

    fn project_kernel(
        isa: simd::Isa,
        g: &GaussiansRef<'_, f32>,
        first: usize,
        cam: &Cam<f32>,
        degree: u32,
        out: project::ProjectedMut<'_, f32>,
    ) {
        project_lanes::project_range(isa, g, first, cam, degree, out)
    }

    fn project_backward_kernel(
        isa: simd::Isa,
        g: &GaussiansRef<'_, f32>,
        first: usize,
        cam: &Cam<f32>,
        degree: u32,
        inp: &BackwardIn<f32>,
        out: RawGradOut<f32>,
    ) {
        project_lanes::backward_range(isa, g, first, cam, degree, inp, out)
    }
}
impl Real for f64 {
    #[inline(always)]
    fn exp_fast(self) -> f64 {
        self.exp()
    }
}

/// An f64 literal in the working float type.
#[inline(always)]
pub fn lit<T: Real>(x: f64) -> T {
    T::from_f64(x).expect("every f64 converts to f32/f64")
}

/// Constants as the 3DGS literature names them.
pub mod consts {
    /// Low-pass dilation added to the 2D covariance diagonal.
    pub const DILATION: f64 = 0.3;
    /// Camera-space x/z, y/z are clamped to this times tan(half fov) before building J.
    pub const FOV_CLAMP: f64 = 1.3;
    pub const ALPHA_CAP: f64 = 0.99;
    pub const ALPHA_MIN: f64 = 1.0 / 255.0;
    pub const TRANSMITTANCE_MIN: f64 = 1e-4;
    /// The falloff's power is raised to this before exp (exp stays a normal number; such a
    /// pixel is below ALPHA_MIN anyway).
    pub const POWER_MIN: f64 = -80.0;
    pub const NEAR_PLANE: f64 = 0.01;
    pub const TILE_SIZE: u32 = 16;
}

#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// RGB background composited behind the Gaussians, in the splat's colour space
    /// (display values for scenes trained on ordinary photos).
    pub background: [f64; 3],
    /// Highest SH degree to evaluate (training raises it step by step); None = all.
    pub active_sh_degree: Option<u32>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings { background: [0.0; 3], active_sh_degree: None }
    }
}

impl RenderSettings {
    /// The SH degree rendered for a splat of degree `available`.
    pub fn sh_degree(&self, available: u32) -> u32 {
        self.active_sh_degree.map_or(available, |d| d.min(available))
    }
}

/// A rendered view: row-major, `color` h*w*3, `alpha` and `depth` h*w
/// (depth = alpha-weighted camera-space z, 0 where empty), `features` h*w*F
/// when per-Gaussian features were given (composited with the same weights, no background).
#[derive(Clone, Debug, Default)]
pub struct Rendered<T> {
    pub width: u32,
    pub height: u32,
    pub color: Vec<T>,
    pub alpha: Vec<T>,
    pub depth: Vec<T>,
    pub features: Option<Vec<T>>,
    pub feature_channels: usize,
}

/// Gradients of a loss with respect to every raw parameter, same layout as [`Gaussians`],
/// plus what densification needs.
#[derive(Clone, Debug, Default)]
pub struct GaussianGrads<T> {
    pub params: Gaussians<T>,
    /// |dL/d(mean2d)| in pixels per Gaussian (INRIA's view-space positional gradient is
    /// this with x scaled by W/2 and y by H/2: it differentiates NDC coordinates).
    pub mean2d_norm: Vec<T>,
    /// dL/d(mean2d) in pixels per Gaussian (x, y), for statistics that need the vector.
    pub mean2d: Vec<[T; 2]>,
    /// Whether each Gaussian was visible (projected, in frustum) in this view.
    pub visible: Vec<bool>,
    /// Screen radius in pixels per Gaussian (0 when not visible).
    pub radius: Vec<T>,
    /// dL/d(per-Gaussian features), n*F, when features were rendered.
    pub features: Option<Vec<T>>,
}

/// dL/d(rendered outputs). Slices are h*w*3, h*w, h*w*F; None means zero.
pub struct OutputGrads<'a, T> {
    pub color: &'a [T],
    pub alpha: Option<&'a [T]>,
    pub features: Option<&'a [T]>,
}

/// What [`Rasterizer::backward_apply`] calls per run of Gaussians first..: (first, the run's
/// gradients, its parameters, its optimiser state).
pub type ApplyGrads<'a, T> =
    dyn Fn(usize, GaussiansMut<'_, T>, GaussiansMut<'_, T>, [GaussiansMut<'_, T>; 2]) + Sync + 'a;

/// A rasteriser backend. `forward` returns what `backward` needs in `Saved`.
pub trait Rasterizer<T: Real>: Send + Sync {
    type Saved: Send;
    fn forward(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
    ) -> (Rendered<T>, Self::Saved);

    fn backward(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &Self::Saved,
        grads: &OutputGrads<T>,
    ) -> GaussianGrads<T>;

    /// [`Rasterizer::backward`] for a training step: the parameter gradients are not returned
    /// (the result's `params` is empty) but handed to `apply` run by run, with the same run of
    /// `gaussians` and of each `state` buffer (optimiser moments shaped like `gaussians`) to
    /// update, so the update reads them while they are in cache. `apply` may change the
    /// gradients (they are scratch). This default runs `backward` and hands over one run of
    /// every Gaussian; the CPU rasteriser hands over each work item of its projection backward.
    #[allow(clippy::too_many_arguments)]
    fn backward_apply(
        &self,
        gaussians: &mut Gaussians<T>,
        state: [&mut Gaussians<T>; 2],
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &Self::Saved,
        grads: &OutputGrads<T>,
        apply: &ApplyGrads<T>,
    ) -> GaussianGrads<T> {
        let mut out = self.backward(gaussians, camera, settings, features, saved, grads);
        let mut params = std::mem::take(&mut out.params);
        let [m, v] = state;
        apply(0, params.view_mut(), gaussians.view_mut(), [m.view_mut(), v.view_mut()]);
        out
    }

    /// The GPU rasteriser behind this one, when whole training steps can stay on its device
    /// (`train::device`); None makes the trainer drive each step through `forward`/`backward`.
    fn device(&self) -> Option<&gpu::GpuRasterizer> {
        None
    }
}
