//! Per-Gaussian projection (EWA splatting, 3DGS/gsplat conventions) and its exact backward.

// Index loops read like the matrix algebra they implement; `!(x > y)` forms also reject NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use super::fastmath::{ceil_f64, floor_f64};
use super::sh;
use super::{Real, consts, lit};
use crate::camera::Camera;
use crate::splat::Gaussians;
use crate::splat::quant::sigmoid;

type M3<T> = [[T; 3]; 3];

/// The camera converted once to the working float type, with the J clamp limits.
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

/// What the rasteriser needs of one visible Gaussian.
#[derive(Clone, Copy, Debug, Default)]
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
}

fn matmul<T: Real>(a: &M3<T>, b: &M3<T>) -> M3<T> {
    let mut out = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

fn transpose<T: Real>(a: &M3<T>) -> M3<T> {
    let mut out = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[j][i];
        }
    }
    out
}

fn matvec<T: Real>(a: &M3<T>, v: [T; 3]) -> [T; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn quat_to_rot<T: Real>(q: [T; 4]) -> M3<T> {
    let [w, x, y, z] = q;
    let (one, two) = (T::one(), lit::<T>(2.0));
    [
        [one - two * (y * y + z * z), two * (x * y - w * z), two * (x * z + w * y)],
        [two * (x * y + w * z), one - two * (x * x + z * z), two * (y * z - w * x)],
        [two * (x * z - w * y), two * (y * z + w * x), one - two * (x * x + y * y)],
    ]
}

fn normalized<T: Real>(q: [T; 4]) -> ([T; 4], T) {
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    (q.map(|v| v / norm), norm)
}

/// Intermediates shared by forward and backward.
struct Geometry<T> {
    t: [T; 3],
    rot_q: M3<T>,
    qn: [T; 4],
    q_norm: T,
    scale: [T; 3],
    m: M3<T>,
    sigma_cam: M3<T>,
    /// clamped x/z, y/z and whether each was clamped.
    uv: [T; 2],
    clamped: [bool; 2],
    j: [[T; 3]; 2],
    cov: [T; 3],
}

fn geometry<T: Real>(g: &Gaussians<T>, i: usize, cam: &Cam<T>) -> Option<Geometry<T>> {
    let t = {
        let r = matvec(&cam.rot, g.means[i]);
        [r[0] + cam.trans[0], r[1] + cam.trans[1], r[2] + cam.trans[2]]
    };
    let z = t[2];
    if !(z >= lit(consts::NEAR_PLANE)) {
        return None;
    }
    let (qn, q_norm) = normalized(g.rotations[i]);
    let rot_q = quat_to_rot(qn);
    let scale = g.log_scales[i].map(|s| s.exp());
    let mut m = rot_q;
    for row in &mut m {
        for k in 0..3 {
            row[k] = row[k] * scale[k];
        }
    }
    let sigma = matmul(&m, &transpose(&m));
    let sigma_cam = matmul(&matmul(&cam.rot, &sigma), &transpose(&cam.rot));
    let clamp = |v: T, (neg, pos): (T, T)| {
        if v < -neg {
            (-neg, true)
        } else if v > pos {
            (pos, true)
        } else {
            (v, false)
        }
    };
    let (u, cu) = clamp(t[0] / z, cam.lim_x);
    let (v, cv) = clamp(t[1] / z, cam.lim_y);
    let o = T::zero();
    let j = [[cam.fx / z, o, -cam.fx * u / z], [o, cam.fy / z, -cam.fy * v / z]];
    // cov2d = J Sigma_cam J^T + dilation I
    let js = [0, 1]
        .map(|r| [0, 1, 2].map(|c| j[r][0] * sigma_cam[0][c] + j[r][1] * sigma_cam[1][c] + j[r][2] * sigma_cam[2][c]));
    let dot = |a: &[T; 3], b: &[T; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let dil: T = lit(consts::DILATION);
    let cov = [dot(&js[0], &j[0]) + dil, dot(&js[0], &j[1]), dot(&js[1], &j[1]) + dil];
    Some(Geometry { t, rot_q, qn, q_norm, scale, m, sigma_cam, uv: [u, v], clamped: [cu, cv], j, cov })
}

fn view_dir<T: Real>(g: &Gaussians<T>, i: usize, cam: &Cam<T>) -> ([T; 3], T) {
    let p = g.means[i];
    let d = [p[0] - cam.center[0], p[1] - cam.center[1], p[2] - cam.center[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if len > T::zero() { (d.map(|v| v / len), len) } else { ([T::zero(); 3], T::zero()) }
}

/// Colour before the clamp: sum_k b_k sh_k + 0.5, per channel.
fn raw_color<T: Real>(g: &Gaussians<T>, i: usize, degree: u32, basis: &[T; 16]) -> [T; 3] {
    let k_all = g.coeffs_per_channel();
    let base = i * k_all * 3;
    let mut c = [lit::<T>(0.5); 3];
    for k in 0..sh::sh_count(degree) {
        for ch in 0..3 {
            c[ch] = c[ch] + basis[k] * g.sh[base + k * 3 + ch];
        }
    }
    c
}

/// Projects Gaussian `i`; None when culled (behind the near plane, degenerate, or off-screen).
pub fn project<T: Real>(g: &Gaussians<T>, i: usize, cam: &Cam<T>, degree: u32) -> Option<Splat2d<T>> {
    let geo = geometry(g, i, cam)?;
    let [a, b, c] = geo.cov;
    let det = a * c - b * b;
    if !(det > T::zero()) {
        return None;
    }
    let z = geo.t[2];
    let mean = [cam.fx * geo.t[0] / z + cam.cx, cam.fy * geo.t[1] / z + cam.cy];
    let mid = lit::<T>(0.5) * (a + c);
    let lambda_max = mid + (mid * mid - det).max(lit(0.1)).sqrt();
    // Ceil in f64 is ceil in T: the integer above a T value is a T value.
    let r = ceil_f64((lit::<T>(3.0) * lambda_max.sqrt()).to_f64()?);
    let (w, h) = (cam.width as f64, cam.height as f64);
    let (mx, my) = (mean[0].to_f64()?, mean[1].to_f64()?);
    if !(mx + r > 0.0 && mx - r < w && my + r > 0.0 && my - r < h) {
        return None;
    }
    let opacity = sigmoid(g.opacity_logits[i]);
    let (n, _) = view_dir(g, i, cam);
    let mut bas = [T::zero(); 16];
    sh::basis(degree, n, &mut bas);
    let color = raw_color(g, i, degree, &bas).map(|v| v.max(T::zero()));
    // Ellipse where opacity * exp(power) >= ALPHA_MIN: 0.5 d^T conic d <= ln(255 opacity).
    let pixel_box = {
        let reach = (opacity.to_f64()? / consts::ALPHA_MIN).ln();
        if reach <= 0.0 {
            [0, -1, 0, -1]
        } else {
            let ex = (2.0 * reach * a.to_f64()?).sqrt() + 1.0;
            let ey = (2.0 * reach * c.to_f64()?).sqrt() + 1.0;
            [
                floor_f64(mx - ex - 0.5).max(-1.0) as i32,
                ceil_f64(mx + ex - 0.5).min(w) as i32,
                floor_f64(my - ey - 0.5).max(-1.0) as i32,
                ceil_f64(my + ey - 0.5).min(h) as i32,
            ]
        }
    };
    Some(Splat2d { mean, conic: [c / det, -b / det, a / det], depth: z, opacity, color, radius: r as u32, pixel_box })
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
    g: &Gaussians<T>,
    i: usize,
    cam: &Cam<T>,
    degree: u32,
    g2: &Grad2d<T>,
    color: [T; 3],
    sh_out: &mut [T],
) -> RawGrad<T> {
    let zero = T::zero();
    let geo = geometry(g, i, cam).expect("backward of a Gaussian that forward culled");
    let [x, y, z] = geo.t;
    let mut v_t = [zero; 3];

    // Colour: SH coefficients and the view direction.
    let (n, len) = view_dir(g, i, cam);
    let mut bas = [zero; 16];
    sh::basis(degree, n, &mut bas);
    // colour = max(raw, 0), so raw > 0 exactly where colour > 0 (a NaN raw gave 0).
    let v_raw = [0, 1, 2].map(|ch| if color[ch] > zero { g2.color[ch] } else { zero });
    let count = sh::sh_count(degree);
    for (k, &b) in bas.iter().enumerate().take(count) {
        for ch in 0..3 {
            sh_out[k * 3 + ch] = b * v_raw[ch];
        }
    }
    let mut v_mean = [zero; 3];
    if degree > 0 && len > zero {
        let mut dbas = [[zero; 3]; 16];
        sh::basis_grad(degree, n, &mut dbas);
        let base = i * g.coeffs_per_channel() * 3;
        let mut v_n = [zero; 3];
        for (k, db) in dbas.iter().enumerate().take(count).skip(1) {
            let s = (0..3).fold(zero, |acc, ch| acc + v_raw[ch] * g.sh[base + k * 3 + ch]);
            for a in 0..3 {
                v_n[a] = v_n[a] + s * db[a];
            }
        }
        let nd = n[0] * v_n[0] + n[1] * v_n[1] + n[2] * v_n[2];
        for a in 0..3 {
            v_mean[a] = (v_n[a] - n[a] * nd) / len;
        }
    }

    // Opacity through the sigmoid.
    let o = sigmoid(g.opacity_logits[i]);
    let opacity_logit = g2.opacity * o * (T::one() - o);

    // Mean2d.
    v_t[0] = v_t[0] + g2.mean[0] * cam.fx / z;
    v_t[1] = v_t[1] + g2.mean[1] * cam.fy / z;
    v_t[2] = v_t[2] - (g2.mean[0] * cam.fx * x + g2.mean[1] * cam.fy * y) / (z * z);

    // Conic -> cov2d: V_cov = -Q V_Q Q with V_Q the full symmetric gradient.
    let [a, b, c] = geo.cov;
    let det = a * c - b * b;
    let q = [[c / det, -b / det], [-b / det, a / det]];
    let half: T = lit(0.5);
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
    let two: T = lit(2.0);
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
    if !geo.clamped[0] {
        // d(-fx u / z) with u = x / z.
        v_t[0] = v_t[0] - v_j[0][2] * cam.fx / z2;
        v_t[2] = v_t[2] + v_j[0][2] * cam.fx * x / (z2 * z);
    }
    if !geo.clamped[1] {
        v_t[1] = v_t[1] - v_j[1][2] * cam.fy / z2;
        v_t[2] = v_t[2] + v_j[1][2] * cam.fy * y / (z2 * z);
    }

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
                out[r][s] = (0..3).fold(zero, |acc, k| acc + sym(r, k) * geo.m[k][s]);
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
    let dq = (0..4).fold(zero, |acc, k| acc + geo.qn[k] * v_qn[k]);
    let rotation = [0, 1, 2, 3].map(|k| (v_qn[k] - geo.qn[k] * dq) / geo.q_norm);

    RawGrad { mean: v_mean, log_scale, rotation, opacity_logit }
}
