//! Splat file read / write throughput on a synthetic scene, plus the real
//! files in shared/data when present.
//!
//!     cargo run --release --example splat_io_bench -- [GAUSSIANS] [SH_DEGREE]

use std::path::{Path, PathBuf};
use std::time::Instant;

use iceg_nodes::splat::{self, Gaussians, SplatFormat, sh_coeffs, spz};

fn synthetic(n: usize, degree: u32) -> Gaussians {
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let k = sh_coeffs(degree);
    Gaussians {
        sh_degree: degree,
        means: (0..n).map(|_| [next() * 10.0 - 5.0, next() * 10.0 - 5.0, next() * 10.0 - 5.0]).collect(),
        log_scales: (0..n).map(|_| [next() * -5.0 - 1.0, next() * -5.0 - 1.0, next() * -5.0 - 1.0]).collect(),
        rotations: (0..n).map(|_| [next() + 0.1, next() - 0.5, next() - 0.5, next() - 0.5]).collect(),
        opacity_logits: (0..n).map(|_| next() * 8.0 - 4.0).collect(),
        sh: (0..n * k * 3).map(|_| next() - 0.5).collect(),
    }
}

/// Best of three runs, in seconds.
fn best<T>(mut f: impl FnMut() -> T) -> f64 {
    (0..3)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(200_000);
    let degree: u32 = args.get(2).map(|a| a.parse()).transpose()?.unwrap_or(3);
    let g = synthetic(n, degree);
    let dir = tempfile::tempdir()?;
    println!("synthetic scene: {n} Gaussians, SH degree {degree}");
    println!("{:<8} {:>10} {:>10} {:>12} {:>12}", "format", "MB", "write s", "read s", "read M/s");
    for (label, format, name) in [
        ("ply", SplatFormat::Ply, "a.ply"),
        ("splat", SplatFormat::Splat, "a.splat"),
        ("spz v3", SplatFormat::Spz, "a.spz"),
    ] {
        let path = dir.path().join(name);
        let w = best(|| splat::write(&path, &g, format).unwrap());
        let r = best(|| splat::read(&path).unwrap());
        let mb = std::fs::metadata(&path)?.len() as f64 / 1e6;
        println!("{label:<8} {mb:>10.1} {w:>10.3} {r:>12.3} {:>12.2}", n as f64 / r / 1e6);
    }
    let path = dir.path().join("v4.spz");
    let w = best(|| {
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        spz::write(&mut out, &g, spz::SpzVersion::V4).unwrap();
    });
    let r = best(|| splat::read(&path).unwrap());
    let mb = std::fs::metadata(&path)?.len() as f64 / 1e6;
    println!("{:<8} {mb:>10.1} {w:>10.3} {r:>12.3} {:>12.2}", "spz v4", n as f64 / r / 1e6);

    let data = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    if data.is_dir() {
        println!("\nreal files ({})", data.display());
        for rel in ["splats/biker.spz", "splats/guitar.compressed.ply", "splats/lod2_tile_0.ply"] {
            let p: &Path = &data.join(rel);
            let r = best(|| splat::read(p).unwrap());
            let count = splat::read(p)?.0.len();
            println!("{rel:<32} {count:>8} Gaussians  read {r:.4} s  ({:.2} M/s)", count as f64 / r / 1e6);
        }
    }
    Ok(())
}
