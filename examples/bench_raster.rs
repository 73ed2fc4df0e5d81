//! Raster benchmark: forward and forward+backward milliseconds per view for random
//! scene-like Gaussians, and the blend evaluations per second that means.
//!
//!   cargo run --release --example bench_raster -- [--quick] [--reps N] [--threads N]
//!
//! "walked" counts, per pixel, the tile-list entries visited up to its last contributor
//! (the work a GPU rasteriser does); "evaluated" counts the (pixel, Gaussian) pairs inside
//! the Gaussian's alpha >= 1/255 box, which is what the CPU loop actually computes.

use std::time::Instant;

use iceg_nodes::raster::composite::eval_alpha;
use iceg_nodes::raster::consts::TRANSMITTANCE_MIN;
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, CpuSaved, OutputGrads, Rasterizer, RenderSettings};

const OVERDRAW: f64 = 20.0;

/// (pixel, Gaussian) evaluations the forward performs: the same walk as
/// `composite::forward_tile`, counting the pairs inside each Gaussian's pixel box.
fn evaluated(saved: &CpuSaved<f32>, width: u32, height: u32) -> u64 {
    let bins = &saved.bins;
    let mut total = 0u64;
    for ty in 0..bins.tiles_y {
        for tx in 0..bins.tiles_x {
            let list = bins.tile((ty * bins.tiles_x + tx) as usize);
            for y in ty * 16..(ty * 16 + 16).min(height) {
                for x in tx * 16..(tx * 16 + 16).min(width) {
                    let mut t = 1.0f32;
                    for &id in list {
                        let s = &saved.splats[id as usize];
                        let b = s.pixel_box;
                        if !((b[0]..=b[1]).contains(&(x as i32)) && (b[2]..=b[3]).contains(&(y as i32))) {
                            continue;
                        }
                        total += 1;
                        if let Some((alpha, ..)) = eval_alpha(s, x as f32 + 0.5, y as f32 + 0.5) {
                            let next = t * (1.0 - alpha);
                            if next < TRANSMITTANCE_MIN as f32 {
                                break;
                            }
                            t = next;
                        }
                    }
                }
            }
        }
    }
    total
}

/// Process CPU time (all threads) in ms, from /proc/self/stat (10 ms ticks): on a shared
/// machine this is the honest figure, wall time includes waiting for a core.
fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = after.split_whitespace().map(|v| v.parse().unwrap_or(0.0)).collect();
    if f.len() < 13 { f64::NAN } else { (f[11] + f[12]) * 10.0 }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(|s| s.parse::<usize>().expect("a number"))
    };
    let quick = args.iter().any(|a| a == "--quick");
    let reps = value("--reps").unwrap_or(if quick { 1 } else { 3 });
    if let Some(t) = value("--threads") {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().unwrap();
    }
    let sizes: &[u32] = if quick { &[256] } else { &[256, 800] };
    let counts: &[usize] = if quick { &[10_000, 100_000] } else { &[10_000, 100_000, 1_000_000] };
    println!("threads {}, overdraw {OVERDRAW}, SH degree 3, median of {reps}", rayon::current_num_threads());
    println!(
        "| image | Gaussians | fwd wall ms | fwd+bwd wall ms | fwd CPU ms | fwd+bwd CPU ms | pairs | walked M | evaluated M | fwd Meval/CPU-s (walked) | (evaluated) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let settings = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    for &size in sizes {
        let cam = camera(size, size, size as f64 * 0.9);
        for &n in counts {
            let g = random_gaussians(&cam, &SceneSpec::covering(&cam, n, OVERDRAW, 3), 1).map(|v| v as f32);
            let v_color: Vec<f32> = (0..(size * size * 3) as usize).map(|i| ((i % 7) as f32 - 3.0) * 1e-3).collect();
            let (mut fwd, mut both, mut fwd_cpu, mut both_cpu) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            let mut stats = None;
            for _ in 0..reps {
                let (t0, c0) = (Instant::now(), cpu_ms());
                let (img, saved) = CpuRasterizer.forward(&g, &cam, &settings, None);
                let (t1, c1) = (Instant::now(), cpu_ms());
                let grads = OutputGrads { color: &v_color, alpha: None, features: None };
                let out = CpuRasterizer.backward(&g, &cam, &settings, None, &saved, &grads);
                let (t2, c2) = (Instant::now(), cpu_ms());
                fwd_cpu.push(c1 - c0);
                both_cpu.push(c2 - c0);
                std::hint::black_box((&img.color, &out.params.means));
                fwd.push((t1 - t0).as_secs_f64() * 1e3);
                both.push((t2 - t0).as_secs_f64() * 1e3);
                stats.get_or_insert_with(|| {
                    let walked: u64 = saved.last.iter().map(|&l| l as u64).sum();
                    (saved.pair_count(), walked, evaluated(&saved, size, size))
                });
            }
            let (pairs, walked, eval) = stats.unwrap();
            let (f, b, fc, bc) = (median(fwd), median(both), median(fwd_cpu), median(both_cpu));
            println!(
                "| {size}x{size} | {n} | {f:.1} | {b:.1} | {fc:.0} | {bc:.0} | {pairs} | {:.1} | {:.1} | {:.0} | {:.0} |",
                walked as f64 / 1e6,
                eval as f64 / 1e6,
                walked as f64 / fc / 1e3,
                eval as f64 / fc / 1e3
            );
        }
    }
}
