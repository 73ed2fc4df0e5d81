//! GPU backward against the CPU specification on random scenes, per parameter group.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::*;
use crate::camera::Camera;
use crate::raster::gpu::{from_cpu::saved_from_cpu, shared};
use crate::raster::scene::{SceneSpec, camera, random_gaussians};
use crate::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderSettings};
use crate::splat::Gaussians;

/// Max |gpu - cpu| over a group relative to the group's max |cpu|.
/// Observed worst: 1.5e-6 (means, off-screen scene) on llvmpipe.
const TOLERANCE: f64 = 1e-5;

struct Case {
    cam: Camera,
    g: Gaussians<f32>,
    settings: RenderSettings,
    /// Feature channels rendered (0 = none), and whether they and alpha get gradients.
    channels: usize,
    feature_grad: bool,
    alpha_grad: bool,
}

impl Case {
    fn new(cam: Camera, spec: &SceneSpec, seed: u64) -> Case {
        let g = random_gaussians(&cam, spec, seed).map(|v| v as f32);
        Case {
            cam,
            g,
            settings: RenderSettings { background: [0.2, 0.5, 0.1], active_sh_degree: None },
            channels: 0,
            feature_grad: false,
            alpha_grad: true,
        }
    }
}

fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Both backwards of the same CPU forward: (cpu, gpu, pairs).
fn both(case: &Case) -> (GaussianGrads<f32>, GaussianGrads<f32>, usize) {
    let ctx = shared().expect("a wgpu adapter (CI installs Mesa's software Vulkan)");
    let px = (case.cam.width * case.cam.height) as usize;
    let ch = case.channels;
    let feats = random(case.g.len() * ch, 1);
    let features = (ch > 0).then_some((&feats[..], ch));
    let (_, saved) = CpuRasterizer.forward(&case.g, &case.cam, &case.settings, features);
    let d_color = random(px * 3, 2);
    let d_alpha = random(px, 3);
    let d_feat = random(px * ch, 4);
    let grads = OutputGrads {
        color: &d_color,
        alpha: case.alpha_grad.then_some(&d_alpha[..]),
        features: case.feature_grad.then_some(&d_feat[..]),
    };
    let cpu = CpuRasterizer.backward(&case.g, &case.cam, &case.settings, features, &saved, &grads);

    let gsaved = saved_from_cpu(ctx, &case.g, &case.cam, &case.settings, features, &saved).unwrap();
    let gg = GpuGaussians::upload(ctx, &case.g);
    let dc = buffers::upload(ctx, "d_color", &d_color);
    let da = buffers::upload(ctx, "d_alpha", &d_alpha);
    let df = buffers::upload(ctx, "d_features", &d_feat);
    let out =
        backward(ctx, &gg, &gsaved, &dc, case.alpha_grad.then_some(&da), case.feature_grad.then_some(&df)).unwrap();
    (cpu, out.download(ctx).unwrap(), saved.pair_count())
}

fn rel_err(gpu: &[f32], cpu: &[f32]) -> f64 {
    assert_eq!(gpu.len(), cpu.len(), "group sizes");
    let scale = cpu.iter().fold(0.0f64, |m, &v| m.max(v.abs() as f64));
    let diff = gpu.iter().zip(cpu).fold(0.0f64, |m, (&a, &b)| m.max((a as f64 - b as f64).abs()));
    if diff == 0.0 { 0.0 } else { diff / (scale + 1e-30) }
}

/// Per group (name, relative error); asserts the exact parts (visible, radius, shapes).
fn errors(cpu: &GaussianGrads<f32>, gpu: &GaussianGrads<f32>) -> Vec<(&'static str, f64)> {
    assert_eq!(gpu.visible, cpu.visible, "visible");
    assert_eq!(gpu.radius, cpu.radius, "radius");
    assert_eq!(gpu.features.is_some(), cpu.features.is_some(), "feature gradients present");
    let (p, q) = (&gpu.params, &cpu.params);
    let flat3 = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<_>>();
    let mut out = vec![
        ("means", rel_err(&flat3(&p.means), &flat3(&q.means))),
        ("log_scales", rel_err(&flat3(&p.log_scales), &flat3(&q.log_scales))),
        (
            "rotations",
            rel_err(
                &p.rotations.iter().flatten().copied().collect::<Vec<_>>(),
                &q.rotations.iter().flatten().copied().collect::<Vec<_>>(),
            ),
        ),
        ("opacity_logits", rel_err(&p.opacity_logits, &q.opacity_logits)),
        ("sh", rel_err(&p.sh, &q.sh)),
        (
            "mean2d",
            rel_err(
                &gpu.mean2d.iter().flatten().copied().collect::<Vec<_>>(),
                &cpu.mean2d.iter().flatten().copied().collect::<Vec<_>>(),
            ),
        ),
        ("mean2d_norm", rel_err(&gpu.mean2d_norm, &cpu.mean2d_norm)),
    ];
    if let (Some(a), Some(b)) = (&gpu.features, &cpu.features) {
        out.push(("features", rel_err(a, b)));
    }
    out
}

fn assert_close(name: &str, case: &Case) {
    let (cpu, gpu, pairs) = both(case);
    assert!(pairs > 0, "{name}: the scene should cover tiles");
    assert!(cpu.params.means.iter().flatten().any(|&v| v != 0.0), "{name}: nonzero gradients");
    let errs = errors(&cpu, &gpu);
    eprintln!("{name}: {errs:?}");
    for (group, e) in errs {
        assert!(e < TOLERANCE, "{name}: {group} relative error {e:e}");
    }
}

#[test]
fn gradients_match_the_cpu_for_sh_degrees_0_to_3_on_partial_tiles() {
    // 100x70: the last tile column and row are clipped.
    let cam = camera(100, 70, 80.0);
    for (degree, active) in [(0, None), (1, None), (2, None), (3, None), (3, Some(1)), (2, Some(0))] {
        let mut case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 400, 6.0, degree), 10 + degree as u64);
        case.settings.active_sh_degree = active;
        assert_close(&format!("degree {degree}, active {active:?}"), &case);
    }
}

#[test]
fn gradients_match_with_off_screen_behind_camera_and_clamped_gaussians() {
    let cam = camera(96, 64, 70.0);
    let mut spec = SceneSpec::covering(&cam, 500, 5.0, 1);
    spec.spread = 1.8;
    spec.depth = (-3.0, 6.0);
    let case = Case::new(cam.clone(), &spec, 21);
    let (cpu, _, _) = both(&case);
    assert!(cpu.visible.iter().any(|v| !v) && cpu.visible.iter().any(|&v| v), "some culled, some visible");
    assert_close("off-screen and behind", &case);
}

#[test]
fn gradients_match_through_a_rotated_translated_camera() {
    let base = camera(80, 80, 90.0);
    let mut case = Case::new(base.clone(), &SceneSpec::covering(&base, 300, 5.0, 3), 31);
    // The same view from a posed camera: p' = R^T (p - t), so R p' + t = p.
    let (a, b) = (0.3f64, -0.2f64);
    let rx = [[1.0, 0.0, 0.0], [0.0, a.cos(), -a.sin()], [0.0, a.sin(), a.cos()]];
    let ry = [[b.cos(), 0.0, b.sin()], [0.0, 1.0, 0.0], [-b.sin(), 0.0, b.cos()]];
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = (0..3).map(|k| rx[i][k] * ry[k][j]).sum();
        }
    }
    let t = [0.4, -0.3, 0.5];
    for m in &mut case.g.means {
        let d = [m[0] as f64 - t[0], m[1] as f64 - t[1], m[2] as f64 - t[2]];
        *m = [0, 1, 2].map(|j| (0..3).map(|k| r[k][j] * d[k]).sum::<f64>() as f32);
    }
    case.cam.rotation = r;
    case.cam.translation = t;
    assert_close("posed camera", &case);
}

#[test]
fn gradients_match_on_saturated_pixels_with_early_stop() {
    let cam = camera(64, 48, 60.0);
    let mut spec = SceneSpec::covering(&cam, 600, 30.0, 0);
    spec.opacity_logit = (3.0, 9.0);
    let case = Case::new(cam.clone(), &spec, 41);
    let (_, saved) = CpuRasterizer.forward(&case.g, &cam, &case.settings, None);
    assert!(saved.final_trans.iter().filter(|&&t| t < 1e-3).count() > 100, "many pixels saturate");
    assert_close("saturated", &case);
}

#[test]
fn feature_and_alpha_gradients_match() {
    let cam = camera(72, 40, 60.0);
    // 11 channels: one full chunk of 9 and a partial one.
    for (channels, feature_grad, alpha_grad) in [(11, true, true), (3, true, false), (4, false, true)] {
        let mut case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 300, 6.0, 1), 51);
        (case.channels, case.feature_grad, case.alpha_grad) = (channels, feature_grad, alpha_grad);
        let name = format!("{channels} channels, feature grad {feature_grad}, alpha grad {alpha_grad}");
        assert_close(&name, &case);
        let (_, gpu, _) = both(&case);
        let f = gpu.features.expect("feature gradients");
        assert_eq!(f.len(), case.g.len() * channels);
        assert_eq!(f.iter().any(|&v| v != 0.0), feature_grad, "{name}");
    }
}

#[test]
fn two_runs_give_the_same_bytes() {
    let cam = camera(90, 60, 70.0);
    let mut case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 800, 10.0, 2), 61);
    (case.channels, case.feature_grad) = (2, true);
    let bits = |g: &GaussianGrads<f32>| {
        let p = &g.params;
        let mut v: Vec<f32> = p.means.iter().flatten().copied().collect();
        v.extend(p.log_scales.iter().flatten());
        v.extend(p.rotations.iter().flatten());
        v.extend(&p.opacity_logits);
        v.extend(&p.sh);
        v.extend(g.mean2d.iter().flatten());
        v.extend(&g.mean2d_norm);
        v.extend(g.features.as_ref().unwrap());
        v.into_iter().map(f32::to_bits).collect::<Vec<_>>()
    };
    let (_, first, _) = both(&case);
    let (_, second, _) = both(&case);
    assert_eq!(bits(&first), bits(&second));
}

#[test]
fn an_empty_scene_has_empty_gradients() {
    let cam = camera(40, 30, 40.0);
    let case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 0, 1.0, 2), 71);
    let (cpu, gpu, pairs) = both(&case);
    assert_eq!(pairs, 0);
    assert!(gpu.params.is_empty() && gpu.mean2d.is_empty() && gpu.visible.is_empty());
    assert_eq!(errors(&cpu, &gpu).iter().map(|e| e.1).fold(0.0, f64::max), 0.0);
}

#[test]
fn bad_inputs_are_errors_naming_them() {
    let ctx = shared().expect("a wgpu adapter");
    let cam = camera(32, 32, 40.0);
    let case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 50, 4.0, 1), 81);
    let (_, saved) = CpuRasterizer.forward(&case.g, &cam, &case.settings, None);
    let gsaved = saved_from_cpu(ctx, &case.g, &cam, &case.settings, None, &saved).unwrap();
    let gg = GpuGaussians::upload(ctx, &case.g);
    let short = buffers::zeros(ctx, "short", 32 * 32 * 4);
    let full = buffers::zeros(ctx, "full", 32 * 32 * 12);
    let e = backward(ctx, &gg, &gsaved, &short, None, None).err().expect("a short colour gradient");
    assert!(format!("{e}").contains("colour gradient"), "{e}");
    let e = backward(ctx, &gg, &gsaved, &full, None, Some(&full)).err().expect("features were not rendered");
    assert!(format!("{e}").contains("no features"), "{e}");
    let other =
        GpuGaussians::upload(ctx, &random_gaussians(&cam, &SceneSpec::covering(&cam, 7, 1.0, 1), 1).map(|v| v as f32));
    let e = backward(ctx, &other, &gsaved, &full, None, None).err().expect("another scene");
    assert!(format!("{e}").contains("7 given"), "{e}");
    let mut wrong = case.g.clone();
    wrong.means.pop();
    assert!(saved_from_cpu(ctx, &wrong, &cam, &case.settings, None, &saved).is_err());
}

/// Backward wall time on this adapter vs the CPU (run with --ignored --nocapture, release).
#[test]
#[ignore]
fn time_backward() {
    let ctx = shared().expect("a wgpu adapter");
    eprintln!("adapter: {}", ctx.describe());
    for (w, h, n) in [(256u32, 256u32, 10_000usize), (800, 800, 100_000)] {
        let cam = camera(w, h, w as f64);
        let case = Case::new(cam.clone(), &SceneSpec::covering(&cam, n, 10.0, 3), 91);
        let (_, saved) = CpuRasterizer.forward(&case.g, &cam, &case.settings, None);
        let px = (w * h) as usize;
        let d_color = random(px * 3, 2);
        let grads = OutputGrads { color: &d_color, alpha: None, features: None };
        let gsaved = saved_from_cpu(ctx, &case.g, &cam, &case.settings, None, &saved).unwrap();
        let gg = GpuGaussians::upload(ctx, &case.g);
        let dc = buffers::upload(ctx, "d_color", &d_color);
        let (_, stages) = BackwardKernels::shared().unwrap().run_timed(ctx, &gg, &gsaved, &dc, None, None).unwrap();
        eprintln!("  GPU stages (s): {stages:?}");
        let (mut gpu_best, mut cpu_best) = (f64::MAX, f64::MAX);
        for _ in 0..3 {
            ctx.wait().unwrap();
            let t = std::time::Instant::now();
            let out = backward(ctx, &gg, &gsaved, &dc, None, None).unwrap();
            ctx.wait().unwrap();
            gpu_best = gpu_best.min(t.elapsed().as_secs_f64());
            drop(out);
            let t = std::time::Instant::now();
            let _ = CpuRasterizer.backward(&case.g, &cam, &case.settings, None, &saved, &grads);
            cpu_best = cpu_best.min(t.elapsed().as_secs_f64());
        }
        eprintln!(
            "{w}x{h}, {n} Gaussians, {} pairs: GPU backward {:.1} ms, CPU backward {:.1} ms",
            saved.pair_count(),
            gpu_best * 1e3,
            cpu_best * 1e3
        );
    }
}

/// The CPU's per-(tile, Gaussian) records (scalar tile kernel), laid out like `bins.ids`.
fn cpu_pair_records(
    cam: &Camera,
    settings: &RenderSettings,
    saved: &crate::raster::CpuSaved<f32>,
    d_color: &[f32],
) -> Vec<f32> {
    use crate::raster::composite::{TILE_PIXELS, TileGradIn, TileRect, TileScratch, backward_tile_scalar};
    let bins = &saved.bins;
    let mut out = vec![0.0f32; bins.ids.len() * PAIR_GRAD_FIXED];
    let mut sc = TileScratch::<f32>::new(0);
    for t in 0..bins.offsets.len() - 1 {
        let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
        let r = TileRect { x0: tx * 16, y0: ty * 16, w: 16.min(cam.width - tx * 16), h: 16.min(cam.height - ty * 16) };
        let mut ft = vec![1.0f32; TILE_PIXELS];
        let mut last = vec![0u32; TILE_PIXELS];
        let mut vc = vec![0.0f32; TILE_PIXELS * 3];
        for ly in 0..r.h as usize {
            for lx in 0..r.w as usize {
                let (p, q) = (ly * 16 + lx, (r.y0 as usize + ly) * cam.width as usize + r.x0 as usize + lx);
                ft[p] = saved.final_trans[q];
                last[p] = saved.last[q];
                for c in 0..3 {
                    vc[c * TILE_PIXELS + p] = d_color[q * 3 + c];
                }
            }
        }
        let gin = TileGradIn {
            final_trans: &ft,
            last: &last,
            v_color: &vc,
            v_alpha: None,
            v_features: None,
            background: settings.background.map(|v| v as f32),
        };
        let range = bins.offsets[t] * PAIR_GRAD_FIXED..bins.offsets[t + 1] * PAIR_GRAD_FIXED;
        backward_tile_scalar(r, bins.tile(t), &saved.splats, None, &gin, &mut sc, &mut out[range]);
    }
    out
}

#[test]
fn pair_records_match_the_cpu_tile_kernel() {
    let ctx = shared().expect("a wgpu adapter");
    let cam = camera(50, 40, 50.0);
    let case = Case::new(cam.clone(), &SceneSpec::covering(&cam, 300, 8.0, 1), 101);
    let (_, saved) = CpuRasterizer.forward(&case.g, &cam, &case.settings, None);
    let d_color = random(50 * 40 * 3, 2);
    let gsaved = saved_from_cpu(ctx, &case.g, &cam, &case.settings, None, &saved).unwrap();
    let gg = GpuGaussians::upload(ctx, &case.g);
    let dc = buffers::upload(ctx, "d_color", &d_color);
    let out = backward(ctx, &gg, &gsaved, &dc, None, None).unwrap();
    let got: Vec<f32> = buffers::read(ctx, &out.pair_grads, saved.pair_count() * PAIR_GRAD_FIXED).unwrap();
    let want = cpu_pair_records(&cam, &case.settings, &saved, &d_color);
    for v in 0..PAIR_GRAD_FIXED {
        let pick = |r: &[f32]| r.iter().skip(v).step_by(PAIR_GRAD_FIXED).copied().collect::<Vec<_>>();
        let e = rel_err(&pick(&got), &pick(&want));
        assert!(e < TOLERANCE, "record value {v}: relative error {e:e}");
    }
}

/// Tile-boundary means and radii (m +- r a multiple of 16, just below, just above) and tied
/// depths: the reduction must find every pair bin.rs made and add them in the CPU's order.
#[test]
fn the_reduction_finds_every_pair_and_adds_in_the_cpu_order_bit_for_bit() {
    use crate::raster::bin::{bin_rects, depth_order, gather_front_to_back};
    use crate::raster::project::Splat2d;
    let ctx = shared().expect("a wgpu adapter");
    let kernels = BackwardKernels::shared().unwrap();
    let (w, h) = (150u32, 90u32);
    let mut rng = Pcg64::seed_from_u64(7);
    let n = 4000;
    let splats: Vec<Splat2d<f32>> = (0..n)
        .map(|k| {
            let radius = rng.random_range(1..40u32);
            let edge = |rng: &mut Pcg64, extent: u32| -> f32 {
                let base = (rng.random_range(-2..(extent as i32 / 16 + 3)) * 16) as f32;
                match k % 4 {
                    0 => base + radius as f32,
                    1 => (base + radius as f32).next_down(),
                    2 => (base - radius as f32).next_up(),
                    _ => rng.random_range(-30.0..extent as f32 + 30.0),
                }
            };
            let mean = [edge(&mut rng, w), edge(&mut rng, h)];
            // A pixel box past the radius box, so that the radius alone decides the tiles.
            let reach = |m: f32| [m as i32 - radius as i32 - 17, m as i32 + radius as i32 + 17];
            let ([x0, x1], [y0, y1]) = (reach(mean[0]), reach(mean[1]));
            Splat2d {
                mean,
                depth: rng.random_range(0..5) as f32 * 0.75 + 0.5,
                radius,
                pixel_box: [x0, x1, y0, y1],
                ..Default::default()
            }
        })
        .collect();
    // Front to back, as the rasteriser stores them (ties by index).
    let visible = vec![true; splats.len()];
    let (splats, rects) = gather_front_to_back(&splats, &depth_order(&splats, &visible), w, h);
    let bins = bin_rects(&rects, w, h);
    let pairs = bins.ids.len();
    let records: Vec<f32> = (0..pairs * PAIR_GRAD_FIXED)
        .map(|_| rng.random_range(-1.0f32..1.0) * 10f32.powi(rng.random_range(-5..4)))
        .collect();
    let mut want = vec![0.0f32; n * PAIR_GRAD_FIXED];
    for (pair, &id) in bins.ids.iter().enumerate() {
        for v in 0..PAIR_GRAD_FIXED {
            want[id as usize * PAIR_GRAD_FIXED + v] += records[pair * PAIR_GRAD_FIXED + v];
        }
    }
    let mut view =
        crate::raster::gpu::layout::GpuView::new(&camera(w, h, 100.0), &RenderSettings::default(), 0, 1, n as u32, 0);
    view.tiles_x = bins.tiles_x;
    let gpu_splats: Vec<GpuSplat> = splats.iter().map(GpuSplat::from).collect();
    let offsets: Vec<u32> = bins.offsets.iter().map(|&o| o as u32).collect();
    let grad2d = buffers::zeros(ctx, "grad2d", (n * PAIR_GRAD_FIXED * 4) as u64);
    let (m, norm, unused) =
        (buffers::zeros(ctx, "m", n as u64 * 8), buffers::zeros(ctx, "n", n as u64 * 4), buffers::zeros(ctx, "u", 16));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    kernels.reduce.dispatch(
        ctx,
        &mut enc,
        &[
            &buffers::uniform(ctx, "view", &view),
            &buffers::uniform(ctx, "opts", &Opts::default()),
            &buffers::upload(ctx, "splats", &gpu_splats),
            &buffers::upload(ctx, "offsets", &offsets),
            &buffers::upload(ctx, "ids", &bins.ids),
            &buffers::upload(ctx, "records", &records),
            &grad2d,
            &unused,
            &m,
            &norm,
        ],
        buffers::groups_1d(n, PER_GAUSSIAN_WG),
    );
    ctx.queue.submit([enc.finish()]);
    let got: Vec<f32> = buffers::read(ctx, &grad2d, n * PAIR_GRAD_FIXED).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(pairs > 3 * n, "splats span several tiles");
    assert_eq!(bits(&got), bits(&want));
}
