//! Scoring descriptors for part matching: each part's mean descriptor (over its pixels,
//! each reading the grid cell it falls in), and nearest-mean matching between two images'
//! parts with known correspondence.

use crate::artifact::{FeatureMap, LabelMap, NO_LABEL};

/// Mean descriptor of each part of `labels` (None for parts without pixels).
pub fn part_means(features: &FeatureMap, labels: &LabelMap) -> Vec<Option<Vec<f32>>> {
    let (d, k) = (features.dim as usize, labels.count as usize);
    let mut sums = vec![vec![0.0f64; d]; k];
    let mut counts = vec![0usize; k];
    let (w, h) = (labels.width as usize, labels.height as usize);
    for (i, &l) in labels.data.iter().enumerate() {
        if l == NO_LABEL {
            continue;
        }
        let gx = ((i % w) * features.width as usize / w).min(features.width as usize - 1);
        let gy = ((i / w) * features.height as usize / h).min(features.height as usize - 1);
        let f = &features.data[(gy * features.width as usize + gx) * d..][..d];
        for (s, v) in sums[l as usize].iter_mut().zip(f) {
            *s += *v as f64;
        }
        counts[l as usize] += 1;
    }
    sums.into_iter()
        .zip(counts)
        .map(|(s, n)| (n > 0).then(|| s.iter().map(|v| (v / n as f64) as f32).collect()))
        .collect()
}

pub fn dist2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// For parts labelled alike in both images (part ids correspond): how many of A's parts
/// have B's same-id part as their nearest mean, out of the parts present in both.
pub fn matching_accuracy(fa: &FeatureMap, la: &LabelMap, fb: &FeatureMap, lb: &LabelMap) -> (usize, usize) {
    let (ma, mb) = (part_means(fa, la), part_means(fb, lb));
    let both: Vec<usize> = (0..ma.len().min(mb.len())).filter(|&p| ma[p].is_some() && mb[p].is_some()).collect();
    let correct = both
        .iter()
        .filter(|&&p| {
            let a = ma[p].as_ref().unwrap();
            let best = both
                .iter()
                .min_by(|&&x, &&y| dist2(a, mb[x].as_ref().unwrap()).total_cmp(&dist2(a, mb[y].as_ref().unwrap())))
                .unwrap();
            *best == p
        })
        .count();
    (correct, both.len())
}
