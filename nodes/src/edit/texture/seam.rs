//! How visible the joins of a synthesised texture are. A seam is a pair of neighbouring
//! canvas pixels that were not neighbours in the source (their origins are not adjacent);
//! its energy is the RGB step across it. Seams are invisible when their steps look like the
//! texture's own: the figures are relative to the source's neighbour steps.

use serde::Serialize;

use super::quilt::Synthesis;
use super::source::TextureSource;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeamStats {
    /// Neighbour pairs of the canvas that are seams.
    pub seam_pairs: usize,
    /// Mean RGB step (Euclidean) across seams.
    pub seam_step: f64,
    /// Mean RGB step between neighbouring texture pixels of the source.
    pub source_step: f64,
    /// seam_step / source_step: 1 = seams are as smooth as the texture itself.
    pub ratio: f64,
    /// Fraction of seam steps above the 95th percentile of the source's steps (0.05 = like the texture).
    pub above_p95: f64,
    /// Distinct source pixels used / canvas pixels (low = much repetition).
    pub distinct_sources: f64,
}

fn step(a: &[f32], b: &[f32]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

pub fn seam_stats(src: &TextureSource, syn: &Synthesis) -> SeamStats {
    let (sw, sh) = (src.width, src.height);
    let mut steps = Vec::new();
    for y in 0..sh {
        for x in 0..sw {
            let i = y * sw + x;
            let px = &src.rgb[i * 3..i * 3 + 3];
            if x + 1 < sw && src.mask[i] && src.mask[i + 1] {
                steps.push(step(px, &src.rgb[(i + 1) * 3..(i + 2) * 3]));
            }
            if y + 1 < sh && src.mask[i] && src.mask[i + sw] {
                steps.push(step(px, &src.rgb[(i + sw) * 3..(i + sw + 1) * 3]));
            }
        }
    }
    let source_step = steps.iter().map(|&s| s as f64).sum::<f64>() / steps.len().max(1) as f64;
    steps.sort_by(f32::total_cmp);
    let p95 = steps.get(steps.len() * 95 / 100).copied().unwrap_or(0.0);
    let (w, h) = (syn.image.width as usize, syn.image.height as usize);
    let (mut n, mut sum, mut above) = (0usize, 0f64, 0usize);
    let rgb = &syn.image.data;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let o = syn.origin[i] as usize;
            let mut visit = |j: usize, want: usize, ok: bool| {
                if ok && syn.origin[j] as usize == want {
                    return;
                }
                let s = step(&rgb[i * 3..i * 3 + 3], &rgb[j * 3..j * 3 + 3]);
                n += 1;
                sum += s as f64;
                above += (s > p95) as usize;
            };
            if x + 1 < w {
                visit(i + 1, o + 1, o % sw + 1 < sw);
            }
            if y + 1 < h {
                visit(i + w, o + sw, o / sw + 1 < sh);
            }
        }
    }
    let mut used = syn.origin.clone();
    used.sort_unstable();
    used.dedup();
    let seam_step = sum / n.max(1) as f64;
    SeamStats {
        seam_pairs: n,
        seam_step,
        source_step,
        ratio: if source_step > 0.0 { seam_step / source_step } else { 0.0 },
        above_p95: above as f64 / n.max(1) as f64,
        distinct_sources: used.len() as f64 / (w * h).max(1) as f64,
    }
}
