//! View-consistent texture placement. Each textured part's pixels are lifted to 3D with the
//! splat's rendered depth and take texture coordinates from a triplanar projection in the
//! part's own principal frame, so a canvas point lands on the same surface point in every
//! view. The per-view placement (canvas origin at each view's part box corner) disagrees
//! between views, and a fine-tune on disagreeing targets averages the pattern away.

use anyhow::{Result, ensure};
use glam::DVec3;

use crate::artifact::{LabelMap, NO_LABEL};
use crate::camera::Camera;
use crate::edit::recolor::tent_blur;
use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use crate::splat::Gaussians;

/// Below this rendered opacity a pixel has no surface point.
const MIN_ALPHA: f32 = 0.5;
/// Normals come from points this many pixels apart (3DGS depth is noisy pixel to pixel).
const NORMAL_STEP: usize = 2;
/// Triplanar sharpness: weight of a projection is |n . axis|^this, so faces take one
/// projection and only edges blend.
const SHARPNESS: i32 = 6;
/// Pixels over which projection weights are smoothed inside a part.
const WEIGHT_RADIUS: usize = 2;
/// Fraction of a part's points ignored at each end of an axis when sizing its frame.
const TRIM: f64 = 0.01;

/// World points of a view's pixels (None where the splat does not cover the pixel).
pub fn surface_points(splat: &Gaussians, camera: &Camera) -> Vec<Option<DVec3>> {
    let rs = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    let (out, _) = CpuRasterizer.forward(splat, camera, &rs, None);
    let c2w = camera.cam_to_world();
    let w = camera.width as usize;
    out.alpha
        .iter()
        .zip(&out.depth)
        .enumerate()
        .map(|(i, (&a, &d))| {
            if a < MIN_ALPHA {
                return None;
            }
            let z = (d / a) as f64;
            let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let p = [(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z];
            Some(DVec3::from(std::array::from_fn(|r| {
                c2w[r][0] * p[0] + c2w[r][1] * p[1] + c2w[r][2] * p[2] + c2w[r][3]
            })))
        })
        .collect()
}

/// A part's principal frame: axes by decreasing spread, and the texel size in world units.
#[derive(Clone, Debug)]
pub struct PartFrame {
    pub origin: DVec3,
    pub axes: [DVec3; 3],
    /// World units per canvas pixel.
    pub texel: f64,
    /// Canvas pixels the part spans along each axis.
    pub span: [f64; 3],
}

impl PartFrame {
    /// The frame of `points` (a part's surface points pooled over views). `texel`: world
    /// units per canvas pixel.
    pub fn fit(points: &[DVec3], texel: f64) -> Result<PartFrame> {
        ensure!(points.len() >= 3, "a part needs at least 3 surface points for its frame, has {}", points.len());
        ensure!(texel.is_finite() && texel > 0.0, "texel size {texel} must be positive");
        let n = points.len() as f64;
        let mean = points.iter().copied().sum::<DVec3>() / n;
        let mut cov = [[0.0f64; 3]; 3];
        for p in points {
            let d = (*p - mean).to_array();
            for r in 0..3 {
                for c in 0..3 {
                    cov[r][c] += d[r] * d[c] / n;
                }
            }
        }
        let axes = principal_axes(cov);
        let mut lo = [0.0; 3];
        let mut span = [0.0; 3];
        for (k, a) in axes.iter().enumerate() {
            let mut q: Vec<f64> = points.iter().map(|p| (*p - mean).dot(*a)).collect();
            q.sort_by(f64::total_cmp);
            let at = |f: f64| q[((q.len() - 1) as f64 * f).round() as usize];
            lo[k] = at(TRIM);
            span[k] = (at(1.0 - TRIM) - lo[k]) / texel;
        }
        let origin = mean + axes[0] * lo[0] + axes[1] * lo[1] + axes[2] * lo[2];
        Ok(PartFrame { origin, axes, texel, span })
    }

    /// Side of the square canvas that covers every projection plane of the part.
    pub fn canvas_side(&self) -> usize {
        self.span.iter().copied().fold(0.0, f64::max).ceil() as usize + 2
    }

    /// Canvas coordinates of `p` on the plane seen along axis `k`.
    fn uv(&self, p: DVec3, k: usize) -> [f32; 2] {
        let q = p - self.origin;
        let (a, b) = ((k + 1) % 3, (k + 2) % 3);
        [(q.dot(self.axes[a]) / self.texel) as f32, (q.dot(self.axes[b]) / self.texel) as f32]
    }
}

/// Eigenvectors of a symmetric 3x3 matrix by decreasing eigenvalue, each signed so its
/// largest component is positive (the same frame for the same points). Cyclic Jacobi:
/// glam has no eigen solver and one 3x3 does not justify a linear-algebra crate.
fn principal_axes(mut m: [[f64; 3]; 3]) -> [DVec3; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..32 {
        let off = m[0][1].abs() + m[0][2].abs() + m[1][2].abs();
        if off < 1e-300 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if m[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for row in &mut m {
                let (mkp, mkq) = (row[p], row[q]);
                row[p] = c * mkp - s * mkq;
                row[q] = s * mkp + c * mkq;
            }
            let (rp, rq) = (m[p], m[q]);
            for k in 0..3 {
                m[p][k] = c * rp[k] - s * rq[k];
                m[q][k] = s * rp[k] + c * rq[k];
            }
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| m[b][b].total_cmp(&m[a][a]).then(a.cmp(&b)));
    order.map(|k| {
        let axis = DVec3::new(v[0][k], v[1][k], v[2][k]).normalize();
        let big = axis.to_array().into_iter().fold(0.0f64, |b, x| if x.abs() > b.abs() { x } else { b });
        if big < 0.0 { -axis } else { axis }
    })
}

/// Up to three canvas samples for one pixel: coordinates and weights (all zero: no surface point).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Taps {
    pub uv: [[f32; 2]; 3],
    pub weight: [f32; 3],
}

/// Per pixel of a view, its triplanar taps in the frame of its part (`frame_of(label)`;
/// None: the label is not textured and gets no taps).
pub fn view_taps<'f>(
    points: &[Option<DVec3>],
    labels: &LabelMap,
    frame_of: impl Fn(u32) -> Option<&'f PartFrame>,
) -> Vec<Taps> {
    let (w, h) = (labels.width as usize, labels.height as usize);
    let label_at = |x: usize, y: usize| labels.data[y * w + x];
    let point_in = |x: isize, y: isize, l: u32| -> Option<DVec3> {
        if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
            return None;
        }
        let (x, y) = (x as usize, y as usize);
        if label_at(x, y) != l { None } else { points[y * w + x] }
    };
    // Raw projection weights |n . axis|^SHARPNESS plus a validity channel, blurred in the part.
    let mut field = vec![0f32; w * h * 4];
    for y in 0..h {
        for x in 0..w {
            let l = label_at(x, y);
            let Some(frame) = (l != NO_LABEL).then(|| frame_of(l)).flatten() else { continue };
            let Some(p) = points[y * w + x] else { continue };
            let s = NORMAL_STEP as isize;
            let (xi, yi) = (x as isize, y as isize);
            let diff = |a: Option<DVec3>, b: Option<DVec3>| match (a, b) {
                (Some(a), Some(b)) => Some(a - b),
                (Some(a), None) => Some(a - p),
                (None, Some(b)) => Some(p - b),
                (None, None) => None,
            };
            let tx = diff(point_in(xi + s, yi, l), point_in(xi - s, yi, l));
            let ty = diff(point_in(xi, yi + s, l), point_in(xi, yi - s, l));
            let normal = tx.zip(ty).and_then(|(a, b)| a.cross(b).try_normalize());
            let i = (y * w + x) * 4;
            match normal {
                Some(n) => {
                    for k in 0..3 {
                        field[i + k] = n.dot(frame.axes[k]).abs().powi(SHARPNESS) as f32;
                    }
                }
                None => field[i..i + 3].fill(1.0 / 3.0),
            }
            field[i + 3] = 1.0;
        }
    }
    let field = tent_blur(&field, w, h, 4, WEIGHT_RADIUS);
    (0..w * h)
        .map(|i| {
            let l = labels.data[i];
            let frame = (l != NO_LABEL).then(|| frame_of(l)).flatten();
            let (Some(frame), Some(p)) = (frame, points[i]) else { return Taps::default() };
            let f = &field[i * 4..i * 4 + 4];
            let sum = f[0] + f[1] + f[2];
            let weight = if sum > 1e-12 { [f[0] / sum, f[1] / sum, f[2] / sum] } else { [1.0 / 3.0; 3] };
            Taps { uv: std::array::from_fn(|k| frame.uv(p, k)), weight }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn principal_axes_of_a_stretched_cloud_follow_its_spread() {
        // Spread 9 along (1,1,0)/sqrt2, 4 along z, 1 along (1,-1,0)/sqrt2.
        let a = DVec3::new(1.0, 1.0, 0.0).normalize();
        let b = DVec3::Z;
        let c = DVec3::new(1.0, -1.0, 0.0).normalize();
        let mut pts = Vec::new();
        for i in -3i32..=3 {
            for j in -3i32..=3 {
                for k in -3i32..=3 {
                    pts.push(a * (3.0 * i as f64) + b * (2.0 * j as f64) + c * k as f64 + DVec3::splat(5.0));
                }
            }
        }
        let f = PartFrame::fit(&pts, 0.5).unwrap();
        for (got, want) in f.axes.iter().zip([a, b, c]) {
            assert!(got.dot(want).abs() > 1.0 - 1e-9, "axis {got} should be +-{want}");
            assert!(got.to_array().into_iter().fold(0.0f64, |m, x| if x.abs() > m.abs() { x } else { m }) > 0.0);
        }
        // The spans are the trimmed extents over the texel: 18 / 0.5, 12 / 0.5, 6 / 0.5.
        assert!((f.span[0] - 36.0).abs() < 1e-6 && (f.span[1] - 24.0).abs() < 1e-6 && (f.span[2] - 12.0).abs() < 1e-6);
        assert_eq!(f.canvas_side(), 38);
    }

    #[test]
    fn a_surface_point_gets_the_same_canvas_coordinates_whatever_the_view() {
        // A flat square facing +z: two views of it see the same world points at different
        // pixels; the taps at those pixels must agree.
        let pts: Vec<DVec3> =
            (0..100).map(|i| DVec3::new((i % 10) as f64 * 0.1, (i / 10) as f64 * 0.05, 1.0)).collect();
        let frame = PartFrame::fit(&pts, 0.01).unwrap();
        let (w, h) = (12usize, 12usize);
        let mut map = LabelMap::new("v", w as u32, h as u32, 1);
        map.data.fill(0);
        let grid = |shift: f64| -> Vec<Option<DVec3>> {
            (0..w * h).map(|i| Some(DVec3::new((i % w) as f64 * 0.05 + shift, (i / w) as f64 * 0.05, 1.0))).collect()
        };
        let a = view_taps(&grid(0.0), &map, |_| Some(&frame));
        let b = view_taps(&grid(0.1), &map, |_| Some(&frame));
        // World x of pixel (x, y) in b is that of pixel (x + 2, y) in a.
        let (ia, ib) = (5 * w + 6, 5 * w + 4);
        for k in 0..3 {
            for c in 0..2 {
                assert!((a[ia].uv[k][c] - b[ib].uv[k][c]).abs() < 1e-3, "tap {k}: {:?} vs {:?}", a[ia], b[ib]);
            }
        }
        // The plane faces the frame's thinnest axis: that projection carries the weight.
        let thin = (0..3).max_by(|&i, &j| a[ia].weight[i].total_cmp(&a[ia].weight[j])).unwrap();
        assert!(frame.axes[thin].z.abs() > 0.99, "flat part's face projection should be along z");
        assert!(a[ia].weight[thin] > 0.99);
    }

    #[test]
    fn unlabelled_or_uncovered_pixels_get_no_taps() {
        let pts: Vec<DVec3> = (0..9).map(|i| DVec3::new((i % 3) as f64, (i / 3) as f64, (i % 2) as f64)).collect();
        let frame = PartFrame::fit(&pts, 0.1).unwrap();
        let mut map = LabelMap::new("v", 3, 1, 2);
        map.data.copy_from_slice(&[0, 1, NO_LABEL]);
        let points = vec![None, Some(DVec3::ONE), Some(DVec3::ONE)];
        let taps = view_taps(&points, &map, |l| (l == 1).then_some(&frame));
        assert_eq!(taps[0], Taps::default(), "no surface point");
        assert_ne!(taps[1].weight, [0.0; 3]);
        assert_eq!(taps[2], Taps::default(), "unlabelled");
        assert!(PartFrame::fit(&pts[..2], 0.1).is_err());
        assert!(PartFrame::fit(&pts, 0.0).is_err());
    }
}
