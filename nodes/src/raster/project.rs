//! Per-Gaussian projection (EWA splatting, 3DGS/gsplat conventions) and its exact backward.
//!
//! The math is written once over [`Arith`], so it runs on one Gaussian (f32, f64: the
//! specification) or on a lane-full of them (`Lanes`, project_lanes.rs) with the same
//! operations in the same order, hence the same bits. Only the screen-space tail (radius,
//! frustum test, pixel box, in f64) is per Gaussian.

// Index loops read like the matrix algebra they implement; `!(x > y)` forms also reject NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use std::mem::MaybeUninit;

use super::arith::{Arith, array_of};
use super::fastmath::{ceil_f64, ceil_f64_lanes, floor_f64_lanes, zero_where_nan};
use super::sh;
use super::{Real, consts, lit};
use crate::camera::Camera;
use crate::splat::{GaussiansMut, GaussiansRef};

type M3<T> = [[T; 3]; 3];

/// The camera converted once to the working float type, with the J clamp limits.
#[derive(Clone, Copy, Debug)]
pub struct Cam<T> {
    pub width: u32,
    pub height: u32,
    pub fx: T,
    pub fy: T,
    pub cx: T,
    pub cy: T,
    pub rot: M3<T>,
    pub trans: [T; 3],
    pub center: [T; 3],
    /// x/z is clamped to [-lim_x_neg, lim_x_pos] for J (gsplat's form: with cx = W/2 these are
    /// both 1.3 tan(half fov x), INRIA's symmetric clamp).
    pub lim_x: (T, T),
    pub lim_y: (T, T),
}

impl<T: Real> Cam<T> {
    pub fn new(c: &Camera) -> Self {
        let (w, h) = (c.width as f64, c.height as f64);
        let extra = consts::FOV_CLAMP - 1.0;
        let tan_x = 0.5 * w / c.fx;
        let tan_y = 0.5 * h / c.fy;
        Cam {
            width: c.width,
            height: c.height,
            fx: lit(c.fx),
            fy: lit(c.fy),
            cx: lit(c.cx),
            cy: lit(c.cy),
            rot: c.rotation.map(|r| r.map(lit)),
            trans: c.translation.map(lit),
            center: c.center().map(lit),
            lim_x: (lit(c.cx / c.fx + extra * tan_x), lit((w - c.cx) / c.fx + extra * tan_x)),
            lim_y: (lit(c.cy / c.fy + extra * tan_y), lit((h - c.cy) / c.fy + extra * tan_y)),
        }
    }
}

impl<A: Arith> Cam<A> {
    /// The camera in every lane.
    pub fn splat(c: &Cam<A::Scalar>) -> Self {
        let s = A::splat;
        Cam {
            width: c.width,
            height: c.height,
            fx: s(c.fx),
            fy: s(c.fy),
            cx: s(c.cx),
            cy: s(c.cy),
            rot: c.rot.map(|r| r.map(s)),
            trans: c.trans.map(s),
            center: c.center.map(s),
            lim_x: (s(c.lim_x.0), s(c.lim_x.1)),
            lim_y: (s(c.lim_y.0), s(c.lim_y.1)),
        }
    }
}

/// What the rasteriser needs of one visible Gaussian.
///
/// Aligned to a cache line: at f32 it is 64 bytes, and a Vec's buffer is only 16-aligned, so
/// unaligned every splat read from a tile list or a gather touched two lines (a lego step's
/// composite, per-tile backward and reduction ran 7 to 30% slower).
#[derive(Clone, Copy, Debug)]
#[repr(align(64))]
pub struct Splat2d<T> {
    pub mean: [T; 2],
    /// Inverse 2D covariance (a, b, c): power = -0.5 (a dx^2 + c dy^2) - b dx dy.
    pub conic: [T; 3],
    pub depth: T,
    pub opacity: T,
    pub color: [T; 3],
    pub radius: u32,
    /// Inclusive pixel box outside which alpha < ALPHA_MIN (used only to skip work).
    pub pixel_box: [i32; 4],
    /// No pixel the f32 falloff keeps has d^T conic d above this (+inf: no bound known). The
    /// SIMD kernels cut each box row to its chord of that ellipse (used only to skip work).
    pub quad_max: T,
}

// By hand: a splat made without projection must not be cut to an empty ellipse.
impl<T: Real> Default for Splat2d<T> {
    fn default() -> Self {
        let z = T::zero();
        Splat2d {
            mean: [z; 2],
            conic: [z; 3],
            depth: z,
            opacity: z,
            color: [z; 3],
            radius: 0,
            pixel_box: [0; 4],
            quad_max: T::infinity(),
        }
    }
}

#[inline(always)]
fn matmul<A: Arith>(a: &M3<A>, b: &M3<A>) -> M3<A> {
    let mut out = [[A::lit(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

#[inline(always)]
fn transpose<A: Arith>(a: &M3<A>) -> M3<A> {
    let mut out = [[A::lit(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[j][i];
        }
    }
    out
}

#[inline(always)]
fn matvec<A: Arith>(a: &M3<A>, v: [A; 3]) -> [A; 3] {
    array_of(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

#[inline(always)]
fn quat_to_rot<A: Arith>(q: [A; 4]) -> M3<A> {
    let [w, x, y, z] = q;
    let (one, two) = (A::lit(1.0), A::lit(2.0));
    [
        [one - two * (y * y + z * z), two * (x * y - w * z), two * (x * z + w * y)],
        [two * (x * y + w * z), one - two * (x * x + z * z), two * (y * z - w * x)],
        [two * (x * z - w * y), two * (y * z + w * x), one - two * (x * x + y * y)],
    ]
}

#[inline(always)]
fn normalized<A: Arith>(q: [A; 4]) -> ([A; 4], A) {
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).root();
    (array_of(|k| q[k] / norm), norm)
}

/// The camera-space centre of Gaussian `i` (one per lane).
#[inline(always)]
fn camera_point<A: Arith>(g: &GaussiansRef<'_, A::Scalar>, i: A::Index, cam: &Cam<A>) -> [A; 3] {
    let p = array_of(|k| A::load(i, |j| g.means[j][k]));
    let r = matvec(&cam.rot, p);
    [r[0] + cam.trans[0], r[1] + cam.trans[1], r[2] + cam.trans[2]]
}

/// Whether a camera-space point is past the near plane (false for NaN).
#[inline(always)]
fn in_front<A: Arith>(t: &[A; 3]) -> A::Mask {
    t[2].at_least(A::lit(consts::NEAR_PLANE))
}

/// Intermediates shared by forward and backward.
struct Geometry<A: Arith> {
    t: [A; 3],
    rot_q: M3<A>,
    qn: [A; 4],
    q_norm: A,
    scale: [A; 3],
    m: M3<A>,
    sigma_cam: M3<A>,
    /// clamped x/z, y/z and whether each was clamped.
    uv: [A; 2],
    clamped: [A::Mask; 2],
    j: [[A; 3]; 2],
    cov: [A; 3],
}

/// The libm calls of Gaussian `i` (one per lane), made before any other work so that no
/// vector value is live across them: the scales e^log_scale and e^-logit of the sigmoid.
struct Exps<A> {
    scale: [A; 3],
    neg_logit: A,
}

#[inline(always)]
fn exps<A: Arith>(g: &GaussiansRef<'_, A::Scalar>, i: A::Index) -> Exps<A> {
    Exps {
        // Written out, not through a closure: with the exp inlined the closure would be left out
        // of line, compiled for the baseline CPU.
        scale: [scale_exp(g, i, 0), scale_exp(g, i, 1), scale_exp(g, i, 2)],
        neg_logit: A::load(i, |j| -g.opacity_logits[j]).exp_each(),
    }
}

/// e^(log scale k) of Gaussian `i`.
#[inline(always)]
fn scale_exp<A: Arith>(g: &GaussiansRef<'_, A::Scalar>, i: A::Index, k: usize) -> A {
    A::load(i, |j| g.log_scales[j][k]).exp_each()
}

/// sigmoid(logit) = 1 / (1 + e^-logit).
#[inline(always)]
fn opacity<A: Arith>(e: &Exps<A>) -> A {
    A::lit(1.0) / (A::lit(1.0) + e.neg_logit)
}

/// The 3D covariance seen from the camera, for a point `t` in front of it.
#[inline(always)]
fn geometry<A: Arith>(
    g: &GaussiansRef<'_, A::Scalar>,
    i: A::Index,
    cam: &Cam<A>,
    t: [A; 3],
    e: &Exps<A>,
) -> Geometry<A> {
    let z = t[2];
    let (qn, q_norm) = normalized(array_of(|k| A::load(i, |j| g.rotations[j][k])));
    let rot_q = quat_to_rot(qn);
    let scale = e.scale;
    let mut m = rot_q;
    for row in &mut m {
        for k in 0..3 {
            row[k] = row[k] * scale[k];
        }
    }
    let sigma = matmul(&m, &transpose(&m));
    let sigma_cam = matmul(&matmul(&cam.rot, &sigma), &transpose(&cam.rot));
    // v < -neg: -neg; v > pos: pos; else (NaN included) v.
    #[inline(always)]
    fn clamp<A: Arith>(v: A, (neg, pos): (A, A)) -> (A, A::Mask) {
        let below = v.less(-neg);
        let above = A::and(A::not(below), v.greater(pos));
        (A::pick(below, -neg, A::pick(above, pos, v)), A::not(A::and(A::not(below), A::not(above))))
    }
    let (u, cu) = clamp(t[0] / z, cam.lim_x);
    let (v, cv) = clamp(t[1] / z, cam.lim_y);
    let o = A::lit(0.0);
    let j = [[cam.fx / z, o, -cam.fx * u / z], [o, cam.fy / z, -cam.fy * v / z]];
    // cov2d = J Sigma_cam J^T + dilation I. A counted loop: nested `array_of` closures were
    // left out of line.
    let mut js = [[o; 3]; 2];
    for r in 0..2 {
        for c in 0..3 {
            js[r][c] = j[r][0] * sigma_cam[0][c] + j[r][1] * sigma_cam[1][c] + j[r][2] * sigma_cam[2][c];
        }
    }
    let dot = |a: &[A; 3], b: &[A; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let dil = A::lit(consts::DILATION);
    let cov = [dot(&js[0], &j[0]) + dil, dot(&js[0], &j[1]), dot(&js[1], &j[1]) + dil];
    Geometry { t, rot_q, qn, q_norm, scale, m, sigma_cam, uv: [u, v], clamped: [cu, cv], j, cov }
}

/// Unit direction from the camera centre to the Gaussian, and the distance (zeros at the centre).
#[inline(always)]
fn view_dir<A: Arith>(g: &GaussiansRef<'_, A::Scalar>, i: A::Index, cam: &Cam<A>) -> ([A; 3], A) {
    let p: [A; 3] = array_of(|k| A::load(i, |j| g.means[j][k]));
    let d = [p[0] - cam.center[0], p[1] - cam.center[1], p[2] - cam.center[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).root();
    let away = len.greater(A::lit(0.0));
    let zero = A::lit(0.0);
    (array_of(|k| A::pick(away, d[k] / len, zero)), A::pick(away, len, zero))
}

/// Colour before the clamp: sum_k b_k sh_k + 0.5, per channel.
#[inline(always)]
fn raw_color<A: Arith>(g: &GaussiansRef<'_, A::Scalar>, i: A::Index, degree: u32, basis: &[A; 16]) -> [A; 3] {
    let count = sh::sh_count(degree);
    let mut buf = [MaybeUninit::uninit(); 48];
    let sh = A::load_runs(i, g.sh, g.coeffs_per_channel() * 3, &mut buf[..count * 3]);
    let mut c = [A::lit(0.5); 3];
    for k in 0..count {
        for ch in 0..3 {
            c[ch] = c[ch] + basis[k] * sh[k * 3 + ch];
        }
    }
    c
}

/// The 2D quantities of Gaussian `i` (one per lane) that need no f64.
pub(super) struct Screen<A: Arith> {
    pub mean: [A; 2],
    pub conic: [A; 3],
    pub depth: A,
    /// det of the 2D covariance: the Gaussian is degenerate unless > 0.
    pub det: A,
    pub lambda_max: A,
    /// The 2D covariance's diagonal.
    pub cov_diag: [A; 2],
}

#[inline(always)]
fn screen<A: Arith>(geo: &Geometry<A>, cam: &Cam<A>) -> Screen<A> {
    let [a, b, c] = geo.cov;
    let det = a * c - b * b;
    let z = geo.t[2];
    let mean = [cam.fx * geo.t[0] / z + cam.cx, cam.fy * geo.t[1] / z + cam.cy];
    let mid = A::lit(0.5) * (a + c);
    let lambda_max = mid + (mid * mid - det).max_of(A::lit(0.1)).root();
    Screen { mean, conic: [c / det, -b / det, a / det], depth: z, det, lambda_max, cov_diag: [a, c] }
}

/// Opacity and colour (clamped at 0) of Gaussian `i` (one per lane).
#[inline(always)]
fn shade<A: Arith>(
    g: &GaussiansRef<'_, A::Scalar>,
    i: A::Index,
    cam: &Cam<A>,
    degree: u32,
    e: &Exps<A>,
) -> (A, [A; 3]) {
    let (n, _) = view_dir(g, i, cam);
    let mut bas = [A::lit(0.0); 16];
    sh::basis(degree, n, &mut bas);
    let zero = A::lit(0.0);
    (opacity(e), {
        let raw = raw_color(g, i, degree, &bas);
        array_of(|ch| raw[ch].max_of(zero))
    })
}

/// The screen radius, when the Gaussian is non-degenerate and its radius square meets the
/// image (f64, per Gaussian).
pub(super) fn radius_on_screen<T: Real>(mean: [T; 2], det: T, lambda_max: T, width: u32, height: u32) -> Option<u32> {
    if !(det > T::zero()) {
        return None;
    }
    // Ceil in f64 is ceil in T: the integer above a T value is a T value.
    let r = ceil_f64((lit::<T>(3.0) * lambda_max.sqrt()).to_f64()?);
    let (w, h) = (width as f64, height as f64);
    let (mx, my) = (mean[0].to_f64()?, mean[1].to_f64()?);
    if !(mx + r > 0.0 && mx - r < w && my + r > 0.0 && my - r < h) {
        return None;
    }
    Some(r as u32)
}

/// [`radius_on_screen`] of N f32 Gaussians (lane l: `Some(radius[l])` where `on_screen[l]`), to
/// the bit, without branches so the kernels run it in lanes: `ceil_f64_lanes` (one rounding
/// instruction) for `ceil_f64`, masks for the tests, and the radius, an integer in [0, 2^63],
/// clamped to u32 as the saturating cast does.
#[inline(always)]
pub(super) fn radii_on_screen<const N: usize>(
    mean: [&[f32; N]; 2],
    det: &[f32; N],
    lambda_max: &[f32; N],
    width: u32,
    height: u32,
) -> ([u32; N], [bool; N]) {
    // Index loops over arrays: the form LLVM vectorises (`array_of` stayed one lane at a time).
    let (w, h) = (width as f64, height as f64);
    let (mut radius, mut on_screen) = ([0u32; N], [false; N]);
    for l in 0..N {
        let r = ceil_f64_lanes((3.0f32 * lambda_max[l].sqrt()) as f64);
        let (mx, my) = (mean[0][l] as f64, mean[1][l] as f64);
        on_screen[l] = (det[l] > 0.0) & (mx + r > 0.0) & (mx - r < w) & (my + r > 0.0) & (my - r < h);
        // SAFETY: min keeps r (never NaN, never negative) within u32.
        radius[l] = unsafe { r.min(u32::MAX as f64).to_int_unchecked::<u32>() };
    }
    (radius, on_screen)
}

/// The pixels whose centres lie in the ellipse where opacity * exp(power) >= ALPHA_MIN,
/// 0.5 d^T conic d <= ln(255 opacity), as an inclusive box clipped to the image (f64, per
/// Gaussian; `conic_a` is the conic's first entry). Outside it the f32 falloff is below
/// ALPHA_MIN, so the box changes which pixels are evaluated, never a result.
///
/// The half-widths carry a margin for the f32 evaluation: the falloff's power and the conic
/// (the inverse of the covariance whose diagonal is `cov_diag`) are accurate to a few units
/// in the last place times the condition a c / det, so the reach is widened by 128 of those
/// and by 1e-3 of itself (exp_fast and the threshold's rounding, at most 1e-5), and the
/// half-width by 1e-4 of itself and 0.02 px. The result is also kept inside the box of the
/// earlier rule (half-widths one pixel wider, rounded outwards), so that no pixel is
/// evaluated that was not before: for every Gaussian the images and gradients keep their bits.
///
/// Also returns `Splat2d::quad_max`: twice the widened reach (rounded up), +inf where the
/// tight rule does not apply.
pub(super) fn pixel_box<T: Real>(
    mean: [T; 2],
    cov_diag: [T; 2],
    conic_a: T,
    opacity: T,
    width: u32,
    height: u32,
) -> ([i32; 4], T) {
    let f = |v: T| [v.to_f64().unwrap_or(f64::NAN)];
    let (boxes, quad_max) = pixel_boxes::<1>(mean.map(f), cov_diag.map(f), f(conic_a), f(opacity), width, height);
    (boxes[0], lit(quad_max[0]))
}

/// [`pixel_box`] of N Gaussians at once, from their values in f64 (and `quad_max` in f64, to be
/// rounded to the splat's type). Each step is one loop over the lanes and the one-Gaussian
/// rule's branches are selects, inlined into the SIMD projection and so built for its CPU
/// features (LLVM makes the square roots, roundings and bounds vector instructions, as long as
/// no step branches: see `fastmath::zero_where_nan`; the logarithm stays a libm call per lane).
/// Every lane computes every branch's values with the same operations and keeps the branch the
/// rule takes: the bits are the rule's whatever N is.
#[inline(always)]
pub(super) fn pixel_boxes<const N: usize>(
    mean: [[f64; N]; 2],
    var: [[f64; N]; 2],
    conic_a: [f64; N],
    opacity: [f64; N],
    width: u32,
    height: u32,
) -> ([[i32; 4]; N], [f64; N]) {
    let ratio: [f64; N] = array_of(|l| opacity[l] / consts::ALPHA_MIN);
    let reach: [f64; N] = array_of(|l| ratio[l].ln());
    let hw = half_widths(reach, var, conic_a);
    // Per axis, the earlier rule's bounds (clipped to -1 and the image size), then the tight
    // rule's inside them.
    let limit = [width as f64, height as f64];
    let mut bounds = [[[0i32; N]; 4]; 2];
    for k in 0..2 {
        let m = mean[k];
        let (w, e) = (hw.wide[k], hw.tight[k]);
        let lo: [i32; N] = array_of(|l| to_i32(floor_f64_lanes(m[l] - w[l] - 0.5).max(-1.0)));
        let hi: [i32; N] = array_of(|l| to_i32(ceil_f64_lanes(m[l] + w[l] - 0.5).min(limit[k])));
        let cut_lo: [i32; N] = array_of(|l| to_i32(ceil_f64_lanes(m[l] - e[l] - 0.5)).max(lo[l]));
        let cut_hi: [i32; N] = array_of(|l| to_i32(floor_f64_lanes(m[l] + e[l] - 0.5)).min(hi[l]));
        bounds[0][2 * k] = lo;
        bounds[0][2 * k + 1] = hi;
        bounds[1][2 * k] = cut_lo;
        bounds[1][2 * k + 1] = cut_hi;
    }
    // The tight box needs a finite mean; no box at all where the reach is not positive.
    let cut: [bool; N] = array_of(|l| hw.applies[l] && mean[0][l].is_finite() && mean[1][l].is_finite());
    let reaches: [bool; N] = array_of(|l| !(reach[l] <= 0.0));
    let empty = [0, -1, 0, -1];
    let boxes = array_of(|l| {
        let rule = if cut[l] { 1 } else { 0 };
        let b: [i32; 4] = array_of(|j| bounds[rule][j][l]);
        if reaches[l] { b } else { empty }
    });
    let quad_max = array_of(|l| {
        let bound = 2.0 * reach[l] * (1.0 + hw.margin[l]) * (1.0 + 1e-6);
        if !reaches[l] {
            0.0
        } else if hw.applies[l] {
            bound
        } else {
            f64::INFINITY
        }
    });
    (boxes, quad_max)
}

/// `v as i32` (NaN to 0, out of range to the nearest bound) without the saturating cast's
/// branches (cachegrind, 4 lego steps: the projection's mispredicts 0.82 M -> 0.59 M).
#[inline(always)]
fn to_i32(v: f64) -> i32 {
    let clamped = zero_where_nan(v, v.clamp(i32::MIN as f64, i32::MAX as f64));
    // SAFETY: `clamped` is finite and within the i32 range.
    unsafe { clamped.to_int_unchecked() }
}

/// The tight rule's widening of a half-width: this part of itself, then this many pixels (see
/// [`pixel_box`]; the row chords widen theirs the same way).
pub(super) const HALF_WIDTH_WIDEN: f64 = 1e-4;
pub(super) const HALF_WIDTH_WIDEN_PX: f64 = 0.02;

/// The tight rule's relative widening u of the reach (see [`pixel_box`]).
#[inline(always)]
fn reach_margin(var: [f64; 2], conic_a: f64) -> f64 {
    128.0 * f64::from(f32::EPSILON) * var[0] * conic_a + 1e-3
}

/// [`pixel_box`]'s half-widths for reach ln(opacity / ALPHA_MIN) > 0, the covariance's diagonal
/// `var` and the conic's first entry: the earlier rule's, and the tight rule's where its margin
/// is finite and the opacity not within 1% of ALPHA_MIN. (The GPU parity check's view of the
/// rule; the projection takes [`half_widths`] of its lanes.)
#[cfg(test)]
pub(super) fn box_half_widths(reach: f64, var: [f64; 2], conic_a: f64) -> ([f64; 2], Option<[f64; 2]>) {
    let hw = half_widths([reach], var.map(|v| [v]), [conic_a]);
    (hw.wide.map(|w| w[0]), hw.applies[0].then(|| hw.tight.map(|t| t[0])))
}

/// [`box_half_widths`] of N lanes: per axis the earlier rule's half-widths and the tight rule's
/// (meaningful where `applies`), and the reach's margin u.
struct HalfWidths<const N: usize> {
    wide: [[f64; N]; 2],
    tight: [[f64; N]; 2],
    applies: [bool; N],
    margin: [f64; N],
}

#[inline(always)]
fn half_widths<const N: usize>(reach: [f64; N], var: [[f64; N]; 2], conic_a: [f64; N]) -> HalfWidths<N> {
    let root: [[f64; N]; 2] = array_of(|k| array_of(|l| (2.0 * reach[l] * var[k][l]).sqrt()));
    // The reach grows by the factor 1 + u, so the half-widths by sqrt(1 + u) <= 1 + u / 2; the
    // condition a c / det is a times the conic's first entry, c / det (no division). Opacities
    // within 1% of ALPHA_MIN keep the earlier box: there 1e-5 is more than 1e-3 of the reach.
    let margin: [f64; N] = array_of(|l| reach_margin([var[0][l], var[1][l]], conic_a[l]));
    let applies = array_of(|l| margin[l].is_finite() && margin[l] > 0.0 && reach[l] >= 0.01);
    let grow: [f64; N] = array_of(|l| (1.0 + 0.5 * margin[l]) * (1.0 + HALF_WIDTH_WIDEN));
    HalfWidths {
        wide: array_of(|k| array_of(|l| root[k][l] + 1.0)),
        tight: array_of(|k| array_of(|l| root[k][l] * grow[l] + HALF_WIDTH_WIDEN_PX)),
        applies,
        margin,
    }
}

/// Projects Gaussian `i`; None when culled (behind the near plane, degenerate, or off-screen).
pub fn project<T: Real>(g: &GaussiansRef<'_, T>, i: usize, cam: &Cam<T>, degree: u32) -> Option<Splat2d<T>> {
    let t = camera_point(g, i, cam);
    if !in_front(&t) {
        return None;
    }
    let e = exps(g, i);
    let geo = geometry(g, i, cam, t, &e);
    let s = screen(&geo, cam);
    let radius = radius_on_screen(s.mean, s.det, s.lambda_max, cam.width, cam.height)?;
    let (opacity, color) = shade(g, i, cam, degree, &e);
    let (pixel_box, quad_max) = pixel_box(s.mean, s.cov_diag, s.conic[0], opacity, cam.width, cam.height);
    Some(Splat2d { mean: s.mean, conic: s.conic, depth: s.depth, opacity, color, radius, pixel_box, quad_max })
}

/// Where a range of Gaussians is projected: splat k and whether it is visible, as two arrays.
/// (`Option<Splat2d>` would add a tag beside each cache-line-sized splat: twice the bytes,
/// and two lines per read.) A culled Gaussian's splat is the default.
pub struct ProjectedMut<'a, T> {
    splats: &'a mut [Splat2d<T>],
    visible: &'a mut [bool],
}

impl<'a, T: Real> ProjectedMut<'a, T> {
    pub fn new(splats: &'a mut [Splat2d<T>], visible: &'a mut [bool]) -> Self {
        assert_eq!(splats.len(), visible.len(), "one visibility flag per splat");
        ProjectedMut { splats, visible }
    }

    pub fn len(&self) -> usize {
        self.splats.len()
    }

    pub fn is_empty(&self) -> bool {
        self.splats.is_empty()
    }

    /// Entry k set to [`project`]'s answer.
    #[inline(always)]
    pub fn put(&mut self, k: usize, projected: Option<Splat2d<T>>) {
        self.visible[k] = projected.is_some();
        self.splats[k] = projected.unwrap_or_default();
    }

    /// The entries from `at` on.
    pub fn tail(&mut self, at: usize) -> ProjectedMut<'_, T> {
        ProjectedMut { splats: &mut self.splats[at..], visible: &mut self.visible[at..] }
    }
}

/// Entry k of `out` = [`project`] of Gaussian first + k, one at a time.
pub fn project_range_scalar<T: Real>(
    g: &GaussiansRef<'_, T>,
    first: usize,
    cam: &Cam<T>,
    degree: u32,
    mut out: ProjectedMut<'_, T>,
) {
    for k in 0..out.len() {
        out.put(k, project(g, first + k, cam, degree));
    }
}

/// [`project`] of the Gaussians `i` names (one per lane) at once: what needs no f64 (`Screen`, opacity, colour) and
/// whether each lane is in front of the near plane.
#[inline(always)]
pub(super) fn project_lanes<A: Arith>(
    g: &GaussiansRef<'_, A::Scalar>,
    i: A::Index,
    cam: &Cam<A>,
    degree: u32,
) -> (A::Mask, Screen<A>, A, [A; 3]) {
    let e = exps(g, i);
    let t = camera_point(g, i, cam);
    let front = in_front(&t);
    let geo = geometry(g, i, cam, t, &e);
    let (opacity, color) = shade(g, i, cam, degree, &e);
    (front, screen(&geo, cam), opacity, color)
}

/// dL/d(2D quantities) of one Gaussian, summed over pixels.
#[derive(Clone, Copy, Debug, Default)]
pub struct Grad2d<T> {
    pub mean: [T; 2],
    pub conic: [T; 3],
    pub opacity: T,
    pub color: [T; 3],
}

/// Raw-parameter gradients of one Gaussian (SH written into `sh_out`, length K*3).
pub struct RawGrad<T> {
    pub mean: [T; 3],
    pub log_scale: [T; 3],
    pub rotation: [T; 4],
    pub opacity_logit: T,
}

/// Chains `g2` back to raw parameters of visible Gaussian `i`; `color` is its projected
/// colour (forward's `Splat2d::color`), whose zeros mark the channels the clamp cut.
pub fn backward<T: Real>(
    g: &GaussiansRef<'_, T>,
    i: usize,
    cam: &Cam<T>,
    degree: u32,
    g2: &Grad2d<T>,
    color: [T; 3],
    sh_out: &mut [T],
) -> RawGrad<T> {
    let (raw, bas, v_raw) = backward_lanes(g, i, cam, degree, g2, color);
    for k in 0..sh::sh_count(degree) {
        for ch in 0..3 {
            sh_out[k * 3 + ch] = bas[k] * v_raw[ch];
        }
    }
    raw
}

/// [`backward`] of the Gaussians `i` names (one per lane) at once. The SH gradients are not
/// written: coefficient k of channel ch gets `basis[k] * v_raw[ch]` (returned as (raw, basis,
/// v_raw)).
#[inline(always)]
pub(super) fn backward_lanes<A: Arith>(
    g: &GaussiansRef<'_, A::Scalar>,
    i: A::Index,
    cam: &Cam<A>,
    degree: u32,
    g2: &Grad2d<A>,
    color: [A; 3],
) -> (RawGrad<A>, [A; 16], [A; 3]) {
    let zero = A::lit(0.0);
    let e = exps(g, i);
    let geo = geometry(g, i, cam, camera_point(g, i, cam), &e);
    let [x, y, z] = geo.t;
    let mut v_t = [zero; 3];

    // Colour: SH coefficients and the view direction.
    let (n, len) = view_dir(g, i, cam);
    let mut bas = [zero; 16];
    sh::basis(degree, n, &mut bas);
    // colour = max(raw, 0), so raw > 0 exactly where colour > 0 (a NaN raw gave 0).
    let v_raw: [A; 3] = array_of(|ch| A::pick(color[ch].greater(zero), g2.color[ch], zero));
    let count = sh::sh_count(degree);
    let mut v_mean = [zero; 3];
    if degree > 0 {
        let mut dbas = [[zero; 3]; 16];
        sh::basis_grad(degree, n, &mut dbas);
        let mut buf = [MaybeUninit::uninit(); 48];
        let sh = A::load_runs(i, g.sh, g.coeffs_per_channel() * 3, &mut buf[..count * 3]);
        let mut v_n = [zero; 3];
        for (k, db) in dbas.iter().enumerate().take(count).skip(1) {
            let sh = |ch: usize| sh[k * 3 + ch];
            let s = zero + v_raw[0] * sh(0) + v_raw[1] * sh(1) + v_raw[2] * sh(2);
            for a in 0..3 {
                v_n[a] = v_n[a] + s * db[a];
            }
        }
        let nd = n[0] * v_n[0] + n[1] * v_n[1] + n[2] * v_n[2];
        let away = len.greater(zero);
        for a in 0..3 {
            v_mean[a] = A::pick(away, (v_n[a] - n[a] * nd) / len, zero);
        }
    }

    // Opacity through the sigmoid.
    let o = opacity(&e);
    let opacity_logit = g2.opacity * o * (A::lit(1.0) - o);

    // Mean2d.
    v_t[0] = v_t[0] + g2.mean[0] * cam.fx / z;
    v_t[1] = v_t[1] + g2.mean[1] * cam.fy / z;
    v_t[2] = v_t[2] - (g2.mean[0] * cam.fx * x + g2.mean[1] * cam.fy * y) / (z * z);

    // Conic -> cov2d: V_cov = -Q V_Q Q with V_Q the full symmetric gradient.
    let [a, b, c] = geo.cov;
    let det = a * c - b * b;
    let q = [[c / det, -b / det], [-b / det, a / det]];
    let half = A::lit(0.5);
    let vq = [[g2.conic[0], half * g2.conic[1]], [half * g2.conic[1], g2.conic[2]]];
    let mut v_cov = [[zero; 2]; 2];
    for r in 0..2 {
        for s in 0..2 {
            let mut acc = zero;
            for k in 0..2 {
                for l in 0..2 {
                    acc = acc + q[r][k] * vq[k][l] * q[l][s];
                }
            }
            v_cov[r][s] = -acc;
        }
    }

    // cov2d = J Sc J^T: V_Sc = J^T V J, V_J = 2 V J Sc.
    let j = geo.j;
    let mut v_sc = [[zero; 3]; 3];
    for r in 0..3 {
        for s in 0..3 {
            let mut acc = zero;
            for k in 0..2 {
                for l in 0..2 {
                    acc = acc + j[k][r] * v_cov[k][l] * j[l][s];
                }
            }
            v_sc[r][s] = acc;
        }
    }
    let two = A::lit(2.0);
    let mut v_j = [[zero; 3]; 2];
    for r in 0..2 {
        for s in 0..3 {
            let mut acc = zero;
            for k in 0..2 {
                for l in 0..3 {
                    acc = acc + v_cov[r][k] * j[k][l] * geo.sigma_cam[l][s];
                }
            }
            v_j[r][s] = two * acc;
        }
    }
    // J = [[fx/z, 0, -fx u/z], [0, fy/z, -fy v/z]], u = clamp(x/z).
    let [u, v] = geo.uv;
    let z2 = z * z;
    v_t[2] = v_t[2] - v_j[0][0] * cam.fx / z2 - v_j[1][1] * cam.fy / z2;
    v_t[2] = v_t[2] + v_j[0][2] * cam.fx * u / z2 + v_j[1][2] * cam.fy * v / z2;
    // Where u = x / z was not clamped, d(-fx u / z) also reaches x (and z again).
    let free = [A::not(geo.clamped[0]), A::not(geo.clamped[1])];
    v_t[0] = A::pick(free[0], v_t[0] - v_j[0][2] * cam.fx / z2, v_t[0]);
    v_t[2] = A::pick(free[0], v_t[2] + v_j[0][2] * cam.fx * x / (z2 * z), v_t[2]);
    v_t[1] = A::pick(free[1], v_t[1] - v_j[1][2] * cam.fy / z2, v_t[1]);
    v_t[2] = A::pick(free[1], v_t[2] + v_j[1][2] * cam.fy * y / (z2 * z), v_t[2]);

    // Camera-space mean back to world.
    let v_world = matvec(&transpose(&cam.rot), v_t);
    for a in 0..3 {
        v_mean[a] = v_mean[a] + v_world[a];
    }

    // Sc = W Sigma W^T; Sigma = M M^T; M = R diag(s).
    let v_sigma = matmul(&matmul(&transpose(&cam.rot), &v_sc), &cam.rot);
    let v_m = {
        let mut out = [[zero; 3]; 3];
        for r in 0..3 {
            for s in 0..3 {
                let sym = |p: usize, q: usize| v_sigma[p][q] + v_sigma[q][p];
                out[r][s] = zero + sym(r, 0) * geo.m[0][s] + sym(r, 1) * geo.m[1][s] + sym(r, 2) * geo.m[2][s];
            }
        }
        out
    };
    let mut log_scale = [zero; 3];
    let mut v_r = [[zero; 3]; 3];
    for s in 0..3 {
        let mut acc = zero;
        for r in 0..3 {
            acc = acc + v_m[r][s] * geo.rot_q[r][s];
            v_r[r][s] = v_m[r][s] * geo.scale[s];
        }
        log_scale[s] = acc * geo.scale[s];
    }
    let [qw, qx, qy, qz] = geo.qn;
    let vr = v_r;
    let v_qn = [
        two * (-qz * vr[0][1] + qy * vr[0][2] + qz * vr[1][0] - qx * vr[1][2] - qy * vr[2][0] + qx * vr[2][1]),
        two * (qy * vr[0][1] + qz * vr[0][2] + qy * vr[1][0] - two * qx * vr[1][1] - qw * vr[1][2]
            + qz * vr[2][0]
            + qw * vr[2][1]
            - two * qx * vr[2][2]),
        two * (-two * qy * vr[0][0] + qx * vr[0][1] + qw * vr[0][2] + qx * vr[1][0] + qz * vr[1][2] - qw * vr[2][0]
            + qz * vr[2][1]
            - two * qy * vr[2][2]),
        two * (-two * qz * vr[0][0] - qw * vr[0][1] + qx * vr[0][2] + qw * vr[1][0] - two * qz * vr[1][1]
            + qy * vr[1][2]
            + qx * vr[2][0]
            + qy * vr[2][1]),
    ];
    let dq = zero + geo.qn[0] * v_qn[0] + geo.qn[1] * v_qn[1] + geo.qn[2] * v_qn[2] + geo.qn[3] * v_qn[3];
    let rotation = array_of(|k| (v_qn[k] - geo.qn[k] * dq) / geo.q_norm);

    (RawGrad { mean: v_mean, log_scale, rotation, opacity_logit }, bas, v_raw)
}

/// What the backward of the projection reads per scene Gaussian.
pub struct BackwardIn<'a, T> {
    /// dL/d(2D quantities), in scene order.
    pub g2: &'a [Grad2d<T>],
    /// Projected colour (forward's `Splat2d::color`), in scene order.
    pub colors: &'a [[T; 3]],
    pub visible: &'a [bool],
}

impl<T: Real> BackwardIn<'_, T> {
    /// Gaussian i's 2D gradient and projected colour, or None where no pixel sent it a
    /// gradient (not visible, or hidden behind saturated pixels): every raw gradient is then 0.
    #[inline(always)]
    pub fn active(&self, i: usize) -> Option<(Grad2d<T>, [T; 3])> {
        let d = &self.g2[i];
        let zero = T::zero();
        let untouched = d.mean == [zero; 2] && d.conic == [zero; 3] && d.opacity == zero && d.color == [zero; 3];
        if !self.visible[i] || untouched {
            return None;
        }
        Some((*d, self.colors[i]))
    }
}

/// Where the raw-parameter gradients of a run of Gaussians go, one entry each (`sh`: K*3 per
/// Gaussian). The buffers start uninitialised: a backward writes every entry once, zeros for
/// the Gaussians it skips, so no separate pass has to clear them.
pub struct RawGradOut<'a, T> {
    pub means: &'a mut [MaybeUninit<[T; 3]>],
    pub log_scales: &'a mut [MaybeUninit<[T; 3]>],
    pub rotations: &'a mut [MaybeUninit<[T; 4]>],
    pub logits: &'a mut [MaybeUninit<T>],
    pub sh: &'a mut [MaybeUninit<T>],
}

impl<'a, T> RawGradOut<'a, T> {
    /// Into buffers that are already initialised (a reused scratch run).
    ///
    /// # Safety
    /// Only initialised values may be written through the result (the backward kernels write
    /// with `put` and `put_zero`), so that `g` stays valid when it is read again.
    pub unsafe fn over(g: GaussiansMut<'a, T>) -> Self {
        fn uninit<U>(v: &mut [U]) -> &mut [MaybeUninit<U>] {
            // SAFETY: MaybeUninit<U> has the layout of U; the caller of `over` writes only
            // initialised values.
            unsafe { &mut *(v as *mut [U] as *mut [MaybeUninit<U>]) }
        }
        RawGradOut {
            means: uninit(g.means),
            log_scales: uninit(g.log_scales),
            rotations: uninit(g.rotations),
            logits: uninit(g.opacity_logits),
            sh: uninit(g.sh),
        }
    }
}

impl<T: Real> RawGradOut<'_, T> {
    /// Gaussians in the run.
    pub fn len(&self) -> usize {
        self.logits.len()
    }

    pub fn is_empty(&self) -> bool {
        self.logits.is_empty()
    }

    /// Entry j gets `raw`, and SH values `sh(k, channel)` for coefficients k < `n_coeffs`
    /// followed by zeros; `row` is the SH values per Gaussian.
    #[inline(always)]
    pub fn put(&mut self, j: usize, row: usize, raw: &RawGrad<T>, n_coeffs: usize, sh: impl Fn(usize, usize) -> T) {
        self.means[j].write(raw.mean);
        self.log_scales[j].write(raw.log_scale);
        self.rotations[j].write(raw.rotation);
        self.logits[j].write(raw.opacity_logit);
        let (live, rest) = self.sh[j * row..(j + 1) * row].split_at_mut(n_coeffs * 3);
        for (k, coeff) in live.chunks_exact_mut(3).enumerate() {
            for (ch, v) in coeff.iter_mut().enumerate() {
                v.write(sh(k, ch));
            }
        }
        for v in rest {
            v.write(T::zero());
        }
    }

    /// Entry j gets zeros (a Gaussian no pixel sent a gradient).
    #[inline(always)]
    pub fn put_zero(&mut self, j: usize, row: usize) {
        let zero = T::zero();
        let raw = RawGrad { mean: [zero; 3], log_scale: [zero; 3], rotation: [zero; 4], opacity_logit: zero };
        self.put(j, row, &raw, 0, |_, _| zero);
    }
}

/// [`backward`] of Gaussians first.. of `out`, one at a time (zeros for the inactive ones).
pub fn backward_range_scalar<T: Real>(
    g: &GaussiansRef<'_, T>,
    first: usize,
    cam: &Cam<T>,
    degree: u32,
    inp: &BackwardIn<T>,
    mut out: RawGradOut<T>,
) {
    let row = g.coeffs_per_channel() * 3;
    assert_eq!(out.sh.len(), out.len() * row, "SH rows of the wrong width");
    let count = sh::sh_count(degree);
    for j in 0..out.len() {
        match inp.active(first + j) {
            Some((g2, color)) => {
                let (raw, bas, v_raw) = backward_lanes(g, first + j, cam, degree, &g2, color);
                out.put(j, row, &raw, count, |k, ch| bas[k] * v_raw[ch]);
            }
            None => out.put_zero(j, row),
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::super::composite::eval_alpha;
    use super::*;

    /// The box of the earlier rule: half-widths a pixel wider, rounded outwards.
    fn wide_box(mean: [f64; 2], cov_diag: [f64; 2], opacity: f64, w: f64, h: f64) -> [i32; 4] {
        let reach = (opacity / consts::ALPHA_MIN).ln();
        let (ex, ey) = ((2.0 * reach * cov_diag[0]).sqrt() + 1.0, (2.0 * reach * cov_diag[1]).sqrt() + 1.0);
        [
            (mean[0] - ex - 0.5).floor().max(-1.0) as i32,
            (mean[0] + ex - 0.5).ceil().min(w) as i32,
            (mean[1] - ey - 0.5).floor().max(-1.0) as i32,
            (mean[1] + ey - 0.5).ceil().min(h) as i32,
        ]
    }

    /// The one-Gaussian box rule as it was written before `pixel_boxes` (branches, the integer
    /// round-trip floor), kept as the reference the lane form must match bit for bit.
    fn former_pixel_box(mean: [f64; 2], var: [f64; 2], conic_a: f64, opacity: f64, w: u32, h: u32) -> ([i32; 4], f64) {
        use super::super::fastmath::floor_f64;
        let (mx, my) = (mean[0], mean[1]);
        let reach = (opacity / consts::ALPHA_MIN).ln();
        if reach <= 0.0 {
            return ([0, -1, 0, -1], 0.0);
        }
        let root = [(2.0 * reach * var[0]).sqrt(), (2.0 * reach * var[1]).sqrt()];
        let u = 128.0 * f64::from(f32::EPSILON) * var[0] * conic_a + 1e-3;
        let tight = (u.is_finite() && u > 0.0 && reach >= 0.01).then(|| {
            let grow = (1.0 + 0.5 * u) * (1.0 + 1e-4);
            [root[0] * grow + 0.02, root[1] * grow + 0.02]
        });
        let [wx, wy] = [root[0] + 1.0, root[1] + 1.0];
        let quad_max = if tight.is_some() { 2.0 * reach * (1.0 + u) * (1.0 + 1e-6) } else { f64::INFINITY };
        let wide = [
            floor_f64(mx - wx - 0.5).max(-1.0) as i32,
            ceil_f64(mx + wx - 0.5).min(w as f64) as i32,
            floor_f64(my - wy - 0.5).max(-1.0) as i32,
            ceil_f64(my + wy - 0.5).min(h as f64) as i32,
        ];
        let Some([ex, ey]) = tight.filter(|_| mx.is_finite() && my.is_finite()) else {
            return (wide, quad_max);
        };
        let cut = [
            (ceil_f64(mx - ex - 0.5) as i32).max(wide[0]),
            (floor_f64(mx + ex - 0.5) as i32).min(wide[1]),
            (ceil_f64(my - ey - 0.5) as i32).max(wide[2]),
            (floor_f64(my + ey - 0.5) as i32).min(wide[3]),
        ];
        (cut, quad_max)
    }

    /// Compares `pixel_boxes::<N>` with the former rule on `inputs`, N at a time.
    fn check_lanes<const N: usize>(inputs: &[([f64; 2], [f64; 2], f64, f64)]) {
        for group in inputs.chunks_exact(N) {
            let lane = |f: &dyn Fn(usize) -> f64| -> [f64; N] { std::array::from_fn(f) };
            let (boxes, quad) = pixel_boxes::<N>(
                [lane(&|l| group[l].0[0]), lane(&|l| group[l].0[1])],
                [lane(&|l| group[l].1[0]), lane(&|l| group[l].1[1])],
                lane(&|l| group[l].2),
                lane(&|l| group[l].3),
                200,
                120,
            );
            for (l, &(mean, var, conic_a, opacity)) in group.iter().enumerate() {
                let (want_box, want_quad) = former_pixel_box(mean, var, conic_a, opacity, 200, 120);
                let at = format!("N={N} mean {mean:?} var {var:?} conic_a {conic_a} opacity {opacity}");
                assert_eq!(boxes[l], want_box, "box, {at}");
                assert_eq!(quad[l].to_bits(), want_quad.to_bits(), "quad_max, {at}");
            }
        }
    }

    #[test]
    fn pixel_boxes_of_every_width_give_the_former_rules_bits() {
        let mut rng = Pcg64::seed_from_u64(21);
        let odd = [0.0, -0.0, -3.0, 1e-300, 1e300, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 5e9, -5e9];
        let opacities =
            [0.0, consts::ALPHA_MIN, consts::ALPHA_MIN * 1.005, consts::ALPHA_MIN * 1.02, 1.0, 2.0, f64::NAN];
        let mut inputs = Vec::new();
        for i in 0..40_000 {
            let mut mean = [rng.random_range(-300.0..500.0), rng.random_range(-300.0..400.0)];
            let mut var = [10f64.powf(rng.random_range(-2.0..4.0)), 10f64.powf(rng.random_range(-2.0..4.0))];
            let mut conic_a = 1.0 / var[0] * rng.random_range(1.0..1e4);
            let mut opacity = rng.random_range(0.0..1.0);
            if i % 7 == 0 {
                // Pixel centres, so the floor and ceil land on integers.
                mean = mean.map(|m: f64| m.round() + 0.5);
            }
            if i % 5 == 0 {
                match rng.random_range(0..5) {
                    0 => mean[rng.random_range(0..2)] = odd[rng.random_range(0..odd.len())],
                    1 => var[rng.random_range(0..2)] = odd[rng.random_range(0..odd.len())],
                    2 => conic_a = odd[rng.random_range(0..odd.len())],
                    _ => opacity = opacities[rng.random_range(0..opacities.len())],
                }
            }
            inputs.push((mean, var, conic_a, opacity));
        }
        check_lanes::<1>(&inputs);
        check_lanes::<8>(&inputs);
        check_lanes::<16>(&inputs);
    }

    fn check_radii<const N: usize>(inputs: &[([f32; 2], f32, f32)]) {
        for group in inputs.chunks_exact(N) {
            let mean: [[f32; N]; 2] = [0, 1].map(|k| std::array::from_fn(|l| group[l].0[k]));
            let det: [f32; N] = std::array::from_fn(|l| group[l].1);
            let lambda: [f32; N] = std::array::from_fn(|l| group[l].2);
            let (radius, on_screen) = radii_on_screen::<N>([&mean[0], &mean[1]], &det, &lambda, 200, 120);
            for (l, &(mean, det, lambda)) in group.iter().enumerate() {
                let want = radius_on_screen(mean, det, lambda, 200, 120);
                assert_eq!(on_screen[l].then_some(radius[l]), want, "N={N} mean {mean:?} det {det} lambda {lambda}");
            }
        }
    }

    #[test]
    fn radii_on_screen_of_every_width_give_the_scalar_rules_answers() {
        let mut rng = Pcg64::seed_from_u64(29);
        let odd = [0.0, -0.0, -3.0, 1e-30, 1e30, 3e38, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 5e9, -5e9];
        let (mut kept, mut radii_over_u32) = (0, 0);
        let mut inputs = Vec::new();
        for i in 0..40_000 {
            let mut mean = [rng.random_range(-300.0..500.0f32), rng.random_range(-300.0..400.0f32)];
            let mut det = rng.random_range(-0.1..2.0f32);
            // Radii from under a pixel to past the image, and (1 in 20) past u32.
            let mut lambda = 10f32.powf(rng.random_range(-3.0..5.0));
            if i % 20 == 0 {
                lambda = 10f32.powf(rng.random_range(19.0..30.0));
            }
            if i % 5 == 0 {
                let v = odd[rng.random_range(0..odd.len())];
                match rng.random_range(0..4) {
                    0 => mean[rng.random_range(0..2)] = v,
                    1 => det = v,
                    _ => lambda = v,
                }
            }
            if let Some(r) = radius_on_screen(mean, det, lambda, 200, 120) {
                kept += 1;
                radii_over_u32 += (r == u32::MAX) as usize;
            }
            inputs.push((mean, det, lambda));
        }
        assert!(kept > 5_000 && radii_over_u32 > 100, "{kept} on screen, {radii_over_u32} radii at u32::MAX");
        check_radii::<1>(&inputs);
        check_radii::<8>(&inputs);
        check_radii::<16>(&inputs);
    }

    /// Splats as `screen` makes them (dilated covariance, its det and conic in T), from
    /// round blobs to needles whose condition a c / det passes 1e4, opacities from just
    /// above 1/255 to 1, means on and off pixel centres and near the image's edges.
    fn splats<T: Real>(n: usize, seed: u64) -> Vec<(Splat2d<T>, [T; 2], T)> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                // Needles of up to 400 px: the sweep stays inside the 64x64 image.
                let major: f64 = if i % 50 == 0 { rng.random_range(10.0..400.0) } else { rng.random_range(0.05..8.0) };
                let minor = major * rng.random_range(0.0..1.0f64).powi(3);
                let theta = rng.random_range(0.0..std::f64::consts::PI);
                let (cs, sn) = (theta.cos(), theta.sin());
                let (l1, l2) = (major * major, minor * minor);
                let t = |v: f64| lit::<T>(v);
                let dilation = t(0.3);
                let a = t(l1 * cs * cs + l2 * sn * sn) + dilation;
                let b = t((l1 - l2) * cs * sn);
                let c = t(l1 * sn * sn + l2 * cs * cs) + dilation;
                let det = a * c - b * b;
                let on_centre = rng.random_bool(0.3);
                let mut coord = || {
                    let v: f64 = rng.random_range(-5.0..69.0);
                    t(if on_centre { v.round() + 0.5 } else { v })
                };
                let mean = [coord(), coord()];
                let opacity = if rng.random_bool(0.2) {
                    // Either side of 1.01 / 255, below which the earlier box is kept.
                    t(consts::ALPHA_MIN * (1.0 + rng.random_range(0.0..0.03f64)))
                } else {
                    t(rng.random_range(consts::ALPHA_MIN..1.0))
                };
                let s = Splat2d { mean, conic: [c / det, -b / det, a / det], opacity, ..Default::default() };
                (s, [a, c], det)
            })
            .collect()
    }

    fn box_holds_every_pixel_alpha_reaches<T: Real>(seed: u64) {
        let (w, h) = (64u32, 64u32);
        let (mut tight_area, mut wide_area) = (0i64, 0i64);
        let (mut worst_condition, mut near_threshold) = (0.0f64, 0usize);
        for (mut s, cov_diag, det) in splats::<T>(3000, seed) {
            if !(det > T::zero()) {
                continue;
            }
            (s.pixel_box, s.quad_max) = pixel_box(s.mean, cov_diag, s.conic[0], s.opacity, w, h);
            let f = |v: T| v.to_f64().unwrap();
            let wide = wide_box(s.mean.map(f), cov_diag.map(f), f(s.opacity), w as f64, h as f64);
            let [x0, x1, y0, y1] = s.pixel_box;
            assert!(
                x0 >= wide[0] && x1 <= wide[1] && y0 >= wide[2] && y1 <= wide[3],
                "{:?} outside {wide:?}",
                s.pixel_box
            );
            let area = |b: [i32; 4]| {
                let clip = |lo: i32, hi: i32, n: u32| (hi.min(n as i32 - 1) - lo.max(0) + 1).max(0) as i64;
                clip(b[0], b[1], w) * clip(b[2], b[3], h)
            };
            (tight_area, wide_area) = (tight_area + area(s.pixel_box), wide_area + area(wide));
            if s.pixel_box != wide {
                // The tight rule decided: how hard were its cases? (Past a condition of about
                // 1e3 its margin outgrows the earlier box's pixel, which then decides.)
                worst_condition = worst_condition.max(f(cov_diag[0]) * f(cov_diag[1]) / f(det));
                near_threshold += (f(s.opacity) < 1.03 * consts::ALPHA_MIN) as usize;
            }
            for y in wide[2].max(0)..=wide[3].min(h as i32 - 1) {
                for x in wide[0].max(0)..=wide[1].min(w as i32 - 1) {
                    let centre = |p: i32| lit::<T>(p as f64 + 0.5);
                    if eval_alpha(&s, centre(x), centre(y)).is_some() {
                        let inside = (x0..=x1).contains(&x) && (y0..=y1).contains(&y);
                        assert!(inside, "pixel ({x}, {y}) has alpha but is outside {:?}: {s:?}", s.pixel_box);
                    }
                }
            }
        }
        // The point of the rule: far fewer pixels to evaluate than the earlier box.
        assert!((tight_area as f64) < 0.8 * wide_area as f64, "{tight_area} of {wide_area} pixels");
        assert!(worst_condition > 300.0 && near_threshold > 20, "easy cases: {worst_condition}, {near_threshold}");
    }

    #[test]
    fn the_pixel_box_holds_every_pixel_alpha_reaches_in_f32_and_f64() {
        box_holds_every_pixel_alpha_reaches::<f32>(1);
        box_holds_every_pixel_alpha_reaches::<f64>(2);
    }
}
