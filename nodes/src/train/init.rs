//! Initial Gaussians for training from scratch, as INRIA 3DGS makes them:
//! one per point, opacity 0.1, identity rotation, isotropic scale
//! sqrt(mean squared distance to the 3 nearest neighbours).

use std::num::NonZero;

use anyhow::{Result, anyhow, ensure};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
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
        knn_mean_dist2(positions)?.into_iter().map(|d2| [(0.5 * d2.max(MIN_DIST2).ln()) as f32; 3]).collect();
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
/// there are fewer). Exact, through a k-d tree, so a few far outliers (common in
/// COLMAP clouds) cost no more than any other point; a grid sized from the full
/// bounds went quadratic on them. Results depend only on the point set: the
/// distances of the exact k nearest do not depend on the tree's shape.
pub fn knn_mean_dist2(p: &[[f32; 3]]) -> Result<Vec<f64>> {
    const NEIGHBOURS: usize = 3;
    let n = p.len();
    if n < 2 {
        return Ok(vec![MIN_DIST2; n]);
    }
    ensure!(p.iter().all(|q| q.iter().all(|v| v.is_finite())), "points contain a non-finite coordinate");
    let points: Vec<[f64; 3]> = p.iter().map(|q| q.map(f64::from)).collect();
    let tree = ImmutableKdTree::<f64, 3>::new_from_slice(&points)
        .map_err(|e| anyhow!("cannot index {n} points for the neighbour search: {e}"))?;
    // The query point itself comes back first at distance 0 (or a duplicate of it, at
    // the same distance), so ask for one more and drop the first.
    let wanted = NonZero::new((NEIGHBOURS + 1).min(n)).expect("n >= 2");
    // Query in the tree's leaf order: neighbouring queries touch the same leaves, so a
    // large cloud stays in cache (input order, random in space, was 2.7x slower at 1M points).
    let order: Vec<(u32, [f64; 3])> = tree.iter().collect();
    let found: Vec<(u32, f64)> = order
        .par_iter()
        .map(|&(i, q)| {
            let found = tree.query(&q).nearest_n::<SquaredEuclidean<f64>>(wanted).execute();
            let others = &found[1..];
            (i, others.iter().map(|r| r.distance).sum::<f64>() / others.len() as f64)
        })
        .collect();
    let mut mean = vec![0.0; n];
    for (i, d) in found {
        mean[i as usize] = d;
    }
    Ok(mean)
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
                    .map(|j| (0..3).map(|a| (p[j][a] as f64 - p[i][a] as f64).powi(2)).sum())
                    .collect();
                d.sort_by(f64::total_cmp);
                let k = d.len().min(3);
                d[..k].iter().sum::<f64>() / k as f64
            })
            .collect()
    }

    fn assert_matches_brute(p: &[[f32; 3]]) {
        let fast = knn_mean_dist2(p).unwrap();
        let slow = brute(p);
        assert_eq!(fast.len(), slow.len());
        for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!((a - b).abs() <= 1e-12 * b.max(1e-30), "point {i}: {a} vs {b}");
        }
    }

    #[test]
    fn knn_matches_brute_force_on_a_clustered_cloud() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        // A dense blob plus sparse points around it.
        let mut p: Vec<[f32; 3]> = (0..600).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 0.1)).collect();
        p.extend((0..40).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 10.0 - 5.0)));
        p.push(p[3]); // a duplicate point: distance 0
        assert_matches_brute(&p);
        assert_eq!(knn_mean_dist2(&p[..2]).unwrap(), brute(&p[..2]));
        assert_eq!(knn_mean_dist2(&p[..3]).unwrap(), brute(&p[..3]));
        assert_eq!(knn_mean_dist2(&p[..1]).unwrap(), vec![MIN_DIST2]);
    }

    #[test]
    fn knn_matches_brute_force_with_far_outliers() {
        // What made the old bounds-sized grid quadratic: a unit cloud and a few points
        // thousands of units away, one of them isolated, two close to each other.
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut p: Vec<[f32; 3]> = (0..500).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() * 4.0 - 2.0)).collect();
        p.push([1000.0, 1000.0, 1000.0]);
        p.push([-5000.0, 20.0, 7000.0]);
        p.push([-5000.5, 20.0, 7000.0]);
        p.push([0.0, 1e6, 0.0]);
        assert_matches_brute(&p);
        // The isolated outlier's neighbours are the other outliers, not the cloud.
        let d = knn_mean_dist2(&p).unwrap();
        assert!(d[500] > 1e6 && d[503] > 1e11);
    }

    #[test]
    fn knn_handles_many_identical_points() {
        // More copies than a k-d tree leaf holds, plus a few distinct points.
        let mut p = vec![[0.25f32, -1.0, 3.0]; 100];
        p.extend([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]);
        assert_matches_brute(&p);
        assert!(knn_mean_dist2(&p).unwrap()[..100].iter().all(|&d| d == 0.0));
        assert!(knn_mean_dist2(&[[f32::NAN, 0.0, 0.0], [0.0; 3]]).is_err());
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
