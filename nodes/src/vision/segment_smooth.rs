//! Edge-preserving smoothing of Lab planes (a small bilateral filter) before graph
//! segmentation: it flattens texture and sensor noise inside a part while keeping the
//! colour steps between parts, so the graph sees fewer spurious boundaries.

use rayon::prelude::*;

use super::lab::LabImage;

/// Spatial reach of the filter in pixels (window radius) and its falloffs.
const RADIUS: isize = 2;
const SIGMA_SPACE: f32 = 1.5;
/// Colour differences (Lab units) well above this are treated as part edges and kept.
const SIGMA_RANGE: f32 = 8.0;

/// `passes` bilateral passes over the foreground; background pixels neither change nor
/// contribute. Per-pixel work in a fixed order, so the result is bit-identical under rayon.
pub fn bilateral(img: &LabImage, passes: u32) -> LabImage {
    let mut cur = img.clone();
    let (w, h) = (img.width as isize, img.height as isize);
    let spatial: Vec<f32> = (-RADIUS..=RADIUS)
        .flat_map(|dy| (-RADIUS..=RADIUS).map(move |dx| (dx, dy)))
        .map(|(dx, dy)| (-((dx * dx + dy * dy) as f32) / (2.0 * SIGMA_SPACE * SIGMA_SPACE)).exp())
        .collect();
    let inv_range = 1.0 / (2.0 * SIGMA_RANGE * SIGMA_RANGE);
    for _ in 0..passes {
        let src = &cur;
        let mut out = vec![[0.0f32; 3]; src.len()];
        out.par_chunks_mut(img.width).enumerate().for_each(|(y, row)| {
            let y = y as isize;
            for (x, px) in row.iter_mut().enumerate() {
                let x = x as isize;
                let i = (y * w + x) as usize;
                if !src.is_foreground(i) {
                    *px = src.lab(i);
                    continue;
                }
                let (mut acc, mut wsum) = ([0.0f32; 3], 0.0f32);
                let mut k = 0;
                for dy in -RADIUS..=RADIUS {
                    for dx in -RADIUS..=RADIUS {
                        let (nx, ny) = (x + dx, y + dy);
                        let ws = spatial[k];
                        k += 1;
                        if nx < 0 || ny < 0 || nx >= w || ny >= h {
                            continue;
                        }
                        let j = (ny * w + nx) as usize;
                        if !src.is_foreground(j) {
                            continue;
                        }
                        let wt = ws * (-src.dist2(i, j) * inv_range).exp();
                        let q = src.lab(j);
                        for c in 0..3 {
                            acc[c] += wt * q[c];
                        }
                        wsum += wt;
                    }
                }
                *px = acc.map(|v| v / wsum);
            }
        });
        for (i, p) in out.into_iter().enumerate() {
            (cur.l[i], cur.a[i], cur.b[i]) = (p[0], p[1], p[2]);
        }
    }
    cur
}
