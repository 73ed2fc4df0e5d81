//! Image losses with exact gradients, behind one pluggable interface.
//!
//! Rendered colours are compared directly with the target's stored values (no
//! linearisation), as 3DGS trains. A mask is a per-pixel weight (first channel,
//! negative values count as 0); masked losses are weighted means, so the loss
//! does not depend on how much of the image the mask covers.

use anyhow::{Result, ensure};
use rayon::prelude::*;

use crate::artifact::Image;
use crate::train::ssim;

/// A loss on a rendered RGB image. Implementations must be deterministic.
pub trait ImageLoss: Send + Sync {
    /// `rendered` is h*w*3 row-major RGB (h, w from `target`). Returns the loss
    /// and dL/d(rendered) in the same layout.
    fn eval(&self, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)>;
}

/// Checks that rendered, target and mask agree in size; shared by every loss.
pub fn check_inputs(rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<()> {
    let n = target.pixel_count();
    ensure!(target.channels >= 3, "loss target has {} channels, needs RGB or RGBA", target.channels);
    ensure!(
        rendered.len() == n * 3,
        "rendered image has {} values but the {}x{} target needs {}",
        rendered.len(),
        target.width,
        target.height,
        n * 3
    );
    if let Some(m) = mask {
        ensure!(
            (m.width, m.height) == (target.width, target.height),
            "mask is {}x{} but the target is {}x{}",
            m.width,
            m.height,
            target.width,
            target.height
        );
    }
    Ok(())
}

/// Per-pixel weights (1 without a mask) and their sum.
pub fn pixel_weights(mask: Option<&Image>, pixels: usize) -> (Vec<f32>, f64) {
    match mask {
        None => (vec![1.0; pixels], pixels as f64),
        Some(m) => {
            let c = m.channels as usize;
            let w: Vec<f32> = (0..pixels).map(|i| m.data[i * c].max(0.0)).collect();
            let sum = w.iter().map(|&v| v as f64).sum();
            (w, sum)
        }
    }
}

/// Target RGB as h*w*3 (drops alpha).
pub fn target_rgb(target: &Image) -> Vec<f32> {
    let c = target.channels as usize;
    if c == 3 {
        return target.data.clone();
    }
    target.data.chunks_exact(c).flat_map(|p| [p[0], p[1], p[2]]).collect()
}

/// Mean absolute error over pixels and channels.
pub struct L1;

impl ImageLoss for L1 {
    fn eval(&self, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        check_inputs(rendered, target, mask)?;
        let (w, wsum) = pixel_weights(mask, target.pixel_count());
        let t = target_rgb(target);
        let mut grad = vec![0.0; rendered.len()];
        let value = l1_into(rendered, &t, &w, wsum, 1.0, &mut grad);
        Ok((value, grad))
    }
}

/// Adds `scale` * dL1/d(rendered) into `grad`; returns L1. Rows run in
/// parallel, row sums are added in row order (deterministic).
fn l1_into(rendered: &[f32], target: &[f32], w: &[f32], wsum: f64, scale: f32, grad: &mut [f32]) -> f64 {
    if wsum <= 0.0 {
        return 0.0;
    }
    let norm = 1.0 / (3.0 * wsum);
    let g = (norm as f32) * scale;
    const CHUNK: usize = 1024;
    let sums: Vec<f64> = grad
        .par_chunks_mut(CHUNK * 3)
        .enumerate()
        .map(|(ci, gout)| {
            let p0 = ci * CHUNK;
            let mut s = 0.0f64;
            for (j, gp) in gout.chunks_exact_mut(3).enumerate() {
                let p = p0 + j;
                let wp = w[p];
                if wp == 0.0 {
                    continue;
                }
                for c in 0..3 {
                    let d = rendered[p * 3 + c] - target[p * 3 + c];
                    s += (wp * d.abs()) as f64;
                    let sign = if d > 0.0 {
                        1.0
                    } else if d < 0.0 {
                        -1.0
                    } else {
                        0.0
                    };
                    gp[c] += g * wp * sign;
                }
            }
            s
        })
        .collect();
    sums.iter().sum::<f64>() * norm
}

/// 1 - SSIM (11x11 Gaussian window, sigma 1.5, zero-padded "same" borders as 3DGS).
pub struct DSsim;

impl ImageLoss for DSsim {
    fn eval(&self, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        check_inputs(rendered, target, mask)?;
        let (w, wsum) = pixel_weights(mask, target.pixel_count());
        let t = target_rgb(target);
        let mut grad = vec![0.0; rendered.len()];
        let s = ssim::ssim_with_grad(
            rendered,
            &t,
            target.width as usize,
            target.height as usize,
            &w,
            wsum,
            -1.0,
            &mut grad,
        );
        Ok((1.0 - s, grad))
    }
}

/// The 3DGS loss: (1 - lambda) L1 + lambda (1 - SSIM).
pub struct GsLoss {
    pub lambda: f32,
}

impl Default for GsLoss {
    fn default() -> Self {
        GsLoss { lambda: 0.2 }
    }
}

impl ImageLoss for GsLoss {
    fn eval(&self, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        check_inputs(rendered, target, mask)?;
        ensure!((0.0..=1.0).contains(&self.lambda), "loss lambda {} is outside 0..=1", self.lambda);
        let (w, wsum) = pixel_weights(mask, target.pixel_count());
        let t = target_rgb(target);
        let mut grad = vec![0.0; rendered.len()];
        let lam = self.lambda;
        let l1 = l1_into(rendered, &t, &w, wsum, 1.0 - lam, &mut grad);
        let mut value = (1.0 - lam as f64) * l1;
        if lam > 0.0 {
            let (wd, hd) = (target.width as usize, target.height as usize);
            let s = ssim::ssim_with_grad(rendered, &t, wd, hd, &w, wsum, -lam, &mut grad);
            value += lam as f64 * (1.0 - s);
        }
        Ok((value, grad))
    }
}

/// PSNR in dB of `rendered` (clamped to 0..1, h*w*3) against the target's RGB.
pub fn psnr(rendered: &[f32], target: &Image) -> Result<f64> {
    check_inputs(rendered, target, None)?;
    let c = target.channels as usize;
    let sse: f64 = rendered
        .par_chunks(3 * 1024)
        .zip(target.data.par_chunks(c * 1024))
        .map(|(r, t)| {
            let mut s = 0.0f64;
            for (rp, tp) in r.chunks_exact(3).zip(t.chunks_exact(c)) {
                for k in 0..3 {
                    let d = (rp[k].clamp(0.0, 1.0) - tp[k]) as f64;
                    s += d * d;
                }
            }
            s
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum();
    let mse = sse / rendered.len().max(1) as f64;
    Ok(if mse <= 0.0 { f64::INFINITY } else { -10.0 * mse.log10() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_image(w: u32, h: u32, c: u8, seed: u64) -> Image {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut img = Image::new(w, h, c);
        for v in &mut img.data {
            *v = rng.random::<f32>();
        }
        img
    }

    /// Central differences in f32 on a loss, checked against its gradient at a few entries.
    fn check_fd(loss: &dyn ImageLoss, mask: Option<&Image>, eps: f32, tol: f64) {
        let target = random_image(13, 9, 3, 1);
        let rendered = random_image(13, 9, 3, 2).data;
        let (_, grad) = loss.eval(&rendered, &target, mask).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let mut checked = 0;
        for _ in 0..40 {
            let i = rng.random_range(0..rendered.len());
            // Skip L1 kinks: the difference must not change sign inside the step.
            if (rendered[i] - target.data[i]).abs() < 2.0 * eps {
                continue;
            }
            let mut r = rendered.clone();
            r[i] += eps;
            let up = loss.eval(&r, &target, mask).unwrap().0;
            r[i] -= 2.0 * eps;
            let down = loss.eval(&r, &target, mask).unwrap().0;
            let fd = (up - down) / (2.0 * eps as f64);
            let g = grad[i] as f64;
            assert!((fd - g).abs() <= tol + 0.02 * g.abs(), "entry {i}: fd {fd} vs grad {g}");
            checked += 1;
        }
        assert!(checked > 20);
    }

    fn mask() -> Image {
        let mut m = random_image(13, 9, 1, 7);
        m.data[5] = 0.0;
        m.data[6] = -1.0; // counts as 0
        m
    }

    #[test]
    fn l1_gradient_matches_finite_differences() {
        check_fd(&L1, None, 1e-3, 1e-5);
        check_fd(&L1, Some(&mask()), 1e-3, 1e-5);
    }

    #[test]
    fn gs_loss_gradient_matches_finite_differences() {
        check_fd(&GsLoss::default(), None, 1e-3, 2e-5);
        check_fd(&GsLoss::default(), Some(&mask()), 1e-3, 2e-5);
        check_fd(&DSsim, Some(&mask()), 1e-3, 2e-5);
    }

    #[test]
    fn l1_value_is_the_weighted_mean() {
        let mut t = Image::new(2, 1, 3);
        t.data = vec![0.0; 6];
        let r = vec![0.3, 0.3, 0.3, 0.9, 0.9, 0.9];
        assert!((L1.eval(&r, &t, None).unwrap().0 - 0.6).abs() < 1e-6);
        let mut m = Image::new(2, 1, 1);
        m.data = vec![1.0, 0.0];
        assert!((L1.eval(&r, &t, Some(&m)).unwrap().0 - 0.3).abs() < 1e-6);
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let t = Image::new(4, 4, 3);
        assert!(L1.eval(&[0.0; 12], &t, None).is_err());
        let m = Image::new(3, 4, 1);
        assert!(GsLoss::default().eval(&[0.0; 48], &t, Some(&m)).is_err());
        assert!(GsLoss { lambda: 2.0 }.eval(&[0.0; 48], &t, None).is_err());
    }

    #[test]
    fn psnr_of_known_error() {
        let t = Image::new(4, 4, 4);
        let r = vec![0.1; 48];
        assert!((psnr(&r, &t).unwrap() - 20.0).abs() < 1e-4);
    }
}
