//! Which part each pixel shows: one-hot per-Gaussian part features composited by the
//! rasteriser with the same blend weights as the colour, so a pixel's weight for part p is
//! the share of its coverage that part p's Gaussians supply.

use crate::artifact::{LabelMap, NO_LABEL};
use crate::camera::Camera;
use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use crate::splat::Gaussians;

/// Per-pixel part weights of one view.
pub struct PartRender {
    pub width: u32,
    pub height: u32,
    pub count: usize,
    /// `weights[pixel * count + part]`: blend weight of that part's Gaussians.
    pub weights: Vec<f32>,
    /// Total coverage of the pixel (all Gaussians, labelled or not).
    pub alpha: Vec<f32>,
}

/// Renders `labels` (one per Gaussian, `NO_LABEL` = none) of `count` parts from `camera`.
/// Panics only on inconsistent shapes, which callers check first.
pub fn render_parts(g: &Gaussians, labels: &[u32], count: u32, camera: &Camera) -> PartRender {
    assert_eq!(labels.len(), g.len(), "one label per Gaussian");
    let count = count.max(1) as usize;
    let mut onehot = vec![0.0f32; g.len() * count];
    for (i, &l) in labels.iter().enumerate() {
        if (l as usize) < count {
            onehot[i * count + l as usize] = 1.0;
        }
    }
    let (r, _) = CpuRasterizer.forward(g, camera, &RenderSettings::default(), Some((&onehot, count)));
    let weights = r.features.expect("features were given");
    PartRender { width: r.width, height: r.height, count, weights, alpha: r.alpha }
}

impl PartRender {
    pub fn pixels(&self) -> usize {
        self.alpha.len()
    }

    /// The part with the largest weight at pixel `i`, and that weight.
    pub fn top(&self, i: usize) -> (u32, f32) {
        let w = &self.weights[i * self.count..(i + 1) * self.count];
        let mut best = (NO_LABEL, 0.0f32);
        for (p, &v) in w.iter().enumerate() {
            if v > best.1 {
                best = (p as u32, v);
            }
        }
        best
    }

    /// Per pixel the dominant part: the part of largest weight where the pixel's coverage is at
    /// least `min_alpha` and that part supplies at least half of it; otherwise `NO_LABEL`.
    pub fn dominant(&self, min_alpha: f32) -> Vec<u32> {
        (0..self.pixels())
            .map(|i| {
                let (p, w) = self.top(i);
                let a = self.alpha[i];
                if a >= min_alpha && w >= 0.5 * a { p } else { NO_LABEL }
            })
            .collect()
    }

    pub fn label_map(&self, name: &str, min_alpha: f32) -> LabelMap {
        LabelMap {
            name: name.to_string(),
            width: self.width,
            height: self.height,
            count: self.count as u32,
            data: self.dominant(min_alpha),
        }
    }
}
