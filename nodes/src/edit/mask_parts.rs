//! A mask drawn on one view, carried to the sampled views by their segmentations:
//! `grow` snaps a lifted part to the segments it covers (lift3d growth), and
//! `match_segments` picks, per view, the segments whose descriptors are nearest the mask's
//! (the paper's manual mode by feature matching).

use anyhow::{Result, ensure};

use crate::artifact::{LabelMap, NO_LABEL};
use crate::edit::lift::COVERAGE_MIN;
use crate::edit::matching::{self, Metric, PartStats};
use crate::edit::view_inputs::{SceneInput, cheapest};

/// A part of a segment outside the mask is a matching candidate only with at least this
/// fraction of the segment's pixels and of the view's pixels: slivers along the mask's edge
/// are the segmentation disagreeing with the drawn edge, not parts.
pub const LEFTOVER_MIN: f64 = 0.1;
pub const LEFTOVER_MIN_OF_VIEW: f64 = 0.002;

fn covered(coverage: Option<&[f32]>, p: usize) -> bool {
    coverage.is_none_or(|c| c[p] >= COVERAGE_MIN)
}

/// Label of [`grow`]'s pixels that neither join nor leave the part.
pub const ABSTAIN: u32 = 1;

/// Below this share of a segment's pixels inside the part, the part only bleeds onto it.
pub const STRADDLE_MIN: f64 = 0.02;

/// A two-label map: part 0 = the segments of `segments` with at least `overlap` of their
/// covered pixels inside part 0 of `rendered` (the lifted part rendered into this view);
/// [`ABSTAIN`] = the segments that straddle the part (at least [`STRADDLE_MIN`] inside,
/// less than `overlap`); the rest is background. A straddling segment is the part seen
/// only in part from the drawn view: voting its pixels background would strip the lift of
/// what the drawn view hid, and voting them part could take in a neighbour.
pub fn grow(segments: &LabelMap, rendered: &LabelMap, coverage: Option<&[f32]>, overlap: f64) -> LabelMap {
    let n = segments.count as usize;
    let (mut inside, mut total) = (vec![0u64; n], vec![0u64; n]);
    for (p, (&s, &r)) in segments.data.iter().zip(&rendered.data).enumerate() {
        if s != NO_LABEL && covered(coverage, p) {
            total[s as usize] += 1;
            inside[s as usize] += (r == 0) as u64;
        }
    }
    let share = |k: usize| if total[k] > 0 { inside[k] as f64 / total[k] as f64 } else { 0.0 };
    let mut out = LabelMap::new(segments.name.clone(), segments.width, segments.height, 2);
    for ((o, &s), &r) in out.data.iter_mut().zip(&segments.data).zip(&rendered.data) {
        if s == NO_LABEL {
            if r == 0 {
                *o = ABSTAIN;
            }
            continue;
        }
        let f = share(s as usize);
        if f >= overlap {
            *o = 0;
        } else if f >= STRADDLE_MIN {
            *o = ABSTAIN;
        }
    }
    out
}

/// Per sampled view, a one-part map: in `drawn` (index into `scene`) the mask itself
/// (`mask`: part 0, at that view's size); in every other view the segments whose nearest
/// candidate is the mask. Candidates are the mask and each segment of the drawn view's map
/// outside it (leftovers under [`LEFTOVER_MIN`] dropped), compared by `metric`.
pub fn match_segments(
    scene: &[SceneInput],
    drawn: usize,
    mask: &LabelMap,
    metric: Metric,
    normalize: bool,
) -> Result<Vec<LabelMap>> {
    let d = &scene[drawn];
    ensure!(
        (mask.width, mask.height) == (d.labels.width, d.labels.height),
        "the mask is {}x{} but view '{}' is {}x{}",
        mask.width,
        mask.height,
        d.view.name,
        d.labels.width,
        d.labels.height
    );
    // Candidate 0 = the mask, 1 + s = segment s outside it.
    let mut cand = LabelMap::new("candidates", mask.width, mask.height, d.labels.count + 1);
    for (c, (&m, &s)) in cand.data.iter_mut().zip(mask.data.iter().zip(&d.labels.data)) {
        *c = if m == 0 {
            0
        } else if s != NO_LABEL {
            s + 1
        } else {
            NO_LABEL
        };
    }
    let dim = d.features.dim as usize;
    let mut stats = vec![PartStats::new(dim); cand.count as usize];
    matching::accumulate(&cand, d.features, d.coverage.as_deref(), normalize, |l| Some(l as usize), &mut stats)?;
    ensure!(stats[0].pixels > 0.0, "the mask covers no visible pixel of view '{}'", d.view.name);
    let whole = d.part_stats(normalize)?;
    let view_px = (mask.width * mask.height) as f64;
    let candidates: Vec<&PartStats> = stats
        .iter()
        .enumerate()
        .filter(|(k, st)| {
            *k == 0 || (st.pixels >= LEFTOVER_MIN * whole[k - 1].pixels && st.pixels >= LEFTOVER_MIN_OF_VIEW * view_px)
        })
        .map(|(_, st)| st)
        .collect();
    scene
        .iter()
        .enumerate()
        .map(|(i, s)| {
            if i == drawn {
                return Ok(LabelMap { name: s.view.name.clone(), ..mask.clone() });
            }
            ensure!(
                s.features.dim as usize == dim,
                "feature map '{}' has {} channels but '{}' has {dim}",
                s.features.name,
                s.features.dim,
                d.features.name
            );
            let joins: Vec<bool> = s
                .part_stats(normalize)?
                .iter()
                .map(|st| {
                    st.pixels > 0.0
                        && cheapest(&candidates.iter().map(|c| matching::cost(st, c, metric)).collect::<Vec<_>>()) == 0
                })
                .collect();
            let mut m = LabelMap::new(s.view.name.clone(), s.labels.width, s.labels.height, 1);
            for (o, &l) in m.data.iter_mut().zip(&s.labels.data) {
                if l != NO_LABEL && joins[l as usize] {
                    *o = 0;
                }
            }
            Ok(m)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_joins_covered_segments_abstains_on_straddling_ones_and_leaves_the_rest() {
        // Ten pixels; segment 0 = 0..4 (3 of 4 inside the part), 1 = 4..8 (1 of 4 inside),
        // 2 = 8..10 (none inside); the rendered part is pixels 1, 2, 3 and 4.
        let mut segments = LabelMap::new("v", 10, 1, 3);
        segments.data.copy_from_slice(&[0, 0, 0, 0, 1, 1, 1, 1, 2, 2]);
        let mut rendered = LabelMap::new("v", 10, 1, 1);
        for i in 1..5 {
            rendered.data[i] = 0;
        }
        let g = grow(&segments, &rendered, None, 0.5);
        assert_eq!(g.count, 2);
        assert_eq!(&g.data[..4], &[0; 4], "a mostly covered segment joins whole");
        assert_eq!(&g.data[4..8], &[ABSTAIN; 4], "a straddling segment abstains");
        assert_eq!(&g.data[8..], &[NO_LABEL; 2], "a segment outside the part stays background");
    }
}
