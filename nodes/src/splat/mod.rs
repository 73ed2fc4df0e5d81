//! Gaussian splat scenes: the structure-of-arrays model and file formats
//! (read: .ply, compressed .ply, .splat, .spz, .ksplat; written: .ply, .splat, .spz).

use anyhow::{Result, ensure};

pub mod compressed_ply;
pub mod detect;
pub mod inria;
pub mod io;
pub mod ksplat;
pub mod ply;
pub mod quant;
pub mod run;
pub mod splat_file;
pub mod spz;
pub mod stats;

pub use detect::SplatFormat;
pub use io::{read, validate, write};
pub use run::{GaussiansMut, GaussiansRef};
pub use stats::{Bounds, Stats};

pub const SH_C0: f64 = 0.28209479177387814;

/// Number of SH coefficients per colour channel for a degree (1, 4, 9, 16).
pub const fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Gaussians as structure-of-arrays, raw (pre-activation) INRIA parameters:
/// log-scales (exp to use), quaternions wxyz un-normalised (normalise to use),
/// opacity logits (sigmoid to use). `sh` holds, per Gaussian, `sh_coeffs(sh_degree)`
/// coefficients of 3 channels: index `(i * K + k) * 3 + c`, k = 0 the DC term.
/// Colour = SH_C0 * dc + 0.5 (+ higher bands), clamped at 0.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Gaussians<T = f32> {
    pub sh_degree: u32,
    pub means: Vec<[T; 3]>,
    pub log_scales: Vec<[T; 3]>,
    pub rotations: Vec<[T; 4]>,
    pub opacity_logits: Vec<T>,
    pub sh: Vec<T>,
}

impl<T> Gaussians<T> {
    /// No Gaussians yet, with room for `n` of SH degree `sh_degree` (readers push into it).
    pub fn with_capacity(sh_degree: u32, n: usize) -> Self {
        Gaussians {
            sh_degree,
            means: Vec::with_capacity(n),
            log_scales: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            opacity_logits: Vec::with_capacity(n),
            sh: Vec::with_capacity(n * sh_coeffs(sh_degree) * 3),
        }
    }

    pub fn len(&self) -> usize {
        self.means.len()
    }
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }
    pub fn coeffs_per_channel(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    pub fn check_shapes(&self) -> Result<()> {
        let n = self.len();
        ensure!(self.sh_degree <= 3, "SH degree {} > 3", self.sh_degree);
        ensure!(self.log_scales.len() == n, "{} scales for {n} Gaussians", self.log_scales.len());
        ensure!(self.rotations.len() == n, "{} rotations for {n} Gaussians", self.rotations.len());
        ensure!(self.opacity_logits.len() == n, "{} opacities for {n} Gaussians", self.opacity_logits.len());
        let k = sh_coeffs(self.sh_degree);
        ensure!(
            self.sh.len() == n * k * 3,
            "{} SH values for {n} Gaussians of degree {}",
            self.sh.len(),
            self.sh_degree
        );
        Ok(())
    }
}

impl<T: Copy + num_traits::Zero> Gaussians<T> {
    /// `n` Gaussians of SH degree `sh_degree` whose every value is 0 (gradients, moments).
    pub fn zeros(sh_degree: u32, n: usize) -> Self {
        let z = T::zero();
        Gaussians {
            sh_degree,
            means: vec![[z; 3]; n],
            log_scales: vec![[z; 3]; n],
            rotations: vec![[z; 4]; n],
            opacity_logits: vec![z; n],
            sh: vec![z; n * sh_coeffs(sh_degree) * 3],
        }
    }
}

#[cfg(test)]
impl Gaussians<f32> {
    /// Every parameter's bits, field after field (for tests that demand the same bytes).
    pub(crate) fn bits(&self) -> Vec<u32> {
        let geometry = self.means.iter().flatten().chain(self.log_scales.iter().flatten());
        let all = geometry.chain(self.rotations.iter().flatten()).chain(&self.opacity_logits).chain(&self.sh);
        all.map(|v| v.to_bits()).collect()
    }
}

impl<T: Copy> Gaussians<T> {
    /// Element-wise conversion (e.g. to f64 for finite-difference tests).
    pub fn map<U>(&self, f: impl Fn(T) -> U + Copy) -> Gaussians<U> {
        Gaussians {
            sh_degree: self.sh_degree,
            means: self.means.iter().map(|v| v.map(f)).collect(),
            log_scales: self.log_scales.iter().map(|v| v.map(f)).collect(),
            rotations: self.rotations.iter().map(|v| v.map(f)).collect(),
            opacity_logits: self.opacity_logits.iter().map(|&v| f(v)).collect(),
            sh: self.sh.iter().map(|&v| f(v)).collect(),
        }
    }
}
