//! The minimum-error boundary cut of image quilting (Efros & Freeman 2001): through the
//! overlap of a new patch with what is already on the canvas, the path of least summed
//! squared difference, found by dynamic programming; the new patch shows on its far side.

/// Column of a top-to-bottom cut through a `rows` x `cols` error surface (row-major), one per
/// row: the path moves at most one column between rows. Ties go to the lower column.
pub fn vertical_cut(err: &[f32], rows: usize, cols: usize, cost: &mut Vec<f32>) -> Vec<usize> {
    debug_assert_eq!(err.len(), rows * cols);
    cost.clear();
    cost.extend_from_slice(&err[..cols]);
    for r in 1..rows {
        for c in 0..cols {
            let prev = &cost[(r - 1) * cols..r * cols];
            let lo = c.saturating_sub(1);
            let hi = (c + 1).min(cols - 1);
            let best = prev[lo..=hi].iter().copied().fold(f32::INFINITY, f32::min);
            cost.push(err[r * cols + c] + best);
        }
    }
    let mut path = vec![0usize; rows];
    let last = &cost[(rows - 1) * cols..];
    let mut c = argmin(last, 0, cols - 1);
    path[rows - 1] = c;
    for r in (0..rows - 1).rev() {
        c = argmin(&cost[r * cols..(r + 1) * cols], c.saturating_sub(1), (c + 1).min(cols - 1));
        path[r] = c;
    }
    path
}

fn argmin(v: &[f32], lo: usize, hi: usize) -> usize {
    let mut best = lo;
    for k in lo + 1..=hi {
        if v[k] < v[best] {
            best = k;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cut_follows_the_cheap_valley() {
        // 5 rows x 4 cols; the zero-cost valley wanders 1, 2, 2, 3, 2.
        let valley = [1usize, 2, 2, 3, 2];
        let mut err = vec![5.0f32; 20];
        for (r, &c) in valley.iter().enumerate() {
            err[r * 4 + c] = 0.0;
        }
        let mut scratch = Vec::new();
        assert_eq!(vertical_cut(&err, 5, 4, &mut scratch), valley.to_vec());
        // A valley that jumps two columns cannot be followed: the path stays connected.
        err.fill(1.0);
        err[0] = 0.0;
        err[4 + 3] = 0.0;
        let p = vertical_cut(&err, 5, 4, &mut scratch);
        assert!(p.windows(2).all(|w| w[0].abs_diff(w[1]) <= 1), "{p:?}");
    }
}
