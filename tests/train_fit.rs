//! The trainer on the CPU rasteriser: fine-tuning a tiny synthetic scene, training one
//! from scratch with densification, and determinism. Small images so this stays fast.

use iceg_nodes::Artifact;
use iceg_nodes::artifact::Image;
use iceg_nodes::camera::Camera;
use iceg_nodes::node::NoProgress;
use iceg_nodes::raster::cpu::CpuRasterizer;
use iceg_nodes::raster::{Rasterizer, RenderSettings};
use iceg_nodes::splat::Gaussians;
use iceg_nodes::train::adam::Group;
use iceg_nodes::train::densify::DensifyConfig;
use iceg_nodes::train::loss::GsLoss;
use iceg_nodes::train::trainer::{TrainConfig, TrainView, evaluate, scene_extent, train};
use rand::{Rng, SeedableRng};

const SIZE: u32 = 40;

fn cameras(n: usize) -> Vec<Camera> {
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            let eye = [3.0 * a.cos(), 0.8 * (i % 2) as f64 - 0.4, 3.0 * a.sin()];
            Camera::look_at(eye, [0.0; 3], [0.0, -1.0, 0.0], SIZE, SIZE, 0.9).unwrap()
        })
        .collect()
}

/// 20 Gaussians in a ball of radius 0.6, SH degree 1.
fn random_scene(seed: u64) -> Gaussians<f32> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let n = 20;
    let mut means = Vec::new();
    while means.len() < n {
        let p: [f32; 3] = [0, 1, 2].map(|_| rng.random_range(-0.6..0.6));
        if p.iter().map(|v| v * v).sum::<f32>() < 0.36 {
            means.push(p);
        }
    }
    Gaussians {
        sh_degree: 1,
        means,
        log_scales: (0..n).map(|_| [0, 1, 2].map(|_| rng.random_range(-2.6f32..-1.6))).collect(),
        rotations: (0..n).map(|_| [0, 1, 2, 3].map(|_| rng.random_range(-1.0f32..1.0))).collect(),
        opacity_logits: (0..n).map(|_| rng.random_range(0.0f32..3.0)).collect(),
        sh: (0..n * 12)
            .map(|j| if j % 12 < 3 { rng.random_range(-1.5f32..1.5) } else { rng.random_range(-0.2f32..0.2) })
            .collect(),
    }
}

fn render_targets(g: &Gaussians<f32>, cams: &[Camera], bg: [f64; 3]) -> Vec<Image> {
    let rs = RenderSettings { background: bg, active_sh_degree: None };
    cams.iter()
        .map(|c| {
            let (r, _) = CpuRasterizer.forward(g, c, &rs, None);
            Image { width: SIZE, height: SIZE, channels: 3, data: r.color }
        })
        .collect()
}

fn views<'a>(cams: &'a [Camera], targets: &'a [Image]) -> Vec<TrainView<'a>> {
    cams.iter().zip(targets).map(|(c, t)| TrainView { camera: c, target: t, mask: None, alpha: None }).collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn perturbed_colours(truth: &Gaussians<f32>) -> Gaussians<f32> {
    let mut g = truth.clone();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(99);
    for (j, v) in g.sh.iter_mut().enumerate() {
        if j % 12 < 3 {
            *v = rng.random_range(-1.5..1.5);
        }
    }
    g
}

fn colour_only(iters: u64, seed: u64, cams: &[Camera]) -> TrainConfig {
    let mut cfg = TrainConfig::new(iters, seed, scene_extent(cams));
    cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity];
    cfg.adam.lr.sh_dc = 0.02;
    cfg.adam.lr.sh_rest = 0.002;
    cfg.sh_degree_interval = 0;
    cfg
}

#[test]
fn fine_tune_with_frozen_geometry_recovers_colours() {
    let truth = random_scene(1);
    let cams = cameras(8);
    let targets = render_targets(&truth, &cams, [0.0; 3]);
    let vs = views(&cams, &targets);
    let mut g = perturbed_colours(&truth);
    let before = mean(&evaluate(&CpuRasterizer, &g, &vs, [0.0; 3]).unwrap());
    let summary =
        train(&CpuRasterizer, &mut g, &vs, &GsLoss::default(), &colour_only(400, 3, &cams), &NoProgress).unwrap();
    let after = mean(&evaluate(&CpuRasterizer, &g, &vs, [0.0; 3]).unwrap());
    assert!(before < 26.0, "perturbed start is already close: {before:.2} dB");
    assert!(after > 35.0 && after > before + 15.0, "PSNR {before:.2} -> {after:.2} dB");
    assert!(summary.train_psnr > before + 10.0, "{summary:?}");
    assert_eq!(g.means, truth.means);
    assert_eq!(g.log_scales, truth.log_scales);
    assert_eq!(g.rotations, truth.rotations);
    assert_eq!(g.opacity_logits, truth.opacity_logits);
}

#[test]
fn training_is_deterministic_per_seed() {
    let truth = random_scene(2);
    let cams = cameras(8);
    let targets = render_targets(&truth, &cams, [0.0; 3]);
    let vs = views(&cams, &targets);
    let start = perturbed_colours(&truth);
    let run = |seed: u64| {
        let mut g = start.clone();
        let mut cfg = TrainConfig::new(40, seed, scene_extent(&cams));
        cfg.densify = Some(DensifyConfig { from_step: 5, interval: 10, grad_threshold: 1e-5, ..Default::default() });
        train(&CpuRasterizer, &mut g, &vs, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        Artifact::Splat(g).to_bytes()
    };
    let a = run(5);
    assert_eq!(a, run(5), "same seed, different bytes");
    assert_ne!(a, run(6));
}

#[test]
fn from_scratch_with_densification_grows_and_fits() {
    let truth = random_scene(3);
    let cams = cameras(8);
    let bg = [1.0, 1.0, 1.0];
    let targets = render_targets(&truth, &cams, bg);
    let vs = views(&cams, &targets);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
    let mut g = iceg_nodes::train::init::random_in_cube(60, [0.0; 3], 0.7, 1, &mut rng).unwrap();
    let start_count = g.len();
    let before = mean(&evaluate(&CpuRasterizer, &g, &vs, bg).unwrap());
    let mut cfg = TrainConfig::new(600, 1, scene_extent(&cams));
    cfg.background = bg;
    cfg.sh_degree_interval = 200;
    cfg.densify = Some(DensifyConfig {
        from_step: 50,
        until_step: 450,
        interval: 50,
        opacity_reset_interval: 300,
        max_gaussians: 400,
        ..Default::default()
    });
    let s = train(&CpuRasterizer, &mut g, &vs, &GsLoss::default(), &cfg, &NoProgress).unwrap();
    let after = mean(&evaluate(&CpuRasterizer, &g, &vs, bg).unwrap());
    g.check_shapes().unwrap();
    assert!(s.cloned + s.split > 0, "nothing densified: {s:?}");
    assert!(g.len() != start_count && g.len() <= 400, "{} Gaussians", g.len());
    assert!(after > 30.0 && after > before + 10.0, "PSNR {before:.2} -> {after:.2} dB ({s:?})");
}
