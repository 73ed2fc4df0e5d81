//! Forward rasteriser against closed forms and the compositing rules.

use iceg_nodes::camera::Camera;
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, Rasterizer, RenderSettings, Rendered};
use iceg_nodes::splat::{Gaussians, SH_C0};

fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// SH DC value that gives colour `c` (degree 0).
fn dc(c: f64) -> f64 {
    (c - 0.5) / SH_C0
}

/// Isotropic, identity-rotation Gaussians of degree 0: (mean, scale, opacity, rgb).
fn scene(items: &[([f64; 3], f64, f64, [f64; 3])]) -> Gaussians<f64> {
    let mut g = Gaussians { sh_degree: 0, ..Default::default() };
    for &(m, s, o, c) in items {
        g.means.push(m);
        g.log_scales.push([s.ln(); 3]);
        g.rotations.push([1.0, 0.0, 0.0, 0.0]);
        g.opacity_logits.push(logit(o));
        g.sh.extend(c.map(dc));
    }
    g
}

fn render(g: &Gaussians<f64>, cam: &Camera, bg: [f64; 3]) -> Rendered<f64> {
    let s = RenderSettings { background: bg, active_sh_degree: None };
    CpuRasterizer.forward(g, cam, &s, None).0
}

/// Camera whose principal point is the centre of pixel (cx, cy).
fn centred_camera(w: u32, h: u32, f: f64) -> Camera {
    let mut c = camera(w, h, f);
    c.cx = (w / 2) as f64 + 0.5;
    c.cy = (h / 2) as f64 + 0.5;
    c
}

#[test]
fn isotropic_gaussian_matches_closed_form() {
    let cam = camera(48, 40, 50.0);
    let (z, s, o) = (4.0, 0.2, 0.3);
    let color = [0.9, 0.4, 0.1];
    let bg = [0.0, 0.2, 1.0];
    let img = render(&scene(&[([0.0, 0.0, z], s, o, color)]), &cam, bg);
    let var = (cam.fx * s / z).powi(2) + 0.3;
    let mut inside = 0;
    for y in 0..cam.height {
        for x in 0..cam.width {
            let (dx, dy) = (x as f64 + 0.5 - cam.cx, y as f64 + 0.5 - cam.cy);
            let expect = o * (-(dx * dx + dy * dy) / (2.0 * var)).exp();
            let i = (y * cam.width + x) as usize;
            let got = img.alpha[i];
            if expect > 1.0 / 255.0 + 1e-9 {
                inside += 1;
                assert!((got - expect).abs() < 1e-12, "alpha at ({x},{y}): {got} vs {expect}");
                for c in 0..3 {
                    let want = color[c] * expect + (1.0 - expect) * bg[c];
                    assert!((img.color[i * 3 + c] - want).abs() < 1e-12);
                }
                assert!((img.depth[i] - z * expect).abs() < 1e-12, "depth is the alpha-weighted z");
            } else if expect < 1.0 / 255.0 - 1e-9 {
                assert_eq!(got, 0.0, "alpha below 1/255 must be skipped at ({x},{y})");
                assert_eq!(&img.color[i * 3..i * 3 + 3], &bg[..], "empty pixel shows the background");
            }
        }
    }
    assert!(inside > 100, "the Gaussian covered only {inside} pixels");
}

#[test]
fn nearer_gaussian_dominates_and_swapping_depths_swaps_colours() {
    let cam = centred_camera(32, 32, 40.0);
    let red = [1.0, 0.0, 0.0];
    let blue = [0.0, 0.0, 1.0];
    let centre = (16 * 32 + 16) * 3;
    let front_red =
        render(&scene(&[([0.0, 0.0, 2.0], 0.3, 0.9, red), ([0.0, 0.0, 3.0], 0.45, 0.9, blue)]), &cam, [0.0; 3]);
    let front_blue =
        render(&scene(&[([0.0, 0.0, 3.0], 0.45, 0.9, red), ([0.0, 0.0, 2.0], 0.3, 0.9, blue)]), &cam, [0.0; 3]);
    let px = |img: &Rendered<f64>| [img.color[centre], img.color[centre + 1], img.color[centre + 2]];
    let [r, _, b] = px(&front_red);
    assert!((r - 0.9).abs() < 1e-12 && (b - 0.09).abs() < 1e-12, "red in front: {:?}", px(&front_red));
    let [r, _, b] = px(&front_blue);
    assert!((b - 0.9).abs() < 1e-12 && (r - 0.09).abs() < 1e-12, "blue in front: {:?}", px(&front_blue));
}

#[test]
fn transmittance_stop_drops_the_gaussian_that_would_cross_it() {
    let cam = centred_camera(16, 16, 20.0);
    let o = 0.95;
    // T after each: 0.05, 0.0025, 1.25e-4, then 6.25e-6 < 1e-4: the fourth is not added.
    let colours = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]];
    let items: Vec<_> = colours.iter().enumerate().map(|(k, &c)| ([0.0, 0.0, 2.0 + k as f64], 0.3, o, c)).collect();
    let bg = [0.5, 0.5, 0.5];
    let img = render(&scene(&items), &cam, bg);
    let i = 8 * 16 + 8;
    let t = [1.0, 0.05, 0.0025, 1.25e-4];
    for c in 0..3 {
        let want: f64 = (0..3).map(|k| colours[k][c] * o * t[k]).sum::<f64>() + t[3] * bg[c];
        assert!((img.color[i * 3 + c] - want).abs() < 1e-12, "channel {c}: {} vs {want}", img.color[i * 3 + c]);
    }
    assert!((img.alpha[i] - (1.0 - 1.25e-4)).abs() < 1e-12);
}

#[test]
fn alpha_is_capped_at_0_99() {
    let cam = centred_camera(16, 16, 20.0);
    let img = render(&scene(&[([0.0, 0.0, 2.0], 0.3, 0.9999, [1.0; 3])]), &cam, [0.0; 3]);
    assert!((img.alpha[8 * 16 + 8] - 0.99).abs() < 1e-12, "alpha {}", img.alpha[8 * 16 + 8]);
}

#[test]
fn behind_the_camera_and_empty_scenes_render_background() {
    let cam = camera(20, 10, 20.0);
    let bg = [0.25, 0.5, 0.75];
    for g in [scene(&[([0.0, 0.0, -2.0], 0.5, 0.9, [1.0; 3]), ([0.0, 0.0, 0.005], 0.5, 0.9, [1.0; 3])]), scene(&[])] {
        let img = render(&g, &cam, bg);
        assert!(img.alpha.iter().all(|&a| a == 0.0));
        assert!(img.color.chunks(3).all(|p| p == bg));
    }
}

#[test]
fn features_composite_with_the_colour_weights() {
    let cam = camera(40, 30, 40.0);
    let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 60, 6.0, 1), 5);
    // Feature 0 = 1 for every Gaussian renders alpha; feature 1 = depth renders the depth map.
    let feats: Vec<f64> = g.means.iter().flat_map(|m| [1.0, m[2]]).collect();
    let s = RenderSettings { background: [1.0, 1.0, 1.0], active_sh_degree: None };
    let (img, _) = CpuRasterizer.forward(&g, &cam, &s, Some((&feats, 2)));
    let f = img.features.as_ref().unwrap();
    assert_eq!(img.feature_channels, 2);
    assert!(img.alpha.iter().any(|&a| a > 0.5));
    for p in 0..img.alpha.len() {
        assert!((f[p * 2] - img.alpha[p]).abs() < 1e-12);
        assert!((f[p * 2 + 1] - img.depth[p]).abs() < 1e-12);
    }
}

#[test]
fn forward_is_deterministic_across_thread_counts() {
    let cam = camera(96, 64, 80.0);
    let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 2000, 10.0, 3), 7).map(|v| v as f32);
    let s = RenderSettings::default();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| CpuRasterizer.forward(&g, &cam, &s, None).0)
    };
    let (a, b) = (run(1), run(3));
    assert_eq!(a.color, b.color);
    assert_eq!(a.alpha, b.alpha);
    assert!(a.alpha.iter().filter(|&&v| v > 0.0).count() > a.alpha.len() / 2, "scene should cover the image");
}
