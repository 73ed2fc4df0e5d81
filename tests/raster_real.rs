//! The rasteriser on real trained splats from ../shared/data (see its SOURCES.md).

use iceg_nodes::camera::{OrbitSpec, orbit_cameras};
use iceg_nodes::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderSettings};
use iceg_nodes::splat;
mod support;
use support::data_dir;

/// Centre of a scene's bounding box and its largest side, to frame orbit cameras.
fn framing(g: &splat::Gaussians) -> ([f64; 3], f64) {
    let b = g.bounds().expect("non-empty scene");
    let center = [0, 1, 2].map(|a| (b.min[a] as f64 + b.max[a] as f64) / 2.0);
    let radius = (0..3).map(|a| (b.max[a] - b.min[a]) as f64).fold(0.0, f64::max);
    (center, radius)
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn real_scene_renders_finite_covering_images_and_f32_matches_f64() {
    let path = data_dir().join("fruit_drops/fruit_drops_minimal.ply");
    let (g, _) = splat::read(&path).unwrap_or_else(|e| panic!("{e:#}"));
    let (center, radius) = framing(&g);
    let spec = OrbitSpec {
        center,
        up: [0.0, -1.0, 0.0],
        distance: radius * 1.5,
        count: 3,
        elevation_deg: 10.0,
        elevation_max_deg: None,
        start_azimuth_deg: 0.0,
        width: 96,
        height: 64,
        fov_x: 1.0,
    };
    let settings = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    let g64 = g.map(f64::from);
    let mut covered_views = 0;
    for cam in orbit_cameras(&spec).unwrap() {
        let (img, saved) = CpuRasterizer.forward(&g, &cam, &settings, None);
        assert!(img.color.iter().all(|v| v.is_finite()) && img.alpha.iter().all(|v| (0.0..=1.0).contains(v)));
        if img.alpha.iter().filter(|&&a| a > 0.1).count() > img.alpha.len() / 20 {
            covered_views += 1;
        }
        let (ref64, _) = CpuRasterizer.forward(&g64, &cam, &settings, None);
        let mse = img.color.iter().zip(&ref64.color).map(|(a, b)| (*a as f64 - b).powi(2)).sum::<f64>()
            / img.color.len() as f64;
        let psnr = 10.0 * (1.0 / mse.max(1e-20)).log10();
        assert!(psnr > 60.0, "f32 vs f64 render PSNR {psnr:.1} dB");
        let v: Vec<f32> = img.color.iter().map(|c| c - 0.5).collect();
        let grads = CpuRasterizer.backward(
            &g,
            &cam,
            &settings,
            None,
            &saved,
            &OutputGrads { color: &v, alpha: None, features: None },
        );
        assert!(grads.params.means.as_flattened().iter().all(|v| v.is_finite()));
        assert!(grads.params.sh.iter().all(|v| v.is_finite()));
    }
    assert!(covered_views >= 2, "only {covered_views} of 3 orbit views show the scene");
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn the_gpu_renders_real_splats_as_the_cpu_does() {
    // Real splats have many Gaussians sitting on the alpha >= 1/255 and transmittance
    // thresholds; one ulp of a device's exp can flip such a pixel, so a few pixels may differ
    // (lego 800x800: 3 of 640,000); everywhere else the bound is the conformance suite's 1e-4.
    let gpu =
        iceg_nodes::raster::backend::Backend::Gpu.rasterizer().expect("a GPU adapter (Mesa's software Vulkan in CI)");
    for name in ["biker.spz", "guitar.compressed.ply", "lod3_tile_0.ply"] {
        let (g, _) = splat::read(&data_dir().join("splats").join(name)).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let (center, radius) = framing(&g);
        let spec = OrbitSpec {
            center,
            up: [0.0, -1.0, 0.0],
            distance: radius * 1.2,
            count: 2,
            elevation_deg: 15.0,
            elevation_max_deg: None,
            start_azimuth_deg: 30.0,
            width: 160,
            height: 120,
            fov_x: 1.0,
        };
        let settings = RenderSettings { background: [0.2, 0.4, 0.6], active_sh_degree: None };
        for cam in orbit_cameras(&spec).unwrap() {
            let (want, _) = CpuRasterizer.forward(&g, &cam, &settings, None);
            let (got, _) = gpu.forward(&g, &cam, &settings, None);
            let per_pixel: Vec<f32> = want
                .color
                .chunks_exact(3)
                .zip(got.color.chunks_exact(3))
                .map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max))
                .collect();
            let off = per_pixel.iter().filter(|&&d| d > 1e-4).count();
            let worst = per_pixel.iter().fold(0.0f32, |a, &d| a.max(d));
            eprintln!(
                "{name}: {} Gaussians, {off} of {} pixels over 1e-4 (worst {worst:.1e})",
                g.len(),
                per_pixel.len()
            );
            assert!(off * 1000 <= per_pixel.len(), "{name}: {off} pixels differ by more than 1e-4");
            assert!(worst < 0.05, "{name}: a pixel differs by {worst}");
        }
    }
}
