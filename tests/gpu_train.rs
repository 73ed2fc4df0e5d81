//! Training on the GPU (the device-resident loop, `train::device`) against the CPU trainer:
//! the same schedule on a small scene must reach the same PSNR within 0.2 dB, with and
//! without density control. CI runs it on Mesa's software Vulkan.

use iceg_nodes::artifact::Image;
use iceg_nodes::camera::Camera;
use iceg_nodes::node::NoProgress;
use iceg_nodes::raster::backend::{AnyRasterizer, Backend};
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use iceg_nodes::splat::Gaussians;
use iceg_nodes::train::densify::DensifyConfig;
use iceg_nodes::train::device::train_on_device;
use iceg_nodes::train::loss::GsLoss;
use iceg_nodes::train::trainer::{self, TrainConfig, TrainView};
use rand::{Rng, SeedableRng};

struct Setup {
    start: Gaussians<f32>,
    cameras: Vec<Camera>,
    targets: Vec<Image>,
    alphas: Vec<Image>,
}

/// A random scene seen from five cameras around it, and a start with its colours, opacities
/// and positions disturbed.
fn setup() -> Setup {
    let base = camera(48, 48, 50.0);
    let truth = random_gaussians(&base, &SceneSpec::covering(&base, 400, 4.0, 1), 3).map(|v| v as f32);
    let cameras: Vec<Camera> = (0..5)
        .map(|i| {
            let a = (i as f64 - 2.0) * 0.25;
            Camera::look_at([4.0 * a.sin(), 0.3, 4.0 - 4.0 * a.cos()], [0.0, 0.0, 4.0], [0.0, -1.0, 0.0], 48, 48, 0.9)
                .expect("a valid pose")
        })
        .collect();
    let settings = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    let (targets, alphas) = cameras
        .iter()
        .map(|c| {
            let (r, _) = CpuRasterizer.forward(&truth, c, &settings, None);
            (
                Image { width: 48, height: 48, channels: 3, data: r.color },
                Image { width: 48, height: 48, channels: 1, data: r.alpha },
            )
        })
        .unzip();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
    let mut start = truth.clone();
    start.sh.iter_mut().for_each(|v| *v += rng.random_range(-0.6..0.6));
    start.opacity_logits.iter_mut().for_each(|v| *v += rng.random_range(-1.0..1.0));
    start.means.iter_mut().for_each(|m| m.iter_mut().for_each(|v| *v += rng.random_range(-0.03..0.03)));
    Setup { start, cameras, targets, alphas }
}

fn mean_psnr(g: &Gaussians<f32>, views: &[TrainView]) -> f64 {
    let p = trainer::evaluate(&CpuRasterizer, g, views, [0.0; 3]).expect("evaluates");
    p.iter().sum::<f64>() / p.len() as f64
}

/// Trains the same start on both; asserts the CPU run gained at least `gain` dB.
fn compare(cfg: &TrainConfig, gain: f64) -> (f64, f64, usize, usize) {
    let s = setup();
    let views: Vec<TrainView> = s
        .cameras
        .iter()
        .zip(s.targets.iter().zip(&s.alphas))
        .map(|(c, (t, a))| TrainView { camera: c, target: t, mask: None, alpha: Some(a) })
        .collect();
    let gpu = match Backend::Gpu.rasterizer().expect("a GPU adapter (install mesa-vulkan-drivers)") {
        AnyRasterizer::Gpu(g) => g,
        AnyRasterizer::Cpu(_) => unreachable!("backend gpu gives the GPU"),
    };
    let before = mean_psnr(&s.start, &views);
    let mut on_cpu = s.start.clone();
    trainer::train(&CpuRasterizer, &mut on_cpu, &views, &GsLoss { lambda: 0.2 }, cfg, &NoProgress).expect("CPU trains");
    let mut on_gpu = s.start.clone();
    let summary = train_on_device(&gpu, &mut on_gpu, &views, 0.2, cfg, &NoProgress).expect("GPU trains");
    assert_eq!(summary.gaussians, on_gpu.len());
    let (cpu, gpu) = (mean_psnr(&on_cpu, &views), mean_psnr(&on_gpu, &views));
    eprintln!(
        "PSNR {before:.2} dB -> CPU {cpu:.2} dB, GPU {gpu:.2} dB; Gaussians CPU {}, GPU {}",
        on_cpu.len(),
        on_gpu.len()
    );
    assert!(cpu > before + gain, "the CPU run learned ({before:.2} -> {cpu:.2} dB)");
    (cpu, gpu, on_cpu.len(), on_gpu.len())
}

#[test]
fn gpu_training_reaches_the_cpu_psnr() {
    let mut cfg = TrainConfig::new(300, 1, 1.0);
    cfg.sh_degree_interval = 100;
    // Targets re-composited on a random background each step (on the device for the GPU).
    cfg.random_background = true;
    let (cpu, gpu, _, _) = compare(&cfg, 3.0);
    assert!((cpu - gpu).abs() <= 0.2, "CPU {cpu:.3} dB vs GPU {gpu:.3} dB");
}

#[test]
fn gpu_training_with_density_control_reaches_the_cpu_psnr() {
    let mut cfg = TrainConfig::new(400, 2, 1.0);
    cfg.densify = Some(DensifyConfig { from_step: 100, interval: 100, until_step: 350, ..Default::default() });
    cfg.opacity_reg = 0.01;
    // Splitting and cloning this early on five views learns less (observed 20.2 -> 21.6 dB).
    let (cpu, gpu, n_cpu, n_gpu) = compare(&cfg, 1.0);
    assert!((cpu - gpu).abs() <= 0.2, "CPU {cpu:.3} dB vs GPU {gpu:.3} dB");
    assert!(
        n_cpu != 400 && n_gpu != 400,
        "density control changed the Gaussians ({n_cpu} on the CPU, {n_gpu} on the GPU)"
    );
}
