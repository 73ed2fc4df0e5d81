//! A small scene with known parts for the edit's tests: clusters of opaque Gaussians
//! (part k = cluster k, each its own colour) seen by cameras on a circle.

// Index loops read like the per-channel math they implement.
#![allow(clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::artifact::{GaussianLabels, Image, View};
use crate::camera::Camera;
use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use crate::splat::{Gaussians, SH_C0};

pub struct PartsScene {
    pub splat: Gaussians<f32>,
    pub truth: GaussianLabels,
    pub cameras: Vec<Camera>,
}

/// Part colours (display RGB): red, green, blue, yellow.
pub const PART_COLORS: [[f32; 3]; 4] = [[0.8, 0.15, 0.1], [0.15, 0.7, 0.2], [0.15, 0.25, 0.85], [0.85, 0.8, 0.1]];

impl PartsScene {
    /// `parts` (1..=4) clusters of 120 Gaussians around the origin, 8 cameras of `size` px.
    pub fn new(parts: usize, size: u32) -> PartsScene {
        let mut rng = Pcg64::seed_from_u64(7);
        let centers = [[-0.55, 0.0, 0.0], [0.55, 0.0, 0.0], [0.0, 0.0, 0.55], [0.0, -0.5, -0.3]];
        let mut g = Gaussians { sh_degree: 0, ..Default::default() };
        let mut labels = Vec::new();
        for (k, c) in centers.iter().enumerate().take(parts) {
            for _ in 0..120 {
                let d: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
                let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
                let rad = 0.3 * rng.random_range(0.0f64..=1.0).cbrt();
                g.means.push(std::array::from_fn(|a| (c[a] + d[a] / r * rad) as f32));
                g.log_scales.push([(0.07f32).ln(); 3]);
                g.rotations.push([1.0, 0.0, 0.0, 0.0]);
                g.opacity_logits.push(3.0);
                for ch in 0..3 {
                    let v = PART_COLORS[k][ch] + rng.random_range(-0.05..=0.05f32);
                    g.sh.push((v - 0.5) / SH_C0 as f32);
                }
                labels.push(k as u32);
            }
        }
        let cameras = (0..8)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 8.0;
                let eye = [3.0 * a.cos(), -1.2, 3.0 * a.sin()];
                Camera::look_at(eye, [0.0; 3], [0.0, -1.0, 0.0], size, size, 0.9).unwrap()
            })
            .collect();
        PartsScene { splat: g, truth: GaussianLabels { count: parts as u32, labels }, cameras }
    }

    /// Renders the splat into every camera as RGBA views (alpha = coverage), black background.
    pub fn views(&self, splat: &Gaussians<f32>) -> Vec<View> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let (r, _) = CpuRasterizer.forward(splat, c, &RenderSettings::default(), None);
                let data = r.color.chunks_exact(3).zip(&r.alpha).flat_map(|(p, &a)| [p[0], p[1], p[2], a]).collect();
                View {
                    name: format!("v{i}"),
                    camera: c.clone(),
                    image: Some(Image { width: c.width, height: c.height, channels: 4, data }),
                    mask: None,
                }
            })
            .collect()
    }
}
