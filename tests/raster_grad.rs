//! The CPU backward against central finite differences of the f64 forward.
//!
//! Tolerance: |analytic - fd| <= 1e-6 * max(1, |analytic|, |fd|) per raw parameter.
//! With h = 1e-6 in f64 the truncation error is ~h^2 * third derivative (~1e-10) and the
//! rounding error ~1e-16 * |loss| / h (~1e-9), so 1e-6 leaves room only for real bugs (observed worst: 4e-8).
//! The forward is piecewise smooth: alpha < 1/255 skips, the 0.99 cap, the transmittance
//! stop, the integer screen radius and the J clamp switch at thresholds. A step straddling one
//! gives a jump, so the test scenes are seeded and checked to sit away from all of them: a
//! straddle would show up as a huge mismatch on one parameter, and the test prints which.

use iceg_nodes::camera::Camera;
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderSettings, Rendered};
use iceg_nodes::splat::Gaussians;

/// SplitMix64, for loss weights.
struct Mix(u64);
impl Mix {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

struct Loss {
    color: Vec<f64>,
    alpha: Vec<f64>,
    features: Vec<f64>,
}

impl Loss {
    fn eval(&self, r: &Rendered<f64>) -> f64 {
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        dot(&self.color, &r.color)
            + dot(&self.alpha, &r.alpha)
            + r.features.as_ref().map_or(0.0, |f| dot(&self.features, f))
    }
}

/// Every raw parameter as (what, Gaussian index, value), in the order of `flat_grads`.
fn params_mut(g: &mut Gaussians<f64>) -> Vec<(&'static str, usize, &mut f64)> {
    let per = (g.sh.len() / g.means.len().max(1)).max(1);
    let mut out: Vec<(&'static str, usize, &mut f64)> = Vec::new();
    for (i, v) in g.means.iter_mut().enumerate() {
        out.extend(v.iter_mut().map(|x| ("mean", i, x)));
    }
    for (i, v) in g.log_scales.iter_mut().enumerate() {
        out.extend(v.iter_mut().map(|x| ("log_scale", i, x)));
    }
    for (i, v) in g.rotations.iter_mut().enumerate() {
        out.extend(v.iter_mut().map(|x| ("rotation", i, x)));
    }
    for (i, x) in g.opacity_logits.iter_mut().enumerate() {
        out.push(("opacity_logit", i, x));
    }
    for (j, x) in g.sh.iter_mut().enumerate() {
        out.push(("sh", j / per, x));
    }
    out
}

fn flat_grads(g: &Gaussians<f64>) -> Vec<f64> {
    let mut out: Vec<f64> = g.means.as_flattened().to_vec();
    out.extend_from_slice(g.log_scales.as_flattened());
    out.extend_from_slice(g.rotations.as_flattened());
    out.extend_from_slice(&g.opacity_logits);
    out.extend_from_slice(&g.sh);
    out
}

/// Compares analytic and finite-difference gradients of a random linear loss.
fn check(
    name: &str,
    g: &Gaussians<f64>,
    cam: &Camera,
    settings: &RenderSettings,
    features: Option<(&[f64], usize)>,
    seed: u64,
) {
    let rast = CpuRasterizer;
    let (img, saved) = rast.forward(g, cam, settings, features);
    let mut mix = Mix(seed);
    let ch = features.map_or(0, |(_, c)| c);
    let loss = Loss {
        color: (0..img.color.len()).map(|_| mix.next()).collect(),
        alpha: (0..img.alpha.len()).map(|_| mix.next()).collect(),
        features: (0..img.alpha.len() * ch).map(|_| mix.next()).collect(),
    };
    let out_grads =
        OutputGrads { color: &loss.color, alpha: Some(&loss.alpha), features: features.map(|_| &loss.features[..]) };
    let grads = rast.backward(g, cam, settings, features, &saved, &out_grads);
    let analytic = flat_grads(&grads.params);
    let h = 1e-6;
    let mut probe = g.clone();
    let labels: Vec<(&str, usize)> = params_mut(&mut probe).into_iter().map(|(w, i, _)| (w, i)).collect();
    let mut worst = 0.0f64;
    let mut nonzero = 0;
    for (k, &(what, idx)) in labels.iter().enumerate() {
        let eval = |delta: f64| {
            let mut p = g.clone();
            *params_mut(&mut p)[k].2 += delta;
            loss.eval(&rast.forward(&p, cam, settings, features).0)
        };
        let fd = (eval(h) - eval(-h)) / (2.0 * h);
        let an = analytic[k];
        let err = (an - fd).abs() / an.abs().max(fd.abs()).max(1.0);
        assert!(err <= 1e-6, "{name}: {what} of Gaussian {idx} (param {k}): analytic {an} vs fd {fd}");
        worst = worst.max(err);
        if an.abs() > 1e-6 {
            nonzero += 1;
        }
    }
    // Nearly every parameter that can matter must, or the comparison checks nothing.
    let visible = saved.visible.iter().filter(|&&v| v).count();
    let active = settings.sh_degree(g.sh_degree);
    let expected = visible * (11 + 3 * iceg_nodes::splat::sh_coeffs(active));
    assert!(nonzero * 10 >= expected * 9, "{name}: only {nonzero} of {expected} gradients are non-zero");
    // Feature gradients (linear in the features).
    if let (Some((f, c)), Some(fg)) = (features, grads.features.as_ref()) {
        for k in 0..f.len() {
            let mut f2 = f.to_vec();
            f2[k] += h;
            let lp = loss.eval(&rast.forward(g, cam, settings, Some((&f2, c))).0);
            f2[k] -= 2.0 * h;
            let lm = loss.eval(&rast.forward(g, cam, settings, Some((&f2, c))).0);
            let fd = (lp - lm) / (2.0 * h);
            assert!((fd - fg[k]).abs() <= 1e-6 * fd.abs().max(1.0), "{name}: feature {k}: {} vs fd {fd}", fg[k]);
        }
    }
    eprintln!("{name}: {} params, {nonzero} non-zero, worst relative error {worst:.2e}", labels.len());
}

fn small_spec(count: usize, sh_degree: u32) -> SceneSpec {
    SceneSpec {
        count,
        sh_degree,
        depth: (2.0, 4.0),
        spread: 0.8,
        scale: (0.08, 0.3),
        anisotropy: 2.0,
        opacity_logit: (-1.0, 2.0),
        sh_rest: 0.3,
    }
}

fn settings(background: [f64; 3], active_sh_degree: Option<u32>) -> RenderSettings {
    RenderSettings { background, active_sh_degree }
}

#[test]
fn gradients_match_finite_differences_for_sh_degrees_0_to_3() {
    let cam = camera(32, 24, 30.0);
    for (degree, seed) in [(0u32, 1u64), (1, 2), (2, 3), (3, 4)] {
        let g = random_gaussians(&cam, &small_spec(6, degree), seed);
        check(&format!("sh{degree} seed{seed}"), &g, &cam, &settings([0.2, 0.5, 0.9], None), None, seed);
    }
}

#[test]
fn gradients_match_with_features_and_limited_sh_degree() {
    let cam = camera(32, 24, 30.0);
    let g = random_gaussians(&cam, &small_spec(5, 3), 11);
    let mut mix = Mix(99);
    let feats: Vec<f64> = (0..g.len() * 2).map(|_| mix.next()).collect();
    check("features sh3->1", &g, &cam, &settings([1.0, 0.0, 0.3], Some(1)), Some((&feats, 2)), 12);
}

#[test]
fn gradients_match_for_hard_cases() {
    let cam = camera(32, 24, 30.0);
    let mut g = random_gaussians(&cam, &small_spec(6, 1), 21);
    // Partly off-screen on the right, far enough out that x/z is clamped for J.
    g.means[0] = [0.8 * 3.0, 0.1, 3.0];
    g.log_scales[0] = [0.5f64.ln(), 0.3f64.ln(), 0.4f64.ln()];
    // Off the top edge, not clamped.
    g.means[1] = [0.0, -0.45 * 2.5, 2.5];
    // Behind the camera: must be invisible with zero gradient.
    g.means[2] = [0.0, 0.0, -1.0];
    // Nearly degenerate: very flat.
    g.log_scales[3] = [0.3f64.ln(), 1e-4f64.ln(), 0.2f64.ln()];
    // Overlapping pair at nearly the same place.
    g.means[5] = [g.means[4][0] + 0.02, g.means[4][1] - 0.01, g.means[4][2] + 0.3];
    let s = settings([0.1, 0.2, 0.3], None);
    let (_, saved) = CpuRasterizer.forward(&g, &cam, &s, None);
    assert!(!saved.visible[2], "Gaussian behind the camera was projected");
    assert!(saved.visible[0] && saved.visible[1] && saved.visible[3]);
    check("hard cases", &g, &cam, &s, None, 22);
}

#[test]
fn opaque_stack_exercises_the_alpha_cap_and_transmittance_stop() {
    let cam = camera(32, 24, 30.0);
    let mut spec = small_spec(8, 0);
    spec.opacity_logit = (3.0, 8.0); // opacity up to 0.9997: capped centres
    spec.spread = 0.3;
    spec.scale = (0.2, 0.4);
    let g = random_gaussians(&cam, &spec, 31);
    let s = RenderSettings::default();
    let (img, saved) = CpuRasterizer.forward(&g, &cam, &s, None);
    // Precondition: some pixel is saturated (stop reached), otherwise this case is vacuous.
    assert!(img.alpha.iter().any(|&a| a > 1.0 - 1e-3), "no pixel reached the transmittance stop");
    assert!(saved.visible.iter().all(|&v| v));
    check("opaque stack", &g, &cam, &s, None, 32);
}

#[test]
fn backward_is_deterministic_and_f32_agrees_with_f64() {
    let cam = camera(64, 48, 60.0);
    let spec = SceneSpec::covering(&cam, 300, 8.0, 3);
    let g64 = random_gaussians(&cam, &spec, 41);
    let g32 = g64.map(|v| v as f32);
    let s = settings([0.3, 0.3, 0.3], None);
    let rast = CpuRasterizer;
    let (i64_, s64) = rast.forward(&g64, &cam, &s, None);
    let (i32_, s32) = rast.forward(&g32, &cam, &s, None);
    let max_diff = i64_.color.iter().zip(&i32_.color).map(|(a, b)| (a - *b as f64).abs()).fold(0.0, f64::max);
    assert!(max_diff < 1e-3, "f32 and f64 renders differ by {max_diff}");
    let v64: Vec<f64> = (0..i64_.color.len()).map(|i| ((i * 7919) % 13) as f64 / 13.0 - 0.5).collect();
    let v32: Vec<f32> = v64.iter().map(|&v| v as f32).collect();
    let b64 = rast.backward(&g64, &cam, &s, None, &s64, &OutputGrads { color: &v64, alpha: None, features: None });
    let run32 = || rast.backward(&g32, &cam, &s, None, &s32, &OutputGrads { color: &v32, alpha: None, features: None });
    let b32 = run32();
    let again = run32();
    let to64 = |b: &iceg_nodes::raster::GaussianGrads<f32>| flat_grads(&b.params.map(|v| v as f64));
    assert_eq!(to64(&b32), to64(&again), "backward is not deterministic");
    let (a, b) = (flat_grads(&b64.params), to64(&b32));
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = a.iter().zip(&b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff < 1e-3 * scale, "f32 gradients differ from f64 by {diff} (scale {scale})");
}
