//! The conformance suite every rasteriser backend passes against the CPU specification.
//! It is generic over `Rasterizer<f32>`: a new backend gets it by adding one `#[test]` that
//! calls `conform` with its tolerances.
//!
//! Cases: SH degree 0 to 3 (and an active degree below the stored one), Gaussians off-screen
//! and behind the camera, a posed camera, saturation and early stop, per-Gaussian features,
//! alpha-output gradients, partial tiles, and an empty scene. Images are compared by max
//! absolute difference; gradients per parameter group by max |got - want| / max |want|.

use iceg_nodes::camera::Camera;
use iceg_nodes::raster::backend::{AnyRasterizer, Backend};
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, GaussianGrads, OutputGrads, Rasterizer, RenderSettings, Rendered};
use iceg_nodes::splat::Gaussians;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// How close a backend must come to the CPU specification.
#[derive(Clone, Copy, Debug)]
struct Tolerance {
    /// Max absolute difference of colour, alpha, depth and features.
    image: f32,
    /// Max relative difference per gradient group (relative to the group's largest value).
    grad: f32,
}

struct Case {
    name: &'static str,
    gaussians: Gaussians<f32>,
    camera: Camera,
    settings: RenderSettings,
    features: usize,
    alpha_grad: bool,
}

fn spec_scene(
    cam: &Camera,
    count: usize,
    overdraw: f64,
    degree: u32,
    seed: u64,
    tweak: impl Fn(&mut SceneSpec),
) -> Gaussians<f32> {
    let mut spec = SceneSpec::covering(cam, count, overdraw, degree);
    tweak(&mut spec);
    random_gaussians(cam, &spec, seed).map(|v| v as f32)
}

fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    let bg = RenderSettings { background: [0.2, 0.5, 0.9], active_sh_degree: None };
    for degree in 0..=3 {
        let cam = camera(64, 48, 60.0);
        out.push(Case {
            name: ["sh0", "sh1", "sh2", "sh3"][degree as usize],
            gaussians: spec_scene(&cam, 300, 4.0, degree, 10 + degree as u64, |_| {}),
            camera: cam,
            settings: bg.clone(),
            features: 0,
            alpha_grad: false,
        });
    }
    let cam = camera(64, 48, 60.0);
    out.push(Case {
        name: "sh3 rendered at degree 1",
        gaussians: spec_scene(&cam, 300, 4.0, 3, 20, |_| {}),
        camera: cam,
        settings: RenderSettings { background: [0.0; 3], active_sh_degree: Some(1) },
        features: 0,
        alpha_grad: false,
    });
    // Off-screen (spread past the frustum) and behind the camera (negative depths).
    let cam = camera(48, 48, 50.0);
    out.push(Case {
        name: "off-screen and behind the camera",
        gaussians: spec_scene(&cam, 400, 3.0, 1, 21, |s| {
            s.spread = 2.5;
            s.depth = (-3.0, 6.0);
        }),
        camera: cam,
        settings: bg.clone(),
        features: 0,
        alpha_grad: true,
    });
    // A posed camera looking at the scene from the side.
    let base = camera(48, 40, 50.0);
    let posed =
        Camera::look_at([6.0, -1.0, 4.0], [0.0, 0.0, 4.0], [0.0, -1.0, 0.0], 48, 40, 1.0).expect("a valid pose");
    out.push(Case {
        name: "posed camera",
        gaussians: spec_scene(&base, 300, 4.0, 2, 22, |_| {}),
        camera: posed,
        settings: bg.clone(),
        features: 0,
        alpha_grad: false,
    });
    // Many opaque layers: alpha saturates at the cap and pixels stop early.
    let cam = camera(48, 48, 50.0);
    out.push(Case {
        name: "saturation and early stop",
        gaussians: spec_scene(&cam, 600, 40.0, 0, 23, |s| s.opacity_logit = (3.0, 6.0)),
        camera: cam,
        settings: bg.clone(),
        features: 0,
        alpha_grad: true,
    });
    // Per-Gaussian features with partial tiles on both axes.
    let cam = camera(37, 23, 30.0);
    out.push(Case {
        name: "features, partial tiles",
        gaussians: spec_scene(&cam, 200, 4.0, 1, 24, |_| {}),
        camera: cam,
        settings: RenderSettings::default(),
        features: 5,
        alpha_grad: true,
    });
    let cam = camera(32, 32, 30.0);
    out.push(Case {
        name: "empty scene",
        gaussians: Gaussians { sh_degree: 1, ..Default::default() },
        camera: cam,
        settings: bg,
        features: 2,
        alpha_grad: true,
    });
    out
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "lengths differ");
    let scale = want.iter().map(|v| v.abs()).fold(0.0, f32::max);
    if scale == 0.0 { max_abs_diff(got, want) } else { max_abs_diff(got, want) / scale }
}

fn compare_images(case: &str, got: &Rendered<f32>, want: &Rendered<f32>, tol: f32) -> f32 {
    assert_eq!((got.width, got.height), (want.width, want.height), "{case}: image size");
    let mut worst = 0.0f32;
    for (what, g, w) in
        [("color", &got.color, &want.color), ("alpha", &got.alpha, &want.alpha), ("depth", &got.depth, &want.depth)]
    {
        let d = max_abs_diff(g, w);
        assert!(d <= tol, "{case}: {what} differs by {d} (tolerance {tol})");
        worst = worst.max(d);
    }
    match (&got.features, &want.features) {
        (Some(g), Some(w)) => {
            let d = max_abs_diff(g, w);
            assert!(d <= tol, "{case}: features differ by {d} (tolerance {tol})");
            worst = worst.max(d);
        }
        (None, None) => {}
        _ => panic!("{case}: one backend rendered features and the other did not"),
    }
    worst
}

fn compare_grads(case: &str, got: &GaussianGrads<f32>, want: &GaussianGrads<f32>, tol: f32) -> f32 {
    let p = (&got.params, &want.params);
    let groups: Vec<(&str, &[f32], &[f32])> = vec![
        ("means", p.0.means.as_flattened(), p.1.means.as_flattened()),
        ("log_scales", p.0.log_scales.as_flattened(), p.1.log_scales.as_flattened()),
        ("rotations", p.0.rotations.as_flattened(), p.1.rotations.as_flattened()),
        ("opacity_logits", &p.0.opacity_logits, &p.1.opacity_logits),
        ("sh", &p.0.sh, &p.1.sh),
        ("mean2d_norm", &got.mean2d_norm, &want.mean2d_norm),
        ("radius", &got.radius, &want.radius),
    ];
    let mut worst = 0.0f32;
    for (what, g, w) in groups {
        let d = rel_diff(g, w);
        assert!(d <= tol, "{case}: gradient group {what} differs by {d} relative (tolerance {tol})");
        worst = worst.max(d);
    }
    assert_eq!(got.visible, want.visible, "{case}: visibility");
    match (&got.features, &want.features) {
        (Some(g), Some(w)) => {
            let d = rel_diff(g, w);
            assert!(d <= tol, "{case}: feature gradients differ by {d} relative (tolerance {tol})");
            worst = worst.max(d);
        }
        (None, None) => {}
        _ => panic!("{case}: one backend returned feature gradients and the other did not"),
    }
    worst
}

/// Runs every case on `raster` and on the CPU specification; returns the worst image and
/// gradient differences seen (for the log).
fn conform<R: Rasterizer<f32>>(raster: &R, tol: Tolerance) -> (f32, f32) {
    let (mut worst_image, mut worst_grad) = (0.0f32, 0.0f32);
    for case in cases() {
        let n = case.gaussians.len();
        let pixels = (case.camera.width * case.camera.height) as usize;
        let mut rng = Pcg64::seed_from_u64(7);
        let features: Vec<f32> = (0..n * case.features).map(|_| rng.random_range(-1.0..1.0)).collect();
        let feats = (case.features > 0).then_some((features.as_slice(), case.features));
        let (want, want_saved) = CpuRasterizer.forward(&case.gaussians, &case.camera, &case.settings, feats);
        let (got, got_saved) = raster.forward(&case.gaussians, &case.camera, &case.settings, feats);
        worst_image = worst_image.max(compare_images(case.name, &got, &want, tol.image));

        let d_color: Vec<f32> = (0..pixels * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let d_alpha: Vec<f32> = (0..pixels).map(|_| rng.random_range(-1.0..1.0)).collect();
        let d_feat: Vec<f32> = (0..pixels * case.features).map(|_| rng.random_range(-1.0..1.0)).collect();
        let grads = OutputGrads {
            color: &d_color,
            alpha: case.alpha_grad.then_some(d_alpha.as_slice()),
            features: (case.features > 0).then_some(d_feat.as_slice()),
        };
        let want_g = CpuRasterizer.backward(&case.gaussians, &case.camera, &case.settings, feats, &want_saved, &grads);
        let got_g = raster.backward(&case.gaussians, &case.camera, &case.settings, feats, &got_saved, &grads);
        worst_grad = worst_grad.max(compare_grads(case.name, &got_g, &want_g, tol.grad));
    }
    (worst_image, worst_grad)
}

#[test]
fn the_cpu_backend_conforms_exactly() {
    // The run-time choice wrapping the CPU rasteriser must be the specification itself.
    let (image, grad) = conform(&AnyRasterizer::CPU, Tolerance { image: 0.0, grad: 0.0 });
    assert_eq!((image, grad), (0.0, 0.0));
}

#[test]
fn the_suite_catches_a_wrong_backend() {
    // A backend that renders one SH band too few must fail the suite (it is not vacuous).
    struct DropsABand;
    impl Rasterizer<f32> for DropsABand {
        type Saved = <CpuRasterizer as Rasterizer<f32>>::Saved;
        fn forward(
            &self,
            g: &Gaussians<f32>,
            c: &Camera,
            s: &RenderSettings,
            f: Option<(&[f32], usize)>,
        ) -> (Rendered<f32>, Self::Saved) {
            let degree = s.active_sh_degree.unwrap_or(g.sh_degree).saturating_sub(1);
            CpuRasterizer.forward(g, c, &RenderSettings { active_sh_degree: Some(degree), ..s.clone() }, f)
        }
        fn backward(
            &self,
            g: &Gaussians<f32>,
            c: &Camera,
            s: &RenderSettings,
            f: Option<(&[f32], usize)>,
            saved: &Self::Saved,
            grads: &OutputGrads<f32>,
        ) -> GaussianGrads<f32> {
            CpuRasterizer.backward(g, c, s, f, saved, grads)
        }
    }
    let failed = std::panic::catch_unwind(|| conform(&DropsABand, Tolerance { image: 1e-4, grad: 1e-3 }));
    assert!(failed.is_err(), "a backend rendering the wrong SH degree passed the suite");
}

#[test]
fn the_gpu_backend_conforms() {
    // CI runs this on Mesa's software Vulkan (scripts/test-deps.sh installs it).
    let gpu = Backend::Gpu.rasterizer().expect("a GPU adapter (install mesa-vulkan-drivers for the software one)");
    // Reached on llvmpipe: images 1.9e-6, gradients 1.6e-6 relative (different summation orders).
    let tol = Tolerance { image: 1e-4, grad: 1e-4 };
    let (image, grad) = conform(&gpu, tol);
    eprintln!("gpu vs cpu: worst image difference {image:.2e}, worst relative gradient difference {grad:.2e}");
}
