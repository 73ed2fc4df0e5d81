//! Initial Gaussians for training from scratch, as INRIA 3DGS makes them:
//! one per point, opacity 0.1, identity rotation, isotropic scale
//! sqrt(mean squared distance to the 3 nearest neighbours).

use anyhow::{Result, ensure};
use rand::Rng;
use rayon::prelude::*;

use crate::splat::{Gaussians, SH_C0, sh_coeffs};

pub const INIT_OPACITY: f64 = 0.1;
/// INRIA clamps the squared neighbour distance from below at this.
pub const MIN_DIST2: f64 = 1e-7;

/// Gaussians at `positions` with RGB `colors` in 0..1 (higher SH bands zero).
pub fn from_points(positions: &[[f32; 3]], colors: &[[f32; 3]], sh_degree: u32) -> Result<Gaussians<f32>> {
    ensure!(positions.len() == colors.len(), "{} points but {} colours", positions.len(), colors.len());
    ensure!(!positions.is_empty(), "no points to initialise Gaussians from");
    ensure!(sh_degree <= 3, "SH degree {sh_degree} > 3");
    ensure!(
        positions.iter().all(|p| p.iter().all(|v| v.is_finite())),
        "initial points contain a non-finite coordinate"
    );
    let n = positions.len();
    let k = sh_coeffs(sh_degree);
    let mut sh = vec![0.0f32; n * k * 3];
    for (i, c) in colors.iter().enumerate() {
        for ch in 0..3 {
            sh[i * k * 3 + ch] = ((c[ch] as f64 - 0.5) / SH_C0) as f32;
        }
    }
    let logit = (INIT_OPACITY / (1.0 - INIT_OPACITY)).ln() as f32;
    let log_scales =
        knn_mean_dist2(positions).into_iter().map(|d2| [(0.5 * d2.max(MIN_DIST2).ln()) as f32; 3]).collect();
    Ok(Gaussians {
        sh_degree,
        means: positions.to_vec(),
        log_scales,
        rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![logit; n],
        sh,
    })
}

/// `n` points uniform in the cube centre +- half, with near-grey colours (INRIA's
/// synthetic-scene init draws SH DC values uniformly in 0..1/255).
pub fn random_in_cube(
    n: usize,
    center: [f64; 3],
    half: f64,
    sh_degree: u32,
    rng: &mut impl Rng,
) -> Result<Gaussians<f32>> {
    ensure!(n > 0, "random initialisation needs at least one point");
    ensure!(half > 0.0 && half.is_finite(), "random initialisation cube half-size {half} must be positive");
    let positions: Vec<[f32; 3]> =
        (0..n).map(|_| [0, 1, 2].map(|a| (center[a] + half * (2.0 * rng.random::<f64>() - 1.0)) as f32)).collect();
    let colors: Vec<[f32; 3]> =
        (0..n).map(|_| [0, 1, 2].map(|_| (SH_C0 * rng.random::<f64>() / 255.0 + 0.5) as f32)).collect();
    from_points(&positions, &colors, sh_degree)
}

/// Mean squared distance of each point to its 3 nearest other points (fewer if
/// there are fewer), on a uniform grid. Exact: a shell is searched until it cannot
/// hold anything closer than the third best.
pub fn knn_mean_dist2(p: &[[f32; 3]]) -> Vec<f64> {
    let n = p.len();
    if n < 2 {
        return vec![MIN_DIST2; n];
    }
    let mut lo = [f64::MAX; 3];
    let mut hi = [f64::MIN; 3];
    for q in p {
        for a in 0..3 {
            lo[a] = lo[a].min(q[a] as f64);
            hi[a] = hi[a].max(q[a] as f64);
        }
    }
    let span = [0, 1, 2].map(|a| (hi[a] - lo[a]).max(1e-9));
    // About two points per cell.
    let volume = span[0] * span[1] * span[2];
    let mut cell = (2.0 * volume / n as f64).cbrt();
    let max_dim = (4.0 * n as f64).cbrt().ceil().max(1.0);
    cell = cell.max(span.iter().cloned().fold(0.0, f64::max) / max_dim);
    let dims = span.map(|s| ((s / cell).floor() as usize + 1).min(max_dim as usize + 1));
    let cell_of =
        |q: &[f32; 3]| -> [usize; 3] { [0, 1, 2].map(|a| (((q[a] as f64 - lo[a]) / cell) as usize).min(dims[a] - 1)) };
    let flat = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
    // Counting sort of point indices by cell.
    let ncells = dims[0] * dims[1] * dims[2];
    let mut start = vec![0usize; ncells + 1];
    let cells: Vec<usize> = p.iter().map(|q| flat(cell_of(q))).collect();
    for &c in &cells {
        start[c + 1] += 1;
    }
    for i in 0..ncells {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut sorted = vec![0usize; n];
    for (i, &c) in cells.iter().enumerate() {
        sorted[fill[c]] = i;
        fill[c] += 1;
    }
    let max_shell = dims.iter().copied().max().unwrap();
    (0..n)
        .into_par_iter()
        .map(|i| {
            let q = p[i];
            let c = cell_of(&q);
            let mut best = [f64::MAX; 3];
            for r in 0..=max_shell {
                // Points in shell r are at least (r - 1) * cell away.
                if best[2] < f64::MAX && ((r as f64 - 1.0).max(0.0) * cell).powi(2) > best[2] {
                    break;
                }
                let range = |a: usize| (c[a].saturating_sub(r), (c[a] + r).min(dims[a] - 1));
                let (x0, x1) = range(0);
                let (y0, y1) = range(1);
                let (z0, z1) = range(2);
                for z in z0..=z1 {
                    for y in y0..=y1 {
                        for x in x0..=x1 {
                            let on_shell = x.abs_diff(c[0]) == r || y.abs_diff(c[1]) == r || z.abs_diff(c[2]) == r;
                            if !on_shell {
                                continue;
                            }
                            let f = flat([x, y, z]);
                            for &j in &sorted[start[f]..start[f + 1]] {
                                if j == i {
                                    continue;
                                }
                                let d2: f64 = (0..3).map(|a| ((p[j][a] - q[a]) as f64).powi(2)).sum();
                                if d2 < best[2] {
                                    best[2] = d2;
                                    best.sort_by(f64::total_cmp);
                                }
                            }
                        }
                    }
                }
            }
            let found: Vec<f64> = best.into_iter().filter(|&d| d < f64::MAX).collect();
            found.iter().sum::<f64>() / found.len() as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn brute(p: &[[f32; 3]]) -> Vec<f64> {
        (0..p.len())
            .map(|i| {
                let mut d: Vec<f64> = (0..p.len())
                    .filter(|&j| j != i)
                    .map(|j| (0..3).map(|a| ((p[j][a] - p[i][a]) as f64).powi(2)).sum())
                    .collect();
                d.sort_by(f64::total_cmp);
                let k = d.len().min(3);
                d[..k].iter().sum::<f64>() / k as f64
            })
            .collect()
    }

    #[test]
    fn grid_knn_matches_brute_force() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        // A clustered cloud (dense blob + sparse outliers) stresses the shell bound.
        let mut p: Vec<[f32; 3]> = (0..600).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 0.1)).collect();
        p.extend((0..40).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 10.0 - 5.0)));
        p.push(p[3]); // a duplicate point: distance 0
        let fast = knn_mean_dist2(&p);
        let slow = brute(&p);
        for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!((a - b).abs() <= 1e-12 + 1e-9 * b, "point {i}: {a} vs {b}");
        }
        assert_eq!(knn_mean_dist2(&p[..2]), brute(&p[..2]));
    }

    #[test]
    fn from_points_sets_inria_defaults() {
        let pos = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]];
        let col = [[0.5, 1.0, 0.0]; 4];
        let g = from_points(&pos, &col, 3).unwrap();
        g.check_shapes().unwrap();
        // Point 0: neighbours at squared distances 1, 4, 9.
        assert!((g.log_scales[0][0] as f64 - 0.5 * (14.0f64 / 3.0).ln()).abs() < 1e-6);
        let color = |k: usize| SH_C0 * g.sh[k] as f64 + 0.5;
        assert!((color(0) - 0.5).abs() < 1e-6 && (color(1) - 1.0).abs() < 1e-6 && color(2).abs() < 1e-6);
        assert!(g.sh[3..48].iter().all(|&v| v == 0.0));
        assert!((1.0 / (1.0 + (-g.opacity_logits[0] as f64).exp()) - 0.1).abs() < 1e-6);
        assert!(from_points(&pos, &col[..3], 0).is_err());
        assert!(from_points(&[[f32::NAN, 0.0, 0.0]], &[[0.0; 3]], 0).is_err());
    }

    #[test]
    fn random_cube_is_inside_and_seeded() {
        let a = random_in_cube(500, [0.0, 0.0, 0.5], 1.3, 0, &mut rand_pcg::Pcg64::seed_from_u64(9)).unwrap();
        let b = random_in_cube(500, [0.0, 0.0, 0.5], 1.3, 0, &mut rand_pcg::Pcg64::seed_from_u64(9)).unwrap();
        assert_eq!(a, b);
        assert!(a.means.iter().all(|m| m[0].abs() <= 1.3 && m[1].abs() <= 1.3 && (m[2] - 0.5).abs() <= 1.3));
    }
}
