//! Parity of the GPU forward with the CPU specification (`CpuRasterizer::forward`, f32):
//! images, projected splats, tile lists, `last` and `final_trans`, on random scenes.
//!
//! Tolerances and why. The kernels repeat the CPU's f32 operations in the same order; what
//! differs is the device's exp/log/sqrt in projection (and any multiply-add its compiler
//! fuses), so splats agree to about 1e-6 relative, not to the bit.
//! - Visibility: exact. Radius and pixel box: exact, except by one where the CPU's value
//!   before ceil/floor lies within 1e-3 of an integer (a rounding edge; counted in the report).
//!   Splat floats: relative 1e-5 (conic relative to |a| + |c|), mean 1e-4 pixels.
//! - Tile offsets and lists: identical (the same sets, sorted the same way), unless a radius
//!   was on a rounding edge or a pixel box edge on one moved it into another tile.
//! - Images (colour, alpha, depth, features) and `final_trans`: 1e-4 absolute, the issue's
//!   bound; `last` (as the last contributor's scene index): identical. Both at every pixel
//!   except threshold edges: compositing has three discontinuous decisions (alpha >= 1/255,
//!   T (1 - alpha) >= 1e-4, tile membership), and an alpha within 1e-4 relative of a threshold
//!   may go either way when its inputs differ by an ulp; one such choice rescales everything
//!   behind it. `edge_pixels` finds those pixels by walking the CPU's lists; they must be
//!   under 1% of the image (observed: a handful).

use crate::camera::Camera;
use crate::raster::composite::eval_alpha;
use crate::raster::consts::{ALPHA_MIN, TRANSMITTANCE_MIN};
use crate::raster::gpu::buffers;
use crate::raster::gpu::forward::forward;
use crate::raster::gpu::layout::{GpuGaussians, GpuSaved, GpuSplat, GpuView};
use crate::raster::gpu::{GpuContext, shared};
use crate::raster::project::{Splat2d, box_half_widths};
use crate::raster::scene::{SceneSpec, camera, random_gaussians};
use crate::raster::{CpuRasterizer, CpuSaved, Rasterizer, RenderSettings, Rendered};
use crate::splat::Gaussians;

fn ctx() -> &'static GpuContext {
    shared().expect("a wgpu adapter (CI installs Mesa's software Vulkan)")
}

struct Gpu {
    image: Rendered<f32>,
    splats: Vec<GpuSplat>,
    offsets: Vec<u32>,
    ids: Vec<u32>,
    final_trans: Vec<f32>,
    last: Vec<u32>,
    saved: GpuSaved,
}

fn run_gpu(cam: &Camera, g: &Gaussians<f32>, s: &RenderSettings, features: Option<(&[f32], usize)>) -> Gpu {
    let ctx = ctx();
    let dg = GpuGaussians::upload(ctx, g);
    let ch = features.map_or(0, |(_, c)| c);
    let view = GpuView::new(cam, s, s.sh_degree(g.sh_degree), g.coeffs_per_channel() as u32, g.len() as u32, ch as u32);
    let fbuf = features.map(|(f, _)| buffers::upload(ctx, "features", f));
    let (frame, saved) = forward(ctx, &dg, &view, fbuf.as_ref()).expect("GPU forward");
    let px = (cam.width * cam.height) as usize;
    Gpu {
        image: frame.download(ctx).unwrap(),
        splats: buffers::read(ctx, &saved.splats, g.len()).unwrap(),
        offsets: buffers::read(ctx, &saved.tile_offsets, view.tiles() + 1).unwrap(),
        ids: buffers::read(ctx, &saved.tile_ids, saved.pair_count).unwrap(),
        final_trans: buffers::read(ctx, &saved.final_trans, px).unwrap(),
        last: buffers::read(ctx, &saved.last, px).unwrap(),
        saved,
    }
}

/// Distance of `v` from the nearest integer.
fn off_integer(v: f64) -> f64 {
    (v - v.round()).abs()
}

/// The CPU splat's values just before rounding (3 sqrt(lambda), and the box bounds of both rules), in f64
/// from its stored conic, to tell rounding edges apart from real disagreements.
fn pre_rounding(s: &Splat2d<f32>) -> (f64, [[f64; 4]; 2]) {
    let [ca, cb, cc] = s.conic.map(|v| v as f64);
    let dc = ca * cc - cb * cb;
    let (a, b, c) = (cc / dc, -cb / dc, ca / dc);
    let det = a * c - b * b;
    let mid = 0.5 * (a + c);
    let lambda = mid + (mid * mid - det).max(0.1).sqrt();
    let reach = (s.opacity as f64 * 255.0).ln();
    let (mx, my) = (s.mean[0] as f64, s.mean[1] as f64);
    // Either bound of `pixel_box` may decide: the earlier rule's or the tight one.
    let ([wx, wy], tight) = box_half_widths(reach, [a, c], ca);
    let bounds = |[ex, ey]: [f64; 2]| [mx - ex - 0.5, mx + ex - 0.5, my - ey - 0.5, my + ey - 0.5];
    let wide = bounds([wx, wy]);
    let tight = tight.map_or(wide, bounds);
    (3.0 * lambda.sqrt(), [wide, tight])
}

#[derive(Debug, Default)]
struct Report {
    visible: usize,
    pairs: usize,
    /// Splats whose radius or pixel box sat on a rounding edge.
    edge_splats: usize,
    /// Pixels where a decision of the CPU sat on a threshold edge (excluded from the exact rules),
    /// and how many of them did differ by more than 1e-4.
    edge_pixels: usize,
    edge_pixels_differing: usize,
    max_image: f64,
    max_trans: f64,
    last_mismatch: usize,
    max_rel_splat: f64,
}

/// Relative width of the band around ALPHA_MIN and TRANSMITTANCE_MIN inside which the two
/// backends may decide differently (their alphas agree to about 1e-6 relative).
const THRESHOLD_BAND: f32 = 1e-4;

/// Pixels whose result hangs on a knife edge: walking the CPU's lists with the CPU's splats
/// (the scalar specification), some alpha lies within THRESHOLD_BAND of ALPHA_MIN (kept or
/// skipped) or some transmittance within it of TRANSMITTANCE_MIN (stop or not), or the pixel
/// lies in the box of a splat whose radius was on a rounding edge (its tiles may differ).
/// Everywhere else both backends must take the same decisions.
fn edge_pixels(cam: &Camera, cpu: &CpuSaved<f32>, rounding_edge: &[usize]) -> Vec<bool> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut edge = vec![false; w * h];
    let (amin, tmin) = (ALPHA_MIN as f32, TRANSMITTANCE_MIN as f32);
    let near = |v: f32, t: f32| (v / t - 1.0).abs() < THRESHOLD_BAND;
    let tiles_x = cpu.bins.tiles_x as usize;
    for (p, e) in edge.iter_mut().enumerate() {
        let (x, y) = (p % w, p / w);
        let list = cpu.bins.tile(y / 16 * tiles_x + x / 16);
        let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
        let mut trans = 1.0f32;
        for &k in list {
            let s = &cpu.splats[k as usize];
            let b = s.pixel_box;
            if (x as i32) < b[0] || (x as i32) > b[1] || (y as i32) < b[2] || (y as i32) > b[3] {
                continue;
            }
            let Some((alpha, _, _, _)) = eval_alpha(s, fx, fy).or_else(|| {
                // Skipped: still an edge when the raw alpha is just below the minimum.
                let (dx, dy) = (s.mean[0] - fx, s.mean[1] - fy);
                let [a, bb, c] = s.conic;
                let power = -(0.5 * (a * dx * dx + c * dy * dy)) - bb * dx * dy;
                *e |= near(s.opacity * power.exp(), amin);
                None
            }) else {
                continue;
            };
            *e |= near(alpha, amin);
            let next = trans * (1.0 - alpha);
            *e |= near(next, tmin);
            if next < tmin {
                break;
            }
            trans = next;
        }
    }
    for &i in rounding_edge {
        let k = cpu.scene_ids.iter().position(|&s| s as usize == i).expect("a visible splat");
        let b = cpu.splats[k].pixel_box;
        for y in b[2].max(0)..=b[3].min(h as i32 - 1) {
            for x in b[0].max(0)..=b[1].min(w as i32 - 1) {
                edge[y as usize * w + x as usize] = true;
            }
        }
    }
    edge
}

/// Whether two pixel boxes reach different tiles (binning keeps the tiles the box reaches).
fn box_tiles_differ(a: [i32; 4], b: [i32; 4]) -> bool {
    let empty = |q: [i32; 4]| q[0] > q[1] || q[2] > q[3];
    empty(a) != empty(b) || (!empty(a) && a.iter().zip(&b).any(|(x, y)| x.div_euclid(16) != y.div_euclid(16)))
}

/// Largest |a - b| over pixels not marked in `skip` (`channels` values per pixel).
fn max_abs_where(a: &[f32], b: &[f32], channels: usize, skip: &[bool]) -> f64 {
    assert_eq!(a.len(), b.len(), "image sizes");
    assert_eq!(a.len(), skip.len() * channels, "pixel count");
    let mut worst = 0.0f64;
    for (p, (x, y)) in a.chunks(channels.max(1)).zip(b.chunks(channels.max(1))).enumerate() {
        if !skip[p] {
            for (u, v) in x.iter().zip(y) {
                worst = worst.max((*u as f64 - *v as f64).abs());
            }
        }
    }
    worst
}

fn rel(a: f32, b: f32, floor: f64) -> f64 {
    (a as f64 - b as f64).abs() / (b as f64).abs().max(floor)
}

/// Runs both backends and asserts every parity rule of the module doc; returns the measures.
fn check(
    name: &str,
    cam: &Camera,
    g: &Gaussians<f32>,
    s: &RenderSettings,
    features: Option<(&[f32], usize)>,
) -> Report {
    let (want, cpu): (Rendered<f32>, CpuSaved<f32>) = CpuRasterizer.forward(g, cam, s, features);
    let got = run_gpu(cam, g, s, features);
    let mut rep = Report { visible: cpu.splats.len(), pairs: cpu.pair_count(), ..Default::default() };

    // Projected splats, in scene order.
    let mut cpu_splat: Vec<Option<&Splat2d<f32>>> = vec![None; g.len()];
    for (k, &i) in cpu.scene_ids.iter().enumerate() {
        cpu_splat[i as usize] = Some(&cpu.splats[k]);
    }
    let mut tile_edges = Vec::new();
    for (i, (c, d)) in cpu_splat.iter().zip(&got.splats).enumerate() {
        let Some(c) = c else {
            assert_eq!(d.radius, 0, "{name}: Gaussian {i} is culled on the CPU but not on the GPU: {d:?}");
            continue;
        };
        assert!(d.radius > 0, "{name}: Gaussian {i} is visible on the CPU ({c:?}) but culled on the GPU");
        let (radius_pre, box_pre) = pre_rounding(c);
        let mut edge = false;
        if d.radius != c.radius {
            let near = off_integer(radius_pre) < 1e-3 && d.radius.abs_diff(c.radius) == 1;
            assert!(near, "{name}: Gaussian {i} radius GPU {} CPU {}", d.radius, c.radius);
            tile_edges.push(i);
            edge = true;
        }
        for k in 0..4 {
            if d.pixel_box[k] != c.pixel_box[k] {
                let on_edge = box_pre.iter().any(|pre| off_integer(pre[k]) < 1e-3);
                let near = on_edge && (d.pixel_box[k] - c.pixel_box[k]).abs() == 1;
                assert!(near, "{name}: Gaussian {i} pixel box GPU {:?} CPU {:?}", d.pixel_box, c.pixel_box);
                edge = true;
            }
        }
        if box_tiles_differ(d.pixel_box, c.pixel_box) && tile_edges.last() != Some(&i) {
            tile_edges.push(i);
        }
        rep.edge_splats += edge as usize;
        for k in 0..2 {
            let e = (d.mean[k] as f64 - c.mean[k] as f64).abs();
            assert!(
                e < 1e-4 * (1.0 + (c.mean[k] as f64).abs()),
                "{name}: Gaussian {i} mean {:?} vs {:?}",
                d.mean,
                c.mean
            );
        }
        let mut worst = 0.0f64;
        for k in 0..3 {
            worst = worst.max(rel(d.conic[k], c.conic[k], (c.conic[0].abs() + c.conic[2].abs()) as f64));
            worst = worst.max(rel(d.color[k], c.color[k], 1.0));
        }
        worst = worst.max(rel(d.depth, c.depth, 1e-30)).max(rel(d.opacity, c.opacity, 1e-30));
        assert!(worst < 1e-5, "{name}: Gaussian {i} splat GPU {d:?} CPU {c:?} (relative {worst:e})");
        rep.max_rel_splat = rep.max_rel_splat.max(worst);
    }

    // Tile lists: the same scene indices in the same order (unless binning was on an edge).
    if tile_edges.is_empty() {
        let cpu_offsets: Vec<u32> = cpu.bins.offsets.iter().map(|&o| o as u32).collect();
        assert_eq!(got.offsets, cpu_offsets, "{name}: tile offsets");
        let cpu_ids: Vec<u32> = cpu.bins.ids.iter().map(|&k| cpu.scene_ids[k as usize]).collect();
        assert_eq!(got.ids, cpu_ids, "{name}: tile lists");
    }
    assert_eq!(got.saved.pair_count, got.ids.len());

    // Images, transmittance and `last`, away from threshold edges.
    let edge = edge_pixels(cam, &cpu, &tile_edges);
    rep.edge_pixels = edge.iter().filter(|&&e| e).count();
    assert!(rep.edge_pixels <= edge.len() / 100 + 2, "{name}: too many pixels on a threshold edge: {rep:?}");
    let img = &got.image;
    rep.max_image = max_abs_where(&img.color, &want.color, 3, &edge)
        .max(max_abs_where(&img.alpha, &want.alpha, 1, &edge))
        .max(max_abs_where(&img.depth, &want.depth, 1, &edge));
    assert_eq!(img.features.is_some(), want.features.is_some(), "{name}: features present");
    assert_eq!(img.feature_channels, want.feature_channels);
    if let (Some(a), Some(b)) = (&img.features, &want.features) {
        rep.max_image = rep.max_image.max(max_abs_where(a, b, want.feature_channels, &edge));
    }
    let none = vec![false; edge.len()];
    rep.edge_pixels_differing = (0..edge.len())
        .filter(|&p| {
            let one = |v: &[f32], u: &[f32], c: usize| {
                max_abs_where(&v[p * c..p * c + c], &u[p * c..p * c + c], c, &none[..1])
            };
            edge[p] && one(&img.color, &want.color, 3).max(one(&img.alpha, &want.alpha, 1)) > 1e-4
        })
        .count();
    assert!(rep.max_image <= 1e-4, "{name}: images differ by {:e} ({rep:?})", rep.max_image);
    rep.max_trans = max_abs_where(&got.final_trans, &cpu.final_trans, 1, &edge);
    assert!(rep.max_trans <= 1e-4, "{name}: final transmittance differs by {:e}", rep.max_trans);
    // `last` as the scene index of the last contributor, so that a list with one more entry
    // (binning on an edge) still compares.
    let tiles_x = cpu.bins.tiles_x as usize;
    let w = cam.width as usize;
    let tile_of = |p: usize| (p / w) / 16 * tiles_x + (p % w) / 16;
    let cpu_last = |p: usize| {
        let l = cpu.last[p] as usize;
        (l > 0).then(|| cpu.scene_ids[cpu.bins.tile(tile_of(p))[l - 1] as usize])
    };
    let gpu_last = |p: usize| {
        let l = got.last[p] as usize;
        (l > 0).then(|| got.ids[got.offsets[tile_of(p)] as usize + l - 1])
    };
    rep.last_mismatch = (0..edge.len()).filter(|&p| !edge[p] && gpu_last(p) != cpu_last(p)).count();
    assert_eq!(rep.last_mismatch, 0, "{name}: `last` differs away from threshold edges ({rep:?})");
    eprintln!("{name}: {rep:?}");
    rep
}

fn scene(cam: &Camera, spec: &SceneSpec, seed: u64) -> Gaussians<f32> {
    random_gaussians(cam, spec, seed).map(|v| v as f32)
}

fn features_for(n: usize, ch: usize) -> Vec<f32> {
    (0..n * ch).map(|i| ((i * 37) % 23) as f32 / 23.0 - 0.3).collect()
}

#[test]
fn random_scenes_of_every_sh_degree_match_the_cpu() {
    // 100x70: partial tiles on both axes.
    let cam = camera(100, 70, 80.0);
    for degree in 0..=3 {
        let g = scene(&cam, &SceneSpec::covering(&cam, 1500, 8.0, degree), 10 + degree as u64);
        let s = RenderSettings { background: [0.1, 0.5, 0.9], active_sh_degree: None };
        let rep = check(&format!("degree {degree}"), &cam, &g, &s, None);
        assert!(rep.visible > 1000 && rep.pairs > rep.visible, "the scene should be visible: {rep:?}");
    }
}

#[test]
fn an_active_degree_below_the_stored_one_matches() {
    let cam = camera(64, 48, 60.0);
    let g = scene(&cam, &SceneSpec::covering(&cam, 800, 6.0, 3), 3);
    for active in 0..3 {
        let s = RenderSettings { background: [0.0; 3], active_sh_degree: Some(active) };
        check(&format!("active degree {active} of 3"), &cam, &g, &s, None);
    }
}

#[test]
fn off_screen_and_behind_camera_gaussians_are_culled_like_the_cpu() {
    let cam = camera(96, 64, 70.0);
    let mut spec = SceneSpec::covering(&cam, 3000, 6.0, 1);
    // Three times the frustum wide, and from 3 behind the camera to 6 in front.
    spec.spread = 3.0;
    spec.depth = (-3.0, 6.0);
    let g = scene(&cam, &spec, 21);
    let rep = check("off-screen", &cam, &g, &RenderSettings::default(), None);
    assert!(rep.visible < 2000 && rep.visible > 50, "many but not all should be culled: {rep:?}");
}

#[test]
fn a_rotated_and_translated_camera_matches() {
    let cam0 = camera(80, 80, 70.0);
    let g = scene(&cam0, &SceneSpec::covering(&cam0, 1200, 6.0, 2), 5);
    let cam = Camera::look_at([1.5, -0.8, -1.0], [0.0, 0.0, 4.0], [0.0, -1.0, 0.0], 90, 75, 1.1).unwrap();
    check("rotated camera", &cam, &g, &RenderSettings { background: [1.0, 1.0, 1.0], active_sh_degree: None }, None);
}

#[test]
fn saturated_pixels_stop_where_the_cpu_stops() {
    // Many opaque layers: the alpha cap and the transmittance stop everywhere.
    let cam = camera(72, 40, 60.0);
    let mut spec = SceneSpec::covering(&cam, 4000, 60.0, 0);
    spec.opacity_logit = (4.0, 8.0);
    let g = scene(&cam, &spec, 8);
    let rep =
        check("saturated", &cam, &g, &RenderSettings { background: [0.3, 0.3, 0.3], active_sh_degree: None }, None);
    let want = CpuRasterizer.forward(&g, &cam, &RenderSettings::default(), None).1;
    let stopped = want.final_trans.iter().filter(|&&t| t < 1e-3).count();
    assert!(stopped > want.final_trans.len() / 2, "most pixels should saturate: {stopped} ({rep:?})");
    let walked_less = want.last.iter().zip(0..).filter(|&(&l, p)| {
        let t = (p % 72 / 16) + (p / 72 / 16) * 5;
        (l as usize) < want.bins.tile(t).len()
    });
    assert!(walked_less.count() > want.last.len() / 2, "most pixels should stop before their list ends");
}

#[test]
fn features_are_composited_with_the_same_weights() {
    let cam = camera(50, 37, 45.0);
    let g = scene(&cam, &SceneSpec::covering(&cam, 700, 8.0, 1), 13);
    for ch in [1usize, 3, 8] {
        let f = features_for(g.len(), ch);
        let s = RenderSettings { background: [0.2, 0.4, 0.6], active_sh_degree: None };
        check(&format!("{ch} feature channels"), &cam, &g, &s, Some((&f, ch)));
    }
}

#[test]
fn an_empty_scene_is_the_background() {
    let cam = camera(33, 17, 30.0);
    let g = Gaussians::<f32>::with_capacity(2, 0);
    let s = RenderSettings { background: [0.25, 0.5, 0.75], active_sh_degree: None };
    check("empty", &cam, &g, &s, None);
    let got = run_gpu(&cam, &g, &s, None);
    assert!(got.image.color.chunks(3).all(|c| c == [0.25, 0.5, 0.75]));
    assert!(got.image.alpha.iter().all(|&a| a == 0.0) && got.last.iter().all(|&l| l == 0));
    assert_eq!(got.saved.pair_count, 0);
}

#[test]
fn two_forwards_give_the_same_bytes() {
    let cam = camera(120, 90, 90.0);
    let g = scene(&cam, &SceneSpec::covering(&cam, 5000, 12.0, 3), 99);
    let f = features_for(g.len(), 2);
    let s = RenderSettings { background: [0.5, 0.1, 0.2], active_sh_degree: None };
    let bytes = |r: &Gpu| {
        let mut v: Vec<u32> =
            r.image.color.iter().chain(&r.image.alpha).chain(&r.image.depth).map(|x| x.to_bits()).collect();
        v.extend(r.image.features.as_ref().unwrap().iter().map(|x| x.to_bits()));
        v.extend(r.final_trans.iter().map(|x| x.to_bits()));
        v.extend(&r.last);
        v.extend(&r.ids);
        v.extend(&r.offsets);
        v.extend(bytemuck::cast_slice::<GpuSplat, u32>(&r.splats));
        v
    };
    let a = bytes(&run_gpu(&cam, &g, &s, Some((&f, 2))));
    assert_eq!(a, bytes(&run_gpu(&cam, &g, &s, Some((&f, 2)))));
}

#[test]
fn inconsistent_inputs_are_errors_naming_the_problem() {
    let ctx = ctx();
    let cam = camera(32, 32, 30.0);
    let g = scene(&cam, &SceneSpec::covering(&cam, 10, 4.0, 1), 1);
    let dg = GpuGaussians::upload(ctx, &g);
    let s = RenderSettings::default();
    let view = |deg: u32, coeffs: u32, n: u32, ch: u32| GpuView::new(&cam, &s, deg, coeffs, n, ch);
    let err = |v: GpuView, f: Option<&wgpu::Buffer>| format!("{:#}", forward(ctx, &dg, &v, f).err().expect("an error"));
    assert!(err(view(1, 4, 11, 0), None).contains("for 11 Gaussians but 10"));
    assert!(err(view(1, 9, 10, 0), None).contains("SH coefficients"));
    assert!(err(view(2, 4, 10, 0), None).contains("SH degree 2"));
    assert!(err(view(1, 4, 10, 3), None).contains("no features"));
    let small = buffers::upload(ctx, "features", &[0.0f32; 20]);
    assert!(err(view(1, 4, 10, 3), Some(&small)).contains("features hold 80 bytes"));
    assert!(err(view(1, 4, 10, 0), Some(&small)).contains("0 feature channels"));
}

#[test]
fn scenes_past_the_device_limits_are_clear_errors() {
    let real = ctx();
    // The same device, told it may bind only 64 KiB per storage buffer.
    let mut limits = real.limits.clone();
    limits.max_storage_buffer_binding_size = 64 * 1024;
    let tight = GpuContext { device: real.device.clone(), queue: real.queue.clone(), info: real.info.clone(), limits };
    let cam = camera(64, 64, 60.0);
    let s = RenderSettings::default();
    // 2000 splats of 64 bytes need 128 KiB.
    let g = scene(&cam, &SceneSpec::covering(&cam, 2000, 4.0, 0), 2);
    let view = GpuView::new(&cam, &s, 0, 1, g.len() as u32, 0);
    let e = format!("{:#}", forward(&tight, &GpuGaussians::upload(real, &g), &view, None).err().expect("an error"));
    assert!(e.contains("projected splats") && e.contains("65536-byte storage buffer limit"), "{e}");
    // A small scene with a large image: the colour image is 12 bytes a pixel.
    let g = scene(&cam, &SceneSpec::covering(&cam, 10, 4.0, 0), 2);
    let big = camera(100, 100, 60.0);
    let view = GpuView::new(&big, &s, 0, 1, g.len() as u32, 0);
    let e = format!("{:#}", forward(&tight, &GpuGaussians::upload(real, &g), &view, None).err().expect("an error"));
    assert!(e.contains("colour image"), "{e}");
    // Within the limits the same context renders.
    let view = GpuView::new(&cam, &s, 0, 1, g.len() as u32, 0);
    assert!(forward(&tight, &GpuGaussians::upload(real, &g), &view, None).is_ok());
}

/// Forward wall time on this machine's adapter (not a test of speed: run with
/// `cargo test --release -p iceg-nodes --lib forward_timing -- --ignored --nocapture`).
#[test]
#[ignore]
fn forward_timing() {
    let ctx = ctx();
    for (w, h, n) in [(256u32, 256u32, 10_000usize), (800, 800, 100_000)] {
        let cam = camera(w, h, w as f64);
        let g = scene(&cam, &SceneSpec::covering(&cam, n, 12.0, 3), 4);
        let dg = GpuGaussians::upload(ctx, &g);
        let s = RenderSettings::default();
        let view = GpuView::new(&cam, &s, 3, 16, n as u32, 0);
        let mut best = f64::MAX;
        let mut best_cpu = f64::MAX;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            let (frame, _saved) = forward(ctx, &dg, &view, None).unwrap();
            // Reading one value back waits for the whole forward.
            buffers::read::<f32>(ctx, &frame.alpha, 1).unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            let t = std::time::Instant::now();
            let _ = CpuRasterizer.forward(&g, &cam, &s, None);
            best_cpu = best_cpu.min(t.elapsed().as_secs_f64());
        }
        eprintln!(
            "{w}x{h}, {n} Gaussians (SH 3): GPU forward {:.1} ms on {}, CPU forward {:.1} ms (best of 5)",
            best * 1e3,
            ctx.describe(),
            best_cpu * 1e3
        );
    }
}
