//! Nearest neighbour by cosine similarity between two sets of unit feature vectors (rows of
//! `c` floats): NNFM's matching of each render feature to a texture feature.
//!
//! [`nearest_gemm`] computes similarities as blocks of one matrix product (queries x
//! targets^T) and takes each row's argmax; [`nearest_naive`] is the plain double loop, kept
//! to check and benchmark against (examples/bench_vgg.rs). Blocks have a fixed size and
//! single-threaded GEMMs, so results do not depend on the thread count.

use rayon::prelude::*;

use super::matmul::{Strided, matmul};

/// Query rows per GEMM block.
const BLOCK_ROWS: usize = 128;

/// For each query row, (index of the most similar target row, that dot product); the first
/// index wins ties. `queries` is n x c, `targets` m x c (m > 0), both row-major.
pub fn nearest_gemm(queries: &[f32], targets: &[f32], c: usize) -> Vec<(usize, f32)> {
    let (n, m) = (queries.len() / c.max(1), targets.len() / c.max(1));
    assert!(m > 0 && queries.len() == n * c && targets.len() == m * c, "nearest: row shapes");
    queries
        .par_chunks(BLOCK_ROWS * c)
        .flat_map_iter(|block| {
            let rows = block.len() / c;
            let mut sim = vec![0.0f32; rows * m];
            matmul(&mut sim, Strided::row_major(block, rows, c), Strided::row_major(targets, m, c).t(), 1.0);
            (0..rows).map(move |r| argmax(&sim[r * m..(r + 1) * m])).collect::<Vec<_>>()
        })
        .collect()
}

/// The same answer by the direct double loop (O(n m c) scalar work, no blocking).
pub fn nearest_naive(queries: &[f32], targets: &[f32], c: usize) -> Vec<(usize, f32)> {
    assert!(
        !targets.is_empty() && queries.len().is_multiple_of(c) && targets.len().is_multiple_of(c),
        "nearest: row shapes"
    );
    queries
        .chunks_exact(c)
        .map(|q| {
            let sims: Vec<f32> = targets.chunks_exact(c).map(|t| q.iter().zip(t).map(|(a, b)| a * b).sum()).collect();
            argmax(&sims)
        })
        .collect()
}

fn argmax(row: &[f32]) -> (usize, f32) {
    let mut best = (0, row[0]);
    for (j, &v) in row.iter().enumerate().skip(1) {
        if v > best.1 {
            best = (j, v);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_rows(n: usize, c: usize, seed: usize) -> Vec<f32> {
        let mut v: Vec<f32> = (0..n * c).map(|i| (((i + seed) * 2_654_435_761) % 1009) as f32 / 504.0 - 1.0).collect();
        for row in v.chunks_exact_mut(c) {
            let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
            row.iter_mut().for_each(|x| *x /= norm);
        }
        v
    }

    #[test]
    fn gemm_search_finds_the_naive_nearest() {
        let c = 24;
        let (q, t) = (unit_rows(300, c, 1), unit_rows(97, c, 5));
        let (fast, slow) = (nearest_gemm(&q, &t, c), nearest_naive(&q, &t, c));
        assert_eq!(fast.len(), 300);
        for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!((a.1 - b.1).abs() < 1e-5, "row {i}: similarity {} vs {}", a.1, b.1);
            // Same choice unless two targets tie to rounding.
            let qi = &q[i * c..(i + 1) * c];
            let sim = |j: usize| qi.iter().zip(&t[j * c..(j + 1) * c]).map(|(x, y)| x * y).sum::<f32>();
            assert!(a.0 == b.0 || (sim(a.0) - sim(b.0)).abs() < 1e-5, "row {i}: {} vs {}", a.0, b.0);
        }
        // A query equal to a target finds it with similarity 1.
        let hit = nearest_gemm(&t[40 * c..41 * c], &t, c);
        assert_eq!(hit[0].0, 40);
        assert!((hit[0].1 - 1.0).abs() < 1e-5);
    }
}
