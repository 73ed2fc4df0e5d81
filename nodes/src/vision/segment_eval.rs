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
            for (px, b) in img.data[i * c..i * c + 3].iter_mut().zip(base) {
                *px = (b + noise).clamp(0.0, 1.0);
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

/// Renders `gaussians` from each camera as an RGBA image (A = coverage) together with its
/// ground-truth part map: per-Gaussian one-hot labels rendered through the rasteriser's
/// feature channels. A pixel gets the dominant label when the object covers it (alpha >=
/// 0.5) and that label holds at least half of the coverage; other pixels are NO_LABEL.
pub fn render_labelled_views(
    gaussians: &crate::splat::Gaussians,
    labels: &[u32],
    count: u32,
    cameras: &[crate::camera::Camera],
) -> Result<Vec<(Image, LabelMap)>> {
    use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
    ensure!(labels.len() == gaussians.len(), "{} labels for {} Gaussians", labels.len(), gaussians.len());
    let k = count as usize;
    let mut onehot = vec![0.0f32; labels.len() * k];
    for (g, &l) in labels.iter().enumerate() {
        if l != NO_LABEL {
            ensure!(l < count, "label {l} of Gaussian {g} is not below {count}");
            onehot[g * k + l as usize] = 1.0;
        }
    }
    let mut out = Vec::with_capacity(cameras.len());
    for (v, cam) in cameras.iter().enumerate() {
        let (r, _) = CpuRasterizer.forward(gaussians, cam, &RenderSettings::default(), Some((&onehot, k)));
        let feats = r.features.as_ref().expect("features were rendered");
        let n = (r.width * r.height) as usize;
        let mut img = Image::new(r.width, r.height, 4);
        let mut truth = LabelMap::new(format!("view_{v}"), r.width, r.height, count);
        for i in 0..n {
            let a = r.alpha[i];
            for c in 0..3 {
                // Un-premultiply: the render is composited over black.
                img.data[i * 4 + c] = if a > 1e-4 { (r.color[i * 3 + c] / a).clamp(0.0, 1.0) } else { 0.0 };
            }
            img.data[i * 4 + 3] = a.clamp(0.0, 1.0);
            let f = &feats[i * k..(i + 1) * k];
            let (best, &val) = f.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1)).expect("count >= 1");
            if a >= 0.5 && val >= 0.5 * a {
                truth.data[i] = best as u32;
            }
        }
        out.push((img, truth));
    }
    Ok(out)
}

/// Per-point part labels from a point-cloud annotation JSON as the fruit_drops sample
/// ships it (`dataset.samples[0].labels["ground-truth"].attributes.point_annotations`, one
/// number per Gaussian).
pub fn read_point_labels(path: &std::path::Path) -> Result<Vec<u32>> {
    use anyhow::Context;
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let json: serde_json::Value =
        serde_json::from_slice(&bytes).with_context(|| format!("{} is not JSON", path.display()))?;
    json["dataset"]["samples"][0]["labels"]["ground-truth"]["attributes"]["point_annotations"]
        .as_array()
        .with_context(|| format!("{}: no dataset.samples[0] ground-truth point_annotations", path.display()))?
        .iter()
        .map(|v| {
            v.as_f64()
                .filter(|f| *f >= 0.0 && f.fract() == 0.0 && *f < u32::MAX as f64)
                .map(|f| f as u32)
                .with_context(|| format!("{}: label {v} is not a non-negative integer", path.display()))
        })
        .collect()
}

/// Cameras that frame a flat object lying in the xy plane from its +z side: `count`
/// views spread over azimuths -30..30 degrees (about y) and elevations -15..15 degrees,
/// all with +y up, as the segmentation benchmark and real-data test use for fruit_drops.
pub fn front_cameras(
    gaussians: &crate::splat::Gaussians,
    count: usize,
    size: u32,
) -> Result<Vec<crate::camera::Camera>> {
    use crate::camera::orbit::{Bounds, fit_distance};
    use anyhow::Context;
    let b = Bounds::from_points_trimmed(&gaussians.means, 0.01).context("splat has no finite points")?;
    let fov = 0.8;
    let (c, d) = (b.center(), fit_distance(b.radius(), size, size, fov) * 0.8);
    (0..count)
        .map(|i| {
            let t = if count > 1 { i as f64 / (count - 1) as f64 } else { 0.5 };
            let az = (-30.0 + 60.0 * t).to_radians();
            let el = (15.0 * (std::f64::consts::PI * 2.0 * t).sin()).to_radians();
            let eye = [c[0] + d * az.sin() * el.cos(), c[1] + d * el.sin(), c[2] + d * az.cos() * el.cos()];
            crate::camera::Camera::look_at(eye, c, [0.0, 1.0, 0.0], size, size, fov)
        })
        .collect()
}
