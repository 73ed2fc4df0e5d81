//! Scoring a segmentation against ground-truth parts: for each ground-truth part, the IoU
//! of the predicted part that overlaps it best (one predicted part may serve several), then
//! the mean over ground-truth parts. Pixels that are NO_LABEL in the ground truth are
//! ignored; predicted NO_LABEL pixels count as no part.

use anyhow::{Result, ensure};

use crate::artifact::{Image, LabelMap, NO_LABEL};

/// Best-match IoU per ground-truth part (index = ground-truth id; parts with no pixel get None).
pub fn best_match_iou(pred: &LabelMap, truth: &LabelMap) -> Result<Vec<Option<f64>>> {
    ensure!(
        (pred.width, pred.height) == (truth.width, truth.height),
        "prediction is {}x{}, ground truth {}x{}",
        pred.width,
        pred.height,
        truth.width,
        truth.height
    );
    let (np, nt) = (pred.count as usize, truth.count as usize);
    let mut inter = vec![0u64; nt * np];
    let mut t_area = vec![0u64; nt];
    let mut p_area = vec![0u64; np];
    for (&p, &t) in pred.data.iter().zip(&truth.data) {
        if t == NO_LABEL {
            continue;
        }
        t_area[t as usize] += 1;
        if p != NO_LABEL {
            p_area[p as usize] += 1;
            inter[t as usize * np + p as usize] += 1;
        }
    }
    Ok((0..nt)
        .map(|t| {
            (t_area[t] > 0).then(|| {
                (0..np)
                    .map(|p| {
                        let i = inter[t * np + p] as f64;
                        i / ((t_area[t] + p_area[p]) as f64 - i)
                    })
                    .fold(0.0, f64::max)
            })
        })
        .collect())
}

/// Mean best-match IoU over the ground-truth parts present.
pub fn mean_best_iou(pred: &LabelMap, truth: &LabelMap) -> Result<f64> {
    let ious: Vec<f64> = best_match_iou(pred, truth)?.into_iter().flatten().collect();
    ensure!(!ious.is_empty(), "ground truth '{}' has no labelled pixel", truth.name);
    Ok(ious.iter().sum::<f64>() / ious.len() as f64)
}

/// A test image with known parts: a textured background and `shapes` (at most 5)
/// textured rectangles and discs of distinct colours, with the true label map. With
/// `alpha` the background is transparent (RGBA, truth NO_LABEL there) instead of part 0.
pub fn synthetic_scene(width: u32, height: u32, shapes: usize, alpha: bool) -> (Image, LabelMap) {
    const COLOURS: [[f32; 3]; 6] = [
        [0.55, 0.55, 0.50],
        [0.85, 0.20, 0.15],
        [0.15, 0.35, 0.80],
        [0.20, 0.65, 0.25],
        [0.90, 0.80, 0.20],
        [0.50, 0.20, 0.55],
    ];
    let shapes = shapes.min(5);
    let (w, h) = (width as f32, height as f32);
    // (is_disc, cx, cy, half-width or radius, half-height), fractions of the image.
    const LAYOUT: [(bool, f32, f32, f32, f32); 5] = [
        (false, 0.30, 0.30, 0.18, 0.14),
        (true, 0.72, 0.30, 0.16, 0.0),
        (false, 0.70, 0.74, 0.20, 0.12),
        (true, 0.28, 0.72, 0.15, 0.0),
        (false, 0.50, 0.50, 0.07, 0.07),
    ];
    let mut img = Image::new(width, height, if alpha { 4 } else { 3 });
    let mut truth = LabelMap::new("truth", width, height, if alpha { shapes as u32 } else { shapes as u32 + 1 });
    let c = img.channels as usize;
    for y in 0..height {
        for x in 0..width {
            let (fx, fy) = ((x as f32 + 0.5) / w, (y as f32 + 0.5) / h);
            let mut part = 0usize;
            for (s, &(disc, cx, cy, rx, ry)) in LAYOUT.iter().enumerate().take(shapes) {
                let inside = if disc {
                    let (dx, dy) = ((fx - cx) * w, (fy - cy) * h);
                    (dx * dx + dy * dy).sqrt() < rx * w.min(h)
                } else {
                    (fx - cx).abs() < rx && (fy - cy).abs() < ry
                };
                if inside {
                    part = s + 1;
                }
            }
            // Texture: stripes plus hashed noise, about +-0.06 in each channel.
            let hash = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)).wrapping_mul(2_654_435_761) >> 24;
            let noise = (hash as f32 / 255.0 - 0.5) * 0.08 + 0.04 * ((x + 2 * y) as f32 * 0.7).sin();
            let i = (y * width + x) as usize;
            let base = COLOURS[part];
            for k in 0..3 {
                img.data[i * c + k] = (base[k] + noise).clamp(0.0, 1.0);
            }
            if alpha {
                img.data[i * c + 3] = if part == 0 { 0.0 } else { 1.0 };
                truth.data[i] = if part == 0 { NO_LABEL } else { part as u32 - 1 };
            } else {
                truth.data[i] = part as u32;
            }
        }
    }
    (img, truth)
}
