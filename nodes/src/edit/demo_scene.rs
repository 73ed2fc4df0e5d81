//! The demo's built-in scene, made in well under a second with no downloads: a floor, a table
//! (top and four legs), a box and a ball on the table, each a set of flat Gaussians on its
//! surfaces with baked Lambert shading and a procedural texture (floor tiles, wood grain, faint
//! bands), so telling the parts apart takes more than thresholding one colour. Ground truth is
//! each Gaussian's part.
//!
//! The style image is a painting of a *different* object with the same kind of parts in the
//! same arrangement (a bigger ball, a smaller box turned further, a wider, thicker table top), seen from a camera
//! between the dataset's, each part in a clearly different saturated hue with mild texture.
//! The scene itself is nearly grey, so the edit is plain to see. Parts correspond by place and
//! size within the silhouette and by shape, which weight-free features can find.

use crate::raster::backend::AnyRasterizer;
use anyhow::{Result, ensure};
use rand::{RngCore, SeedableRng};

use crate::artifact::{GaussianLabels, Image, LabelMap, NO_LABEL, View};
use crate::camera::Camera;
use crate::camera::orbit::{OrbitSpec, orbit_cameras};
use crate::edit::part_render::render_parts;
use crate::imaging::hsv::hsv_to_rgb;
use crate::kinds::render_views::render_view_rgba;
use crate::raster::RenderSettings;
use crate::splat::{Gaussians, SH_C0};
use glam::DVec3;

/// Part ids of the ground truth (and of the style image's truth), largest first as seen.
pub const FLOOR: u32 = 0;
pub const TABLE: u32 = 1;
pub const BOX: u32 = 2;
pub const BALL: u32 = 3;
pub const PART_NAMES: [&str; 4] = ["floor", "table", "box", "ball"];

/// Hue (degrees), saturation and value of each part in the style image.
pub const STYLE_HSV: [[f32; 3]; 4] = [[130.0, 0.55, 0.68], [8.0, 0.78, 0.80], [215.0, 0.70, 0.85], [48.0, 0.85, 0.95]];

/// World up of the scene (z up, floor at z = 0) and the point the cameras look at.
pub const UP: [f64; 3] = [0.0, 0.0, 1.0];
pub const LOOK_AT: [f64; 3] = [0.0, 0.0, 0.45];

#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Number of dataset cameras (a spiral band of elevations, golden-angle azimuths).
    pub views: usize,
    pub width: u32,
    pub height: u32,
    pub style_width: u32,
    pub style_height: u32,
    /// Seed of the Gaussians' placement jitter and texture noise.
    pub seed: u64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions { views: 32, width: 160, height: 120, style_width: 192, style_height: 144, seed: 0 }
    }
}

pub struct DemoScene {
    pub splat: Gaussians,
    pub truth: GaussianLabels,
    /// Dataset cameras, each with its RGBA render as image.
    pub views: Vec<View>,
    /// RGBA: the painting, transparent (white) around it.
    pub style: Image,
    /// The style image's true parts (same ids as `truth`), named "style".
    pub style_truth: LabelMap,
}

/// The geometry that differs between the scene and the style's object.
struct Layout {
    table_half: [f64; 3],
    box_half: f64,
    box_turn_deg: f64,
    ball_radius: f64,
}

const SCENE: Layout = Layout { table_half: [0.62, 0.40, 0.03], box_half: 0.17, box_turn_deg: 25.0, ball_radius: 0.13 };
const STYLE_OBJECT: Layout =
    Layout { table_half: [0.70, 0.42, 0.04], box_half: 0.16, box_turn_deg: 35.0, ball_radius: 0.15 };

const TABLE_HEIGHT: f64 = 0.72;
const FLOOR_HALF: f64 = 1.0;
const CAMERA_DISTANCE: f64 = 3.4;
const FOV_DEG: f64 = 45.0;
const ELEVATIONS_DEG: (f64, f64) = (18.0, 55.0);
const LIGHT: [f64; 3] = [0.5, -0.4, 1.0];

pub fn build(opts: &DemoOptions) -> Result<DemoScene> {
    ensure!(opts.views >= 1, "the demo scene needs at least one camera");
    ensure!(opts.width >= 8 && opts.height >= 8, "demo image size {}x{} is below 8x8", opts.width, opts.height);
    ensure!(opts.style_width >= 8 && opts.style_height >= 8, "style image size is below 8x8");
    let (splat, labels) = gaussians(&SCENE, opts.seed);
    let truth = GaussianLabels { count: PART_NAMES.len() as u32, labels };
    let cameras = orbit_cameras(&OrbitSpec {
        center: LOOK_AT,
        up: UP,
        distance: CAMERA_DISTANCE,
        count: opts.views,
        elevation_deg: ELEVATIONS_DEG.0,
        elevation_max_deg: Some(ELEVATIONS_DEG.1),
        start_azimuth_deg: 0.0,
        width: opts.width,
        height: opts.height,
        fov_x: FOV_DEG.to_radians(),
    })?;
    let settings = RenderSettings::default();
    let views = cameras
        .into_iter()
        .enumerate()
        .map(|(i, camera)| {
            let mut v = View { name: format!("view_{i:03}"), camera, image: None, mask: None };
            v.image = Some(render_view_rgba(&AnyRasterizer::CPU, &splat, &v, &settings)?);
            Ok(v)
        })
        .collect::<Result<Vec<_>>>()?;
    let (style, style_truth) = style_image(opts)?;
    Ok(DemoScene { splat, truth, views, style, style_truth })
}

/// The camera the style painting is seen from: between the dataset's, at a typical elevation.
pub fn style_camera(width: u32, height: u32) -> Result<Camera> {
    let cams = orbit_cameras(&OrbitSpec {
        center: LOOK_AT,
        up: UP,
        distance: CAMERA_DISTANCE,
        count: 1,
        elevation_deg: 32.0,
        elevation_max_deg: None,
        start_azimuth_deg: -62.0,
        width,
        height,
        fov_x: FOV_DEG.to_radians(),
    })?;
    Ok(cams.into_iter().next().expect("one camera"))
}

fn style_image(opts: &DemoOptions) -> Result<(Image, LabelMap)> {
    let (g, labels) = gaussians(&STYLE_OBJECT, opts.seed ^ 0x5eed);
    let camera = style_camera(opts.style_width, opts.style_height)?;
    let parts = render_parts(&g, &labels, PART_NAMES.len() as u32, &camera).label_map("style", 0.5);
    // The object's own shading, relative to each part's mean, modulates the painted value a little.
    let view = View { name: "style".into(), camera, image: None, mask: None };
    let shaded = render_view_rgba(&AnyRasterizer::CPU, &g, &view, &RenderSettings::default())?;
    let lum: Vec<f32> = shaded.data.chunks_exact(4).map(|p| 0.3 * p[0] + 0.59 * p[1] + 0.11 * p[2]).collect();
    let mut mean = [(0.0f64, 0usize); 4];
    for (&l, &p) in lum.iter().zip(&parts.data) {
        if p != NO_LABEL {
            mean[p as usize].0 += l as f64;
            mean[p as usize].1 += 1;
        }
    }
    let mean = mean.map(|(s, n)| if n > 0 { (s / n as f64) as f32 } else { 1.0 });
    let (w, h) = (opts.style_width as usize, opts.style_height as usize);
    let mut img = Image::new(opts.style_width, opts.style_height, 4);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let px = &mut img.data[i * 4..i * 4 + 4];
            let p = parts.data[i];
            if p == NO_LABEL {
                px.copy_from_slice(&[1.0, 1.0, 1.0, 0.0]);
                continue;
            }
            let [hue, sat, val] = STYLE_HSV[p as usize];
            let (fx, fy) = (x as f32, y as f32);
            let hue = hue + 3.0 * (fx * 0.21 + fy * 0.13).sin();
            let brush = 1.0 + 0.06 * (fx * 0.9).sin() * (fy * 0.7).cos() + 0.03 * noise(opts.seed, i as u64);
            let shade = (lum[i] / mean[p as usize]).clamp(0.75, 1.2);
            let v = (val * brush * (0.6 + 0.4 * shade)).clamp(0.0, 1.0);
            let rgb = hsv_to_rgb([(hue / 360.0).rem_euclid(1.0), sat, v]);
            px.copy_from_slice(&[rgb[0], rgb[1], rgb[2], 1.0]);
        }
    }
    Ok((img, parts))
}

/// Deterministic noise in [-1, 1] for an index.
fn noise(seed: u64, i: u64) -> f32 {
    let h = blake3::hash(&[seed.to_le_bytes(), i.to_le_bytes()].concat());
    let v = u32::from_le_bytes(h.as_bytes()[..4].try_into().expect("4 bytes"));
    v as f32 / u32::MAX as f32 * 2.0 - 1.0
}

fn gaussians(layout: &Layout, seed: u64) -> (Gaussians, Vec<u32>) {
    let mut b = Builder::new(seed);
    let floor = |p: [f64; 3]| {
        let tile = ((p[0] / 0.3).floor() + (p[1] / 0.3).floor()) as i64;
        let k = if tile.rem_euclid(2) == 0 { 1.06 } else { 0.92 };
        [0.74, 0.72, 0.68].map(|c| c * k)
    };
    b.rect([0.0, 0.0, 0.0], [FLOOR_HALF, 0.0, 0.0], [0.0, FLOOR_HALF, 0.0], 0.05, FLOOR, &floor);
    let wood = |p: [f64; 3]| {
        let grain = 1.0 + 0.09 * (p[0] * 45.0 + 3.0 * (p[1] * 7.0).sin()).sin();
        [0.40, 0.33, 0.27].map(|c| c * grain as f32)
    };
    let th = layout.table_half;
    b.cuboid([0.0, 0.0, TABLE_HEIGHT - th[2]], th, 0.0, 0.03, TABLE, &wood);
    let leg_half = [0.03, 0.03, 0.5 * (TABLE_HEIGHT - 2.0 * th[2])];
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let c = [sx * (th[0] - 0.06), sy * (th[1] - 0.06), leg_half[2]];
        b.cuboid(c, leg_half, 0.0, 0.025, TABLE, &wood);
    }
    let slate = |p: [f64; 3]| {
        let k = 1.0 + 0.04 * ((p[0] + p[1]) * 60.0).sin();
        [0.50, 0.54, 0.60].map(|c| c * k as f32)
    };
    let bh = layout.box_half;
    b.cuboid([0.28, 0.06, TABLE_HEIGHT + bh], [bh; 3], layout.box_turn_deg.to_radians(), 0.025, BOX, &slate);
    let cream = |p: [f64; 3]| {
        let k = 1.0 + 0.05 * (p[2] * 60.0).sin();
        [0.90, 0.88, 0.82].map(|c| c * k as f32)
    };
    let r = layout.ball_radius;
    b.sphere([-0.30, -0.08, TABLE_HEIGHT + r], r, 0.025, BALL, &cream);
    (b.g, b.labels)
}

/// Accumulates flat, surface-aligned Gaussians.
struct Builder {
    g: Gaussians,
    labels: Vec<u32>,
    rng: rand_pcg::Pcg64,
    light: [f64; 3],
}

impl Builder {
    fn new(seed: u64) -> Self {
        let light = normalize(LIGHT).expect("non-zero light");
        Builder { g: Gaussians::default(), labels: Vec::new(), rng: rand_pcg::Pcg64::seed_from_u64(seed), light }
    }

    /// Uniform in [-1, 1].
    fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    fn push(&mut self, pos: [f64; 3], normal: [f64; 3], spacing: f64, part: u32, albedo: [f32; 3]) {
        let lambert = dot(normal, self.light).max(0.0);
        let shade = (0.62 + 0.38 * lambert) * (1.0 + 0.04 * self.uniform());
        let sigma = spacing * 0.7;
        let g = &mut self.g;
        g.means.push(pos.map(|v| v as f32));
        g.log_scales.push([sigma.ln() as f32, sigma.ln() as f32, (sigma * 0.12).ln() as f32]);
        g.rotations.push(quat_z_to(normal));
        g.opacity_logits.push(3.0);
        g.sh.extend(albedo.map(|c| ((c as f64 * shade - 0.5) / SH_C0) as f32));
        self.labels.push(part);
    }

    /// A jittered grid over the rectangle centre +- u +- v (u, v half-extent vectors), facing
    /// u x v.
    fn rect(
        &mut self,
        centre: [f64; 3],
        u: [f64; 3],
        v: [f64; 3],
        spacing: f64,
        part: u32,
        albedo: &dyn Fn([f64; 3]) -> [f32; 3],
    ) {
        let normal = normalize(cross(u, v)).expect("a rectangle with area");
        let cells = |a: [f64; 3]| ((2.0 * dot(a, a).sqrt() / spacing).ceil() as usize).max(1);
        let (nu, nv) = (cells(u), cells(v));
        for j in 0..nv {
            for i in 0..nu {
                let s = ((i as f64 + 0.5 + 0.25 * self.uniform()) / nu as f64) * 2.0 - 1.0;
                let t = ((j as f64 + 0.5 + 0.25 * self.uniform()) / nv as f64) * 2.0 - 1.0;
                let pos = add(centre, add(scale(u, s), scale(v, t)));
                self.push(pos, normal, spacing, part, albedo(pos));
            }
        }
    }

    /// The six faces of a box with half extents `half`, turned by `turn` radians about z.
    fn cuboid(
        &mut self,
        centre: [f64; 3],
        half: [f64; 3],
        turn: f64,
        spacing: f64,
        part: u32,
        albedo: &dyn Fn([f64; 3]) -> [f32; 3],
    ) {
        let (c, s) = (turn.cos(), turn.sin());
        let axes = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
        for k in 0..3 {
            let (a, b) = ((k + 1) % 3, (k + 2) % 3);
            for sign in [1.0, -1.0] {
                let face = add(centre, scale(axes[k], sign * half[k]));
                // (a, b) in cyclic order faces +axis k; swapped faces -axis k.
                let (u, v) = if sign > 0.0 {
                    (scale(axes[a], half[a]), scale(axes[b], half[b]))
                } else {
                    (scale(axes[b], half[b]), scale(axes[a], half[a]))
                };
                self.rect(face, u, v, spacing, part, albedo);
            }
        }
    }

    /// A Fibonacci lattice over a sphere.
    fn sphere(&mut self, centre: [f64; 3], r: f64, spacing: f64, part: u32, albedo: &dyn Fn([f64; 3]) -> [f32; 3]) {
        let n = ((4.0 * std::f64::consts::PI * r * r) / (spacing * spacing)).ceil() as usize;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let ring = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            let normal = [ring * phi.cos(), ring * phi.sin(), z];
            let pos = add(centre, scale(normal, r));
            self.push(pos, normal, spacing, part, albedo(pos));
        }
    }
}

/// The rotation (wxyz) taking local +z to `n` (unit).
fn quat_z_to(n: [f64; 3]) -> [f32; 4] {
    let w = 1.0 + n[2];
    if w < 1e-9 {
        return [0.0, 1.0, 0.0, 0.0];
    }
    // Half-way quaternion: (1 + z.n, z x n), normalised.
    let q = [w, -n[1], n[0], 0.0];
    let len = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| (v / len) as f32)
}

// The scene is built from [f64; 3] points (the Gaussians' layout); these lend them glam's maths.
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    (DVec3::from_array(a) + DVec3::from_array(b)).to_array()
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    (DVec3::from_array(a) * s).to_array()
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    DVec3::from_array(a).dot(DVec3::from_array(b))
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    DVec3::from_array(a).cross(DVec3::from_array(b)).to_array()
}
fn normalize(a: [f64; 3]) -> Option<[f64; 3]> {
    crate::geometry::unit(DVec3::from_array(a)).map(|u| u.to_array())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> DemoOptions {
        DemoOptions { views: 6, width: 48, height: 36, style_width: 48, style_height: 36, seed: 0 }
    }

    #[test]
    fn is_deterministic_and_labels_every_gaussian() {
        let a = build(&small()).unwrap();
        let b = build(&small()).unwrap();
        assert_eq!(a.splat, b.splat);
        assert_eq!(a.truth, b.truth);
        assert_eq!(a.views, b.views);
        assert_eq!(a.style, b.style);
        assert_eq!(a.truth.labels.len(), a.splat.len());
        crate::splat::validate(&a.splat).unwrap();
        for part in 0..4 {
            assert!(a.truth.labels.iter().filter(|&&l| l == part).count() > 200, "part {part} has Gaussians");
        }
        let c = build(&DemoOptions { seed: 1, ..small() }).unwrap();
        assert_ne!(a.splat.means, c.splat.means);
    }

    #[test]
    fn every_part_shows_in_the_renders_with_its_own_look() {
        let s = build(&DemoOptions { views: 8, ..small() }).unwrap();
        // Mean luminance per true part over all views: the parts differ (the ball is brightest,
        // the table darkest), so the truth lines up with what the images show.
        let mut lum = [(0.0f64, 0usize); 4];
        for v in &s.views {
            let parts = render_parts(&s.splat, &s.truth.labels, 4, &v.camera).dominant(0.9);
            let img = v.image.as_ref().unwrap();
            assert_eq!(img.channels, 4);
            for (i, &p) in parts.iter().enumerate() {
                if p != NO_LABEL {
                    let px = &img.data[i * 4..i * 4 + 3];
                    lum[p as usize].0 += (0.3 * px[0] + 0.59 * px[1] + 0.11 * px[2]) as f64;
                    lum[p as usize].1 += 1;
                }
            }
        }
        assert!(lum.iter().all(|&(_, n)| n > 30), "{lum:?}");
        let m = lum.map(|(s, n)| s / n as f64);
        assert!(m[BALL as usize] > m[FLOOR as usize] && m[FLOOR as usize] > m[BOX as usize]);
        assert!(m[BOX as usize] > m[TABLE as usize] + 0.05, "{m:?}");
    }

    #[test]
    fn style_image_paints_each_true_part_in_its_hue() {
        let s = build(&small()).unwrap();
        assert_eq!(s.style_truth.name, "style");
        assert_eq!((s.style_truth.width, s.style_truth.height), (s.style.width, s.style.height));
        for part in 0..4u32 {
            let px: Vec<[f32; 3]> = (0..s.style.pixel_count())
                .filter(|&i| s.style_truth.data[i] == part)
                .map(|i| [0, 1, 2].map(|c| s.style.data[i * 4 + c]))
                .collect();
            assert!(px.len() > 10, "style part {part} is visible");
            let (hue, sat) = crate::imaging::hsv::mean_hue_saturation(px.iter().map(|p| (*p, 1.0))).unwrap();
            let d = crate::edit::metrics::hue_distance_deg(hue * 360.0, STYLE_HSV[part as usize][0]);
            assert!(d < 5.0 && sat > 0.4, "part {part}: hue {} sat {sat}", hue * 360.0);
        }
        let transparent =
            s.style.data.chunks(4).zip(&s.style_truth.data).all(|(p, &l)| (p[3] == 0.0) == (l == NO_LABEL));
        assert!(transparent);
    }

    #[test]
    fn quaternion_maps_z_to_the_normal() {
        for n in [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8], [0.0, -1.0, 0.0]] {
            let q = quat_z_to(n).map(|v| v as f64);
            let r = crate::camera::quat_to_rotation(q).unwrap();
            let z = [r[0][2], r[1][2], r[2][2]];
            for k in 0..3 {
                assert!((z[k] - n[k]).abs() < 1e-6, "{n:?} -> {z:?}");
            }
        }
    }
}
