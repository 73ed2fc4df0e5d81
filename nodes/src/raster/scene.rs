//! Random scenes for tests and benchmarks: a camera at the origin looking down +z and
//! Gaussians spread through its frustum.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::camera::Camera;
use crate::splat::{Gaussians, sh_coeffs};

/// Identity-pose pinhole camera with the principal point at the image centre.
pub fn camera(width: u32, height: u32, focal: f64) -> Camera {
    Camera {
        width,
        height,
        fx: focal,
        fy: focal,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    }
}

/// How to draw a random scene.
#[derive(Clone, Debug)]
pub struct SceneSpec {
    pub count: usize,
    pub sh_degree: u32,
    /// Camera-space depth range.
    pub depth: (f64, f64),
    /// Half-extent of x/z and y/z, relative to the half field of view (1 = frustum edge).
    pub spread: f64,
    /// World-space scale range (log-uniform), before anisotropy.
    pub scale: (f64, f64),
    /// Each axis scale is multiplied by a log-uniform factor in [1/a, a].
    pub anisotropy: f64,
    pub opacity_logit: (f64, f64),
    /// Standard deviation of the non-DC SH coefficients.
    pub sh_rest: f64,
}

impl SceneSpec {
    /// A scene of `count` Gaussians that covers the image of `camera` about `overdraw` times
    /// (each Gaussian counted over its 2-sigma disc).
    pub fn covering(camera: &Camera, count: usize, overdraw: f64, sh_degree: u32) -> SceneSpec {
        let depth = (2.0, 6.0);
        let area = camera.width as f64 * camera.height as f64;
        let sigma_px = (overdraw * area / (4.0 * std::f64::consts::PI * count as f64)).sqrt();
        let s = sigma_px * 4.0 / camera.fx;
        SceneSpec {
            count,
            sh_degree,
            depth,
            spread: 1.0,
            scale: (s * 0.5, s * 1.5),
            anisotropy: 2.0,
            opacity_logit: (-1.0, 3.0),
            sh_rest: 0.2,
        }
    }
}

/// Draws Gaussians in the frustum of `camera` (which must have the identity pose).
pub fn random_gaussians(camera: &Camera, spec: &SceneSpec, seed: u64) -> Gaussians<f64> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let k = sh_coeffs(spec.sh_degree);
    let (tx, ty) = (0.5 * camera.width as f64 / camera.fx, 0.5 * camera.height as f64 / camera.fy);
    let mut g = Gaussians { sh_degree: spec.sh_degree, ..Default::default() };
    let log_uniform = |rng: &mut Pcg64, lo: f64, hi: f64| rng.random_range(lo.ln()..=hi.ln());
    for _ in 0..spec.count {
        let z = rng.random_range(spec.depth.0..=spec.depth.1);
        let x = rng.random_range(-1.0..=1.0) * spec.spread * tx * z;
        let y = rng.random_range(-1.0..=1.0) * spec.spread * ty * z;
        g.means.push([x, y, z]);
        let base = log_uniform(&mut rng, spec.scale.0, spec.scale.1);
        let a = spec.anisotropy.max(1.0);
        g.log_scales.push(std::array::from_fn(|_| base + log_uniform(&mut rng, 1.0 / a, a)));
        g.rotations.push(std::array::from_fn(|_| rng.random_range(-1.0..=1.0)));
        g.opacity_logits.push(rng.random_range(spec.opacity_logit.0..=spec.opacity_logit.1));
        for j in 0..k * 3 {
            let sd = if j < 3 { 1.0 } else { spec.sh_rest };
            g.sh.push(rng.random_range(-1.0..=1.0) * sd);
        }
    }
    g
}
