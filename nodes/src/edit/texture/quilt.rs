//! Image quilting (Efros & Freeman 2001): square patches laid in raster order on a grid
//! that overlaps each neighbour by `overlap` pixels; each patch is picked at random among
//! the source windows whose squared difference to the canvas over the overlap is within
//! `tolerance` of the best, and joined along the minimum-error boundary cut. Only windows
//! the source mask covers entirely are candidates, so every canvas pixel is a source pixel.
//!
//! The hot path is the overlap search: the SSD of one fixed template (the canvas strips)
//! against every candidate window. Per candidate it is a handful of contiguous row
//! segments (RGB interleaved: `overlap * 3` and `patch * 3` floats) reduced with eight
//! independent accumulators so the compiler vectorises it; candidates run in parallel
//! with rayon into one preallocated error buffer (no allocation per candidate), each
//! error computed in a fixed order, so the result does not depend on the thread count.

use anyhow::{Result, bail, ensure};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use super::cut::vertical_cut;
use super::source::TextureSource;
use crate::artifact::Image;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuiltOptions {
    /// Patch side in pixels.
    pub patch: usize,
    /// Overlap between neighbouring patches in pixels (< patch).
    pub overlap: usize,
    /// Candidates within (1 + tolerance) x the best overlap error are equally likely.
    pub tolerance: f32,
    /// Above this many candidate windows the positions are thinned on a regular grid.
    pub max_candidates: usize,
    /// Whether to join patches along the minimum-error cut (false: paste straight over the overlap).
    pub cut: bool,
    pub seed: u64,
}

impl Default for QuiltOptions {
    fn default() -> Self {
        QuiltOptions { patch: 32, overlap: 8, tolerance: 0.1, max_candidates: 16384, cut: true, seed: 0 }
    }
}

/// A synthesised canvas and, per canvas pixel, the source pixel it copies (`y * width + x`
/// in the source), so callers can check provenance and find patch boundaries.
#[derive(Clone, Debug, PartialEq)]
pub struct Synthesis {
    pub image: Image,
    pub origin: Vec<u32>,
}

/// The side of the largest square window the source mask covers entirely.
pub fn largest_patch(src: &TextureSource) -> usize {
    // Largest all-true square ending at each pixel (classic DP).
    let (w, h) = (src.width, src.height);
    let mut best = 0usize;
    let mut prev = vec![0usize; w + 1];
    let mut cur = vec![0usize; w + 1];
    for y in 0..h {
        for x in 0..w {
            cur[x + 1] = if src.mask[y * w + x] { 1 + prev[x].min(prev[x + 1]).min(cur[x]) } else { 0 };
            best = best.max(cur[x + 1]);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    best
}

/// Candidate windows for `patch`, thinned to about `max` on a regular grid.
pub fn candidates(src: &TextureSource, opts: &QuiltOptions) -> Result<Vec<(u32, u32)>> {
    let all = src.patch_positions(opts.patch);
    if all.is_empty() {
        bail!(
            "texture '{}' ({}x{}, {} texture pixels) is smaller than the {p}x{p} synthesis patch: no {p}x{p} \
             window lies entirely inside it (the largest is {l}x{l}); lower `patch` or give a larger texture",
            src.name,
            src.width,
            src.height,
            src.texture_pixels(),
            p = opts.patch,
            l = largest_patch(src)
        );
    }
    if all.len() <= opts.max_candidates.max(1) {
        return Ok(all);
    }
    let stride = ((all.len() as f64 / opts.max_candidates.max(1) as f64).sqrt().ceil() as u32).max(1);
    let thinned: Vec<(u32, u32)> = all.iter().copied().filter(|&(x, y)| x % stride == 0 && y % stride == 0).collect();
    Ok(if thinned.is_empty() { all } else { thinned })
}

/// Sum of squared differences of two equal-length slices, eight lanes then a fixed-order sum.
#[inline]
fn ssd(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            let d = x[k] - y[k];
            acc[k] += d * d;
        }
    }
    let mut tail = 0f32;
    for (x, y) in ra.iter().zip(rb) {
        tail += (x - y) * (x - y);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// The overlap template of the patch at canvas (gx, gy): the left strip (rows `left_rows`,
/// `overlap` wide) and the top strip (`overlap` rows, `patch` wide), as contiguous rows.
struct Template {
    left: Vec<f32>,
    top: Vec<f32>,
    left_rows: std::ops::Range<usize>,
    has_left: bool,
    has_top: bool,
}

/// Synthesises a `width` x `height` canvas from `src`.
pub fn quilt(src: &TextureSource, width: usize, height: usize, opts: &QuiltOptions) -> Result<Synthesis> {
    let (p, o) = (opts.patch, opts.overlap);
    ensure!(p >= 2 && o < p, "quilting needs patch >= 2 and overlap < patch (got {p} and {o})");
    ensure!(width > 0 && height > 0, "the canvas must not be empty ({width}x{height})");
    let cands = candidates(src, opts)?;
    let step = p - o;
    let nx = (width.saturating_sub(o)).div_ceil(step).max(1);
    let ny = (height.saturating_sub(o)).div_ceil(step).max(1);
    let (cw, ch) = (nx * step + o, ny * step + o);
    let mut rgb = vec![0f32; cw * ch * 3];
    let mut origin = vec![0u32; cw * ch];
    let mut rng = rand_pcg::Pcg64::seed_from_u64(opts.seed);
    let mut errors = vec![0f32; cands.len()];
    let mut tmpl = Template { left: Vec::new(), top: Vec::new(), left_rows: 0..0, has_left: false, has_top: false };
    let (mut surface, mut dp) = (Vec::new(), Vec::new());
    let sw = src.width;
    for gy in 0..ny {
        for gx in 0..nx {
            let (x0, y0) = (gx * step, gy * step);
            tmpl.has_left = gx > 0;
            tmpl.has_top = gy > 0;
            tmpl.left_rows = if tmpl.has_top { o..p } else { 0..p };
            tmpl.left.clear();
            tmpl.top.clear();
            if tmpl.has_left {
                for r in tmpl.left_rows.clone() {
                    let i = ((y0 + r) * cw + x0) * 3;
                    tmpl.left.extend_from_slice(&rgb[i..i + o * 3]);
                }
            }
            if tmpl.has_top {
                for r in 0..o {
                    let i = ((y0 + r) * cw + x0) * 3;
                    tmpl.top.extend_from_slice(&rgb[i..i + p * 3]);
                }
            }
            // Infinite tolerance: any window (the random-placement baseline), no search needed.
            let pick = if (!tmpl.has_left && !tmpl.has_top) || !opts.tolerance.is_finite() {
                cands[rng.random_range(0..cands.len())]
            } else {
                overlap_errors(src, &cands, &tmpl, p, o, &mut errors);
                let best = errors.iter().copied().fold(f32::INFINITY, f32::min);
                let limit = best * (1.0 + opts.tolerance) + 1e-9;
                let n = errors.iter().filter(|&&e| e <= limit).count();
                let mut k = rng.random_range(0..n);
                let idx = errors
                    .iter()
                    .position(|&e| {
                        if e <= limit {
                            if k == 0 {
                                return true;
                            }
                            k -= 1;
                        }
                        false
                    })
                    .expect("n candidates are within the limit");
                cands[idx]
            };
            let (sx, sy) = (pick.0 as usize, pick.1 as usize);
            // Which patch pixels show: beyond both cuts (or everything without overlap / cut).
            let mut left_cut = vec![0usize; p];
            let mut top_cut = vec![0usize; p];
            if opts.cut && tmpl.has_left {
                surface.clear();
                for r in 0..p {
                    for c in 0..o {
                        let a = ((y0 + r) * cw + x0 + c) * 3;
                        let b = ((sy + r) * sw + sx + c) * 3;
                        surface.push(ssd(&rgb[a..a + 3], &src.rgb[b..b + 3]));
                    }
                }
                left_cut = vertical_cut(&surface, p, o, &mut dp);
            }
            if opts.cut && tmpl.has_top {
                // Transposed: rows of the surface are patch columns.
                surface.clear();
                for c in 0..p {
                    for r in 0..o {
                        let a = ((y0 + r) * cw + x0 + c) * 3;
                        let b = ((sy + r) * sw + sx + c) * 3;
                        surface.push(ssd(&rgb[a..a + 3], &src.rgb[b..b + 3]));
                    }
                }
                top_cut = vertical_cut(&surface, p, o, &mut dp);
            }
            for r in 0..p {
                for c in 0..p {
                    if c < left_cut[r] || r < top_cut[c] {
                        continue;
                    }
                    let s = (sy + r) * sw + sx + c;
                    let d = (y0 + r) * cw + x0 + c;
                    rgb[d * 3..d * 3 + 3].copy_from_slice(&src.rgb[s * 3..s * 3 + 3]);
                    origin[d] = s as u32;
                }
            }
        }
    }
    // Crop to the size asked for.
    let mut image = Image::new(width as u32, height as u32, 3);
    let mut out_origin = vec![0u32; width * height];
    for y in 0..height {
        image.data[y * width * 3..(y + 1) * width * 3].copy_from_slice(&rgb[y * cw * 3..(y * cw + width) * 3]);
        out_origin[y * width..(y + 1) * width].copy_from_slice(&origin[y * cw..y * cw + width]);
    }
    Ok(Synthesis { image, origin: out_origin })
}

/// The overlap SSD of every candidate window against the template, into `errors`.
fn overlap_errors(src: &TextureSource, cands: &[(u32, u32)], t: &Template, p: usize, o: usize, errors: &mut [f32]) {
    let sw = src.width;
    let rows_left = t.left_rows.len();
    errors.par_iter_mut().zip(cands.par_iter()).with_min_len(64).for_each(|(e, &(cx, cy))| {
        let (cx, cy) = (cx as usize, cy as usize);
        let mut sum = 0f32;
        if t.has_left {
            for (k, r) in t.left_rows.clone().enumerate() {
                let s = ((cy + r) * sw + cx) * 3;
                sum += ssd(&src.rgb[s..s + o * 3], &t.left[k * o * 3..(k + 1) * o * 3]);
            }
            debug_assert_eq!(t.left.len(), rows_left * o * 3);
        }
        if t.has_top {
            for r in 0..o {
                let s = ((cy + r) * sw + cx) * 3;
                sum += ssd(&src.rgb[s..s + p * 3], &t.top[r * p * 3..(r + 1) * p * 3]);
            }
        }
        *e = sum;
    });
}

/// A naive tiling of the source's texture box (the largest covered square, repeated): the
/// baseline the quilt is measured against. Also returns each pixel's origin.
pub fn naive_tiling(src: &TextureSource, width: usize, height: usize) -> Result<Synthesis> {
    // The largest covered square, found by scanning its possible corners.
    let side = largest_patch(src);
    ensure!(side > 0, "texture '{}' has no texture pixels", src.name);
    let (sx, sy) = src.patch_positions(side)[0];
    let (sx, sy) = (sx as usize, sy as usize);
    let mut image = Image::new(width as u32, height as u32, 3);
    let mut origin = vec![0u32; width * height];
    for y in 0..height {
        for x in 0..width {
            let s = (sy + y % side) * src.width + sx + x % side;
            let d = y * width + x;
            image.data[d * 3..d * 3 + 3].copy_from_slice(&src.rgb[s * 3..s * 3 + 3]);
            origin[d] = s as u32;
        }
    }
    Ok(Synthesis { image, origin })
}
