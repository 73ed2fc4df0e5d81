//! Raster benchmark: forward and forward+backward milliseconds per view for random
//! scene-like Gaussians, the blends per second that means, a per-stage split and the
//! fraction of the two-core floating-point peak reached.
//!
//!   [ICEG_SIMD=scalar|avx2|avx512] cargo run --release --example bench_raster -- [--quick] [--reps N] [--threads N] [--ghz F] [--only SIZE:COUNT] [--splat FILE]...
//!
//! `--splat FILE` (repeatable) adds a row for a real splat (any format iceg reads) at 800x800,
//! seen from an orbit camera framing its bounding box as tests/raster_real.rs does. `--only`
//! filters only the random rows (`--only none` drops them all).
//!
//! "walked" counts, per pixel, the tile-list entries visited up to its last contributor
//! (the work a GPU rasteriser does); "evaluated" counts the (pixel, Gaussian) pairs inside
//! the Gaussian's alpha >= 1/255 box until the pixel saturates, which is what the CPU loop
//! computes a falloff for; "blended" the evaluated pairs that contributed to the pixel.
//! Every time is the minimum over the repetitions (the machine may be shared).

use std::time::Instant;

use iceg_nodes::raster::composite::eval_alpha;
use iceg_nodes::raster::consts::TRANSMITTANCE_MIN;
use iceg_nodes::raster::cpu::{BackwardTimes, ForwardTimes};
use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::raster::{CpuRasterizer, CpuSaved, OutputGrads, Rasterizer, RenderSettings};

/// Floating-point adds, subtractions and multiplications (min, max, compares, selects and
/// bit tricks not counted) of `composite.rs`, counted by hand from the code:
/// the falloff of one (pixel, Gaussian) pair: power = -(0.5 (a dx^2 + c dy^2)) - b dx dy is
/// 1 (dx) + 9, exp_fast 20 (2 range reduction, 1 round, 4 remainder, 12 polynomial,
/// 1 scale), times opacity 1.
const FLOPS_FALLOFF: f64 = 30.0;
/// A blend: next = t (1 - alpha) 2, w = alpha t 1, colour 3 x 2, depth 2.
const FLOPS_BLEND: f64 = 11.0;
/// The backward of a blend (besides its falloff): 1 - alpha, t / (1 - alpha), w, per colour
/// channel 11 (w vc, behind = C + T bg, vc (c t - behind / (1 - alpha)), C += w c), dx 1,
/// then g_exp 1, opacity 2, v_power 1, mean 2 x 5, conic 4 + 3 + 4.
const FLOPS_BLEND_BACKWARD: f64 = 3.0 + 33.0 + 1.0 + 1.0 + 2.0 + 1.0 + 10.0 + 11.0;

/// Pairs walked, evaluated and blended by the forward (the walk of `composite::forward_tile`).
fn work(saved: &CpuSaved<f32>, width: u32, height: u32) -> (u64, u64, u64) {
    let bins = &saved.bins;
    let (mut evaluated, mut blended) = (0u64, 0u64);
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
                        evaluated += 1;
                        if let Some((alpha, ..)) = eval_alpha(s, x as f32 + 0.5, y as f32 + 0.5) {
                            let next = t * (1.0 - alpha);
                            if next < TRANSMITTANCE_MIN as f32 {
                                break;
                            }
                            blended += 1;
                            t = next;
                        }
                    }
                }
            }
        }
    }
    (saved.last.iter().map(|&l| l as u64).sum(), evaluated, blended)
}

/// CPU time of this process (all threads) in ms: the sum of the threads' run times from
/// /proc/self/task/*/schedstat (ns). On a shared machine this is the honest figure; wall
/// time includes waiting for a core.
fn cpu_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return f64::NAN };
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .sum::<f64>()
        / 1e6
}

fn min(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(f64::INFINITY, f64::min)
}

struct Row {
    label: String,
    size: u32,
    count: usize,
    overdraw: f64,
    /// A real splat instead of random Gaussians.
    splat: Option<std::path::PathBuf>,
}

/// The scene and camera of a row: random scene-like Gaussians in front of a pinhole, or a real
/// splat from an orbit camera at 1.2 times its bounding box's largest side (20 degrees of azimuth,
/// 15 of elevation).
fn scene(row: &Row) -> (iceg_nodes::splat::Gaussians<f32>, iceg_nodes::camera::Camera) {
    let size = row.size;
    let Some(path) = &row.splat else {
        let cam = camera(size, size, size as f64 * 0.9);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, row.count, row.overdraw, 3), 1).map(|v| v as f32);
        return (g, cam);
    };
    let (g, _) = iceg_nodes::splat::read(path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
    let b = g.bounds().expect("a splat with Gaussians");
    let center = [0, 1, 2].map(|a| (b.min[a] as f64 + b.max[a] as f64) / 2.0);
    let side = (0..3).map(|a| (b.max[a] - b.min[a]) as f64).fold(0.0, f64::max);
    let spec = iceg_nodes::camera::OrbitSpec {
        center,
        up: [0.0, -1.0, 0.0],
        distance: side * 1.2,
        count: 1,
        elevation_deg: 15.0,
        elevation_max_deg: None,
        start_azimuth_deg: 20.0,
        width: size,
        height: size,
        fov_x: 1.0,
    };
    let cam = iceg_nodes::camera::orbit_cameras(&spec).expect("orbit camera").remove(0);
    (g, cam)
}

/// Writes the image and every gradient as little-endian f32, for comparing two builds
/// (`--dump DIR`: DIR/LABEL.f32 holds colour, then d means, log-scales, rotations, opacity logits, SH).
fn dump(dir: &std::path::Path, label: &str, color: &[f32], p: &iceg_nodes::splat::Gaussians<f32>) {
    let all = color
        .iter()
        .chain(p.means.iter().flatten())
        .chain(p.log_scales.iter().flatten())
        .chain(p.rotations.iter().flatten())
        .chain(&p.opacity_logits)
        .chain(&p.sh);
    let bytes: Vec<u8> = all.flat_map(|v| v.to_le_bytes()).collect();
    std::fs::create_dir_all(dir).expect("--dump folder");
    std::fs::write(dir.join(format!("{label}.f32")), bytes).expect("--dump write");
}

fn main() {
    // As the CLI runs.
    iceg::huge_pages::reexec_with_huge_pages();
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1));
    let quick = args.iter().any(|a| a == "--quick");
    let reps: usize = value("--reps").map_or(if quick { 1 } else { 3 }, |s| s.parse().expect("--reps N"));
    if let Some(t) = value("--threads") {
        rayon::ThreadPoolBuilder::new().num_threads(t.parse().expect("--threads N")).build_global().unwrap();
    }
    // Nominal clock of this machine's cores (/proc/cpuinfo), for the peak.
    let ghz: f64 = value("--ghz").map_or(2.6, |s| s.parse().expect("--ghz F"));
    let threads = rayon::current_num_threads();
    // The peak of the kernels in use: f32 lanes x FLOPs per lane per cycle. SSE (the scalar
    // build's baseline): one add and one multiply; AVX2 and AVX-512 (with FMA): two fused
    // multiply-adds of two FLOPs each.
    let isa = iceg_nodes::raster::simd::active();
    let (lanes, per_lane) = match isa.name() {
        "avx512" => (16.0, 4.0),
        "avx2" => (8.0, 4.0),
        _ => (4.0, 2.0),
    };
    let peak_gflops = threads as f64 * ghz * lanes * per_lane;
    let mut rows = Vec::new();
    for &size in if quick { &[256][..] } else { &[256, 800][..] } {
        for &count in if quick { &[10_000, 100_000][..] } else { &[10_000, 100_000, 1_000_000][..] } {
            rows.push(Row { label: String::new(), size, count, overdraw: 20.0, splat: None });
        }
    }
    if !quick {
        rows.push(Row { label: " dense".into(), size: 800, count: 200_000, overdraw: 100.0, splat: None });
    }
    let splats: Vec<&String> = args.windows(2).filter(|w| w[0] == "--splat").map(|w| &w[1]).collect();
    assert!(args.last().is_none_or(|a| a != "--splat"), "--splat needs a file");
    // --only SIZE:COUNT (repeatable) keeps just those rows, e.g. --only 256:1000000.
    let only: Vec<&String> = args.windows(2).filter(|w| w[0] == "--only").map(|w| &w[1]).collect();
    if !only.is_empty() {
        rows.retain(|r| only.iter().any(|o| **o == format!("{}:{}", r.size, r.count)));
    }
    for path in splats {
        let name = std::path::Path::new(path).file_name().map_or(path.clone(), |n| n.to_string_lossy().into_owned());
        let row = Row { label: format!(" {name}"), size: 800, count: 0, overdraw: f64::NAN, splat: Some(path.into()) };
        rows.push(row);
    }
    println!(
        "threads {threads}, SH degree 3 (random rows; real splats their own), minimum of {reps}; peak {peak_gflops:.1} GFLOP/s ({threads} cores x {ghz} GHz x {lanes} lanes x {per_lane}); tile kernels: {} (ICEG_SIMD=scalar|avx2|avx512)",
        isa.name()
    );
    let mut stage_lines = Vec::new();
    let mut notes = Vec::new();
    println!(
        "| image | Gaussians | overdraw | fwd ms | fwd+bwd ms | fwd CPU ms | fwd+bwd CPU ms | pairs | walked M | evaluated M | blended M | evaluated M/s | walked M/s | evaluated M/CPU-s | fwd % of peak | fwd+bwd % of peak |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let settings = RenderSettings { background: [0.0; 3], active_sh_degree: None };
    for row in &rows {
        let size = row.size;
        let (g, cam) = scene(row);
        let n = g.len();
        let v_color: Vec<f32> = (0..(size * size * 3) as usize).map(|i| ((i % 7) as f32 - 3.0) * 1e-3).collect();
        let (mut fwd, mut both, mut fwd_cpu, mut both_cpu) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut ftimes, mut btimes): (Vec<ForwardTimes>, Vec<BackwardTimes>) = (Vec::new(), Vec::new());
        let mut stats = None;
        for _ in 0..reps {
            let (t0, c0) = (Instant::now(), cpu_ms());
            let (img, saved) = CpuRasterizer.forward(&g, &cam, &settings, None);
            let (t1, c1) = (Instant::now(), cpu_ms());
            let grads = OutputGrads { color: &v_color, alpha: None, features: None };
            let (out, bt) = CpuRasterizer.backward_timed(&g, &cam, &settings, None, &saved, &grads);
            let (t2, c2) = (Instant::now(), cpu_ms());
            std::hint::black_box((&img.color, &out.params.means));
            if let Some(dir) = value("--dump") {
                dump(std::path::Path::new(dir), &format!("{size}x{size}_{n}"), &img.color, &out.params);
                if args.iter().any(|a| a == "--dump-f64") {
                    // The same scene in f64, as the reference both f32 builds are judged by.
                    let g64 = g.map(|v| v as f64);
                    let (img64, saved64) = CpuRasterizer.forward(&g64, &cam, &settings, None);
                    let v64: Vec<f64> = v_color.iter().map(|&v| v as f64).collect();
                    let grads64 = OutputGrads { color: &v64, alpha: None, features: None };
                    let out64 = CpuRasterizer.backward(&g64, &cam, &settings, None, &saved64, &grads64);
                    let color32: Vec<f32> = img64.color.iter().map(|&v| v as f32).collect();
                    let params32 = out64.params.map(|v| v as f32);
                    dump(std::path::Path::new(dir), &format!("{size}x{size}_{n}.f64ref"), &color32, &params32);
                }
            }
            fwd_cpu.push(c1 - c0);
            both_cpu.push(c2 - c0);
            fwd.push((t1 - t0).as_secs_f64() * 1e3);
            both.push((t2 - t0).as_secs_f64() * 1e3);
            ftimes.push(saved.times);
            btimes.push(bt);
            if row.splat.is_some() && stats.is_none() {
                let (near, far) = saved
                    .splats
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), s| (a.min(s.depth), b.max(s.depth)));
                notes.push(format!(
                    "- {}: {} of {n} Gaussians visible, depths {near:.3} to {far:.3}",
                    row.label.trim(),
                    saved.splats.len()
                ));
            }
            stats.get_or_insert_with(|| (saved.pair_count(), work(&saved, size, size)));
        }
        let (pairs, (walked, eval, blended)) = stats.unwrap();
        let (f, b, fc, bc) = (min(fwd), min(both), min(fwd_cpu), min(both_cpu));
        let fwd_flops = eval as f64 * FLOPS_FALLOFF + blended as f64 * FLOPS_BLEND;
        let bwd_flops = eval as f64 * FLOPS_FALLOFF + blended as f64 * FLOPS_BLEND_BACKWARD;
        // Per core: CPU time, against the peak of one core (robust to waiting for a core).
        let core_peak = peak_gflops / threads as f64 * 1e9;
        println!(
            "| {size}x{size}{} | {n} | {} | {f:.1} | {b:.1} | {fc:.0} | {bc:.0} | {pairs} | {:.1} | {:.1} | {:.1} | {:.0} | {:.0} | {:.0} | {:.1} | {:.1} |",
            row.label,
            if row.splat.is_some() { "real".to_string() } else { row.overdraw.to_string() },
            walked as f64 / 1e6,
            eval as f64 / 1e6,
            blended as f64 / 1e6,
            eval as f64 / f / 1e3,
            walked as f64 / f / 1e3,
            eval as f64 / fc / 1e3,
            100.0 * fwd_flops / (fc / 1e3) / core_peak,
            100.0 * (fwd_flops + bwd_flops) / (bc / 1e3) / core_peak,
        );
        let ms = |v: f64| v * 1e3;
        stage_lines.push(format!(
            "| {size}x{size}{} | {n} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} |",
            row.label,
            ms(min(ftimes.iter().map(|t| t.project))),
            ms(min(ftimes.iter().map(|t| t.sort))),
            ms(min(ftimes.iter().map(|t| t.composite))),
            ms(min(btimes.iter().map(|t| t.tiles))),
            ms(min(btimes.iter().map(|t| t.reduce))),
            ms(min(btimes.iter().map(|t| t.project))),
            b / f,
        ));
    }
    println!("\nPer stage, wall ms (minimum of {reps} each):\n");
    println!(
        "| image | Gaussians | project | bin/sort | composite | backward per tile | reduction | backward projection | fwd+bwd / fwd |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for l in stage_lines {
        println!("{l}");
    }
    if !notes.is_empty() {
        println!();
        for n in notes {
            println!("{n}");
        }
    }
}
