//! GPU rasteriser benchmark beside the CPU one on the same machine: forward and
//! forward+backward milliseconds per view for random scene-like Gaussians (SH degree 3).
//!
//!   cargo run --release --example bench_gpu_raster -- [--reps N] [--only WxH:COUNT]... [--no-cpu]
//!
//! Columns: the CPU rasteriser; the GPU through the `Rasterizer` trait (uploads the
//! Gaussians and reads the images and gradients back every call, as nodes use it); and the
//! GPU device-resident (Gaussians uploaded once, outputs left on the device, timed to the
//! end of the GPU work), which is what a device-side training step pays. Minimum of the reps.

use std::time::Instant;

use iceg_nodes::raster::gpu::backward;
use iceg_nodes::raster::gpu::forward;
use iceg_nodes::raster::gpu::layout::{GpuGaussians, GpuView};
use iceg_nodes::raster::gpu::rasterizer::GpuRasterizer;
use iceg_nodes::raster::gpu::{buffers, shared};
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderSettings};

fn min_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1));
    let reps: usize = value("--reps").map_or(3, |s| s.parse().expect("--reps N"));
    let with_cpu = !args.iter().any(|a| a == "--no-cpu");
    let mut rows: Vec<(u32, u32, usize)> =
        vec![(256, 256, 10_000), (256, 256, 100_000), (800, 800, 10_000), (800, 800, 100_000)];
    let only: Vec<&String> = args.windows(2).filter(|w| w[0] == "--only").map(|w| &w[1]).collect();
    if !only.is_empty() {
        rows = only
            .iter()
            .map(|o| {
                let (size, count) = o.split_once(':').expect("--only WxH:COUNT");
                let (w, h) = size.split_once('x').expect("--only WxH:COUNT");
                (w.parse().expect("width"), h.parse().expect("height"), count.parse().expect("count"))
            })
            .collect();
    }
    let ctx = shared()?;
    let gpu = GpuRasterizer::new(ctx)?;
    println!(
        "GPU adapter: {}; CPU threads {}; SH degree 3; minimum of {reps}",
        ctx.describe(),
        rayon::current_num_threads()
    );
    println!(
        "| image | Gaussians | CPU fwd ms | CPU fwd+bwd ms | GPU trait fwd ms | GPU trait fwd+bwd ms | GPU resident fwd ms | GPU resident fwd+bwd ms |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let settings = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    for (w, h, n) in rows {
        let cam = camera(w, h, w as f64 * 0.9);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, n, 20.0, 3), 1).map(|v| v as f32);
        let d_color: Vec<f32> = (0..(w * h * 3) as usize).map(|i| ((i % 7) as f32 - 3.0) * 0.01).collect();
        let out = OutputGrads { color: &d_color, alpha: None, features: None };
        let (cpu_f, cpu_fb) = if with_cpu {
            let f = min_ms(reps, || drop(CpuRasterizer.forward(&g, &cam, &settings, None)));
            let fb = min_ms(reps, || {
                let (_, s) = CpuRasterizer.forward(&g, &cam, &settings, None);
                drop(CpuRasterizer.backward(&g, &cam, &settings, None, &s, &out));
            });
            (format!("{f:.1}"), format!("{fb:.1}"))
        } else {
            ("-".into(), "-".into())
        };
        // Warm-up: pipelines and allocations.
        let (_, s) = gpu.forward(&g, &cam, &settings, None);
        drop(gpu.backward(&g, &cam, &settings, None, &s, &out));
        let trait_f = min_ms(reps, || drop(gpu.forward(&g, &cam, &settings, None)));
        let trait_fb = min_ms(reps, || {
            let (_, s) = gpu.forward(&g, &cam, &settings, None);
            drop(gpu.backward(&g, &cam, &settings, None, &s, &out));
        });
        let params = GpuGaussians::upload(ctx, &g);
        let view = GpuView::new(&cam, &settings, 3, g.coeffs_per_channel() as u32, n as u32, 0);
        let d = buffers::upload(ctx, "d_color", &d_color);
        let res_f = min_ms(reps, || {
            let r = forward::forward(ctx, &params, &view, None).expect("GPU forward");
            ctx.wait().expect("GPU work finishes");
            drop(r);
        });
        let res_fb = min_ms(reps, || {
            let (_, saved) = forward::forward(ctx, &params, &view, None).expect("GPU forward");
            let grads = backward::backward(ctx, &params, &saved, &d, None, None).expect("GPU backward");
            ctx.wait().expect("GPU work finishes");
            drop(grads);
        });
        println!("| {w}x{h} | {n} | {cpu_f} | {cpu_fb} | {trait_f:.1} | {trait_fb:.1} | {res_f:.1} | {res_fb:.1} |");
    }
    Ok(())
}
