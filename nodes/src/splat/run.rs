//! Borrowed runs of Gaussians: the fields of Gaussians first..first + len as slices. The
//! projection reads a run, and the training step hands each work item's run of parameters,
//! gradients and optimiser moments to the optimiser while they are in cache.

use super::{Gaussians, sh_coeffs};

/// A run of Gaussians, read-only (indices start at the run's first Gaussian).
#[derive(Clone, Copy, Debug)]
pub struct GaussiansRef<'a, T> {
    pub sh_degree: u32,
    pub means: &'a [[T; 3]],
    pub log_scales: &'a [[T; 3]],
    pub rotations: &'a [[T; 4]],
    pub opacity_logits: &'a [T],
    pub sh: &'a [T],
}

/// A run of Gaussians (or of state shaped like them), writable.
#[derive(Debug)]
pub struct GaussiansMut<'a, T> {
    pub sh_degree: u32,
    pub means: &'a mut [[T; 3]],
    pub log_scales: &'a mut [[T; 3]],
    pub rotations: &'a mut [[T; 4]],
    pub opacity_logits: &'a mut [T],
    pub sh: &'a mut [T],
}

impl<T> GaussiansRef<'_, T> {
    pub fn len(&self) -> usize {
        self.means.len()
    }
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }
    pub fn coeffs_per_channel(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }
}

impl<'a, T> GaussiansMut<'a, T> {
    pub fn len(&self) -> usize {
        self.as_ref().len()
    }
    pub fn is_empty(&self) -> bool {
        self.as_ref().is_empty()
    }
    pub fn coeffs_per_channel(&self) -> usize {
        self.as_ref().coeffs_per_channel()
    }

    pub fn as_ref(&self) -> GaussiansRef<'_, T> {
        GaussiansRef {
            sh_degree: self.sh_degree,
            means: self.means,
            log_scales: self.log_scales,
            rotations: self.rotations,
            opacity_logits: self.opacity_logits,
            sh: self.sh,
        }
    }

    /// The same run, borrowed again (to hand on while keeping this one).
    pub fn reborrow(&mut self) -> GaussiansMut<'_, T> {
        GaussiansMut {
            sh_degree: self.sh_degree,
            means: self.means,
            log_scales: self.log_scales,
            rotations: self.rotations,
            opacity_logits: self.opacity_logits,
            sh: self.sh,
        }
    }

    /// The first `n` Gaussians and the rest.
    pub fn split_at(self, n: usize) -> (Self, Self) {
        let row = sh_coeffs(self.sh_degree) * 3;
        let d = self.sh_degree;
        let (m0, m1) = self.means.split_at_mut(n);
        let (s0, s1) = self.log_scales.split_at_mut(n);
        let (r0, r1) = self.rotations.split_at_mut(n);
        let (o0, o1) = self.opacity_logits.split_at_mut(n);
        let (h0, h1) = self.sh.split_at_mut(n * row);
        (
            GaussiansMut { sh_degree: d, means: m0, log_scales: s0, rotations: r0, opacity_logits: o0, sh: h0 },
            GaussiansMut { sh_degree: d, means: m1, log_scales: s1, rotations: r1, opacity_logits: o1, sh: h1 },
        )
    }

    /// Consecutive runs of `size` Gaussians (the last one shorter).
    pub fn chunks(self, size: usize) -> Vec<GaussiansMut<'a, T>> {
        assert!(size > 0, "runs of zero Gaussians");
        let mut runs = Vec::with_capacity(self.len().div_ceil(size));
        let mut rest = self;
        while rest.len() > size {
            let (head, tail) = rest.split_at(size);
            runs.push(head);
            rest = tail;
        }
        if !rest.is_empty() {
            runs.push(rest);
        }
        runs
    }
}

impl<T> Gaussians<T> {
    /// All Gaussians as a run.
    pub fn view(&self) -> GaussiansRef<'_, T> {
        GaussiansRef {
            sh_degree: self.sh_degree,
            means: &self.means,
            log_scales: &self.log_scales,
            rotations: &self.rotations,
            opacity_logits: &self.opacity_logits,
            sh: &self.sh,
        }
    }

    /// Gaussians first..first + len as a run.
    pub fn run(&self, first: usize, len: usize) -> GaussiansRef<'_, T> {
        let row = self.coeffs_per_channel() * 3;
        let at = first..first + len;
        GaussiansRef {
            sh_degree: self.sh_degree,
            means: &self.means[at.clone()],
            log_scales: &self.log_scales[at.clone()],
            rotations: &self.rotations[at.clone()],
            opacity_logits: &self.opacity_logits[at],
            sh: &self.sh[first * row..(first + len) * row],
        }
    }

    /// All Gaussians as a writable run.
    pub fn view_mut(&mut self) -> GaussiansMut<'_, T> {
        GaussiansMut {
            sh_degree: self.sh_degree,
            means: &mut self.means,
            log_scales: &mut self.log_scales,
            rotations: &mut self.rotations,
            opacity_logits: &mut self.opacity_logits,
            sh: &mut self.sh,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_every_field_in_order() {
        let n = 7;
        let mut g = Gaussians {
            sh_degree: 1,
            means: (0..n).map(|i| [i as f32; 3]).collect(),
            log_scales: (0..n).map(|i| [i as f32; 3]).collect(),
            rotations: (0..n).map(|i| [i as f32; 4]).collect(),
            opacity_logits: (0..n).map(|i| i as f32).collect(),
            sh: (0..n * 12).map(|i| (i / 12) as f32).collect(),
        };
        let runs = g.view_mut().chunks(3);
        assert_eq!(runs.iter().map(GaussiansMut::len).collect::<Vec<_>>(), [3, 3, 1]);
        for (r, run) in runs.iter().enumerate() {
            let first = (r * 3) as f32;
            assert_eq!(run.means[0][0], first);
            assert_eq!(run.log_scales[0][1], first);
            assert_eq!(run.rotations[0][3], first);
            assert_eq!(run.opacity_logits[0], first);
            assert_eq!(run.sh.len(), run.len() * 12);
            assert!(run.sh[..12].iter().all(|&v| v == first));
        }
    }
}
