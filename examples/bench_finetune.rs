//! Colour fine-tune speed: milliseconds per step with the full rasteriser against the
//! replayed blend-weight cache (geometry frozen), on a real splat seen by orbit cameras.
//!
//!   cargo run --release --example bench_finetune -- [SPLAT] [SIZE] [VIEWS] [STEPS]
//!
//! SPLAT defaults to $ICEG_SHARED_DATA/splats/guitar.compressed.ply. Targets are the splat's
//! own renders with hue rotated, so the loss has something to do.

use std::path::PathBuf;

use iceg_nodes::artifact::{Image, View};
use iceg_nodes::camera::orbit::{Bounds, OrbitSpec, fit_distance, orbit_cameras};
use iceg_nodes::edit::finetune::{FinetuneOptions, finetune};
use iceg_nodes::imaging::hsv::{hsv_to_rgb, rgb_to_hsv};
use iceg_nodes::node::NoProgress;
use iceg_nodes::raster::{CpuRasterizer, Rasterizer, RenderSettings};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let data = std::env::var_os("ICEG_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| "/work/shared/data".into());
    let path = args.first().map(PathBuf::from).unwrap_or_else(|| data.join("splats/guitar.compressed.ply"));
    let size: u32 = args.get(1).map_or(160, |s| s.parse().expect("SIZE"));
    let count: usize = args.get(2).map_or(8, |s| s.parse().expect("VIEWS"));
    let steps: u64 = args.get(3).map_or(40, |s| s.parse().expect("STEPS"));
    let (g, _) = iceg_nodes::splat::io::read(&path).expect("splat loads");
    let b = Bounds::from_points_trimmed(&g.means, 0.02).expect("bounds");
    let fov = 0.8;
    let spec = OrbitSpec {
        center: b.center(),
        up: [0.0, -1.0, 0.0],
        distance: fit_distance(b.radius(), size, size, fov),
        count,
        elevation_deg: 20.0,
        elevation_max_deg: None,
        start_azimuth_deg: 0.0,
        width: size,
        height: size,
        fov_x: fov,
    };
    let views: Vec<View> = orbit_cameras(&spec)
        .expect("cameras")
        .into_iter()
        .enumerate()
        .map(|(i, camera)| {
            let (r, _) = CpuRasterizer.forward(&g, &camera, &RenderSettings::default(), None);
            let data = r
                .color
                .chunks_exact(3)
                .flat_map(|p| {
                    let [h, s, v] = rgb_to_hsv([p[0].clamp(0.0, 1.0), p[1].clamp(0.0, 1.0), p[2].clamp(0.0, 1.0)]);
                    hsv_to_rgb([h + 0.3, s, v])
                })
                .collect();
            View {
                name: format!("v{i}"),
                camera,
                image: Some(Image { width: size, height: size, channels: 3, data }),
                mask: None,
            }
        })
        .collect();
    println!(
        "{}: {} Gaussians, {count} views of {size}x{size}, {steps} steps, {} threads",
        path.display(),
        g.len(),
        rayon::current_num_threads()
    );
    for cache in [false, true] {
        let opts = FinetuneOptions {
            iters: steps,
            seed: 0,
            lambda: 0.2,
            lr_scale: 1.0,
            background: [0.0; 3],
            freeze_geometry: true,
            cache,
            cache_limit_bytes: 8 << 30,
            raster: iceg_nodes::raster::backend::AnyRasterizer::CPU,
        };
        let r = finetune(&g, &views, None, &opts, &NoProgress).expect("fine-tune runs");
        let m = &r.metrics;
        println!(
            "{:<7} {:>8.1} ms/step   setup {:>6.2} s   loss {:.4}   psnr {:.2}",
            m["rasterizer"].as_str().unwrap(),
            m["ms_per_step"].as_f64().unwrap(),
            m["setup_seconds"].as_f64().unwrap(),
            m["loss"].as_f64().unwrap(),
            m["train_psnr"].as_f64().unwrap()
        );
    }
}
