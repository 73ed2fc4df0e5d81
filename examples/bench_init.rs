//! Point-cloud initialisation benchmark: `knn_mean_dist2` on N points uniform in a
//! 4-unit cube plus a few far outliers (as real COLMAP clouds have).
//!
//!   cargo run --release --example bench_init -- [N ...] [--outliers K] [--reps R]
//!
//! Default: N = 1,000,000, K = 3 outliers at about 1000 units, best of R = 3.

use std::time::Instant;

use iceg_nodes::train::init::knn_mean_dist2;
use rand::{Rng, SeedableRng};

fn cloud(n: usize, outliers: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut p: Vec<[f32; 3]> = (0..n).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 4.0 - 2.0)).collect();
    for k in 0..outliers {
        let s = 1000.0 * (k as f32 + 1.0);
        p.push([s, -0.7 * s, 0.4 * s]);
    }
    p
}

fn main() {
    let mut sizes = Vec::new();
    let mut outliers = 3usize;
    let mut reps = 3usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--outliers" => outliers = args.next().and_then(|v| v.parse().ok()).expect("--outliers K"),
            "--reps" => reps = args.next().and_then(|v| v.parse().ok()).expect("--reps R"),
            n => sizes.push(n.replace('_', "").parse::<usize>().expect("N must be a count")),
        }
    }
    if sizes.is_empty() {
        sizes.push(1_000_000);
    }
    for n in sizes {
        let p = cloud(n, outliers, 7);
        let mut best = f64::MAX;
        let mut checksum = 0.0;
        for _ in 0..reps {
            let t = Instant::now();
            let d = knn_mean_dist2(&p).expect("finite points");
            best = best.min(t.elapsed().as_secs_f64());
            checksum = d[..n].iter().sum::<f64>() / n as f64;
        }
        println!("{n} points + {outliers} outliers: {best:.3} s (best of {reps}), mean dist2 {checksum:.6e}");
    }
}
