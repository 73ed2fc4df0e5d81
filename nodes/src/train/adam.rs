//! Adam over the raw Gaussian parameters, one learning rate per parameter
//! group (INRIA's groups and defaults), with groups that can be frozen.
//! The moment estimates are stored as [`Gaussians`] of the same shape as the
//! parameters, so densification reorders them with the same index operation.

use rayon::prelude::*;

use crate::splat::Gaussians;

/// A parameter group with its own learning rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    Means,
    Scales,
    Rotations,
    Opacity,
    /// The DC (degree 0) SH coefficients: the base colour.
    ShDc,
    /// SH bands 1..3.
    ShRest,
}

impl Group {
    pub const ALL: [Group; 6] =
        [Group::Means, Group::Scales, Group::Rotations, Group::Opacity, Group::ShDc, Group::ShRest];
}

/// Learning rates per group; means decay exponentially from `means` to `means_final`
/// over `means_decay_steps` steps (INRIA's schedule without the delay phase).
#[derive(Clone, Debug, PartialEq)]
pub struct LearningRates {
    pub means: f64,
    pub means_final: f64,
    pub means_decay_steps: u64,
    pub scales: f64,
    pub rotations: f64,
    pub opacity: f64,
    pub sh_dc: f64,
    pub sh_rest: f64,
}

/// INRIA's position learning-rate schedule length (steps to the final rate).
pub const INRIA_MEANS_DECAY_STEPS: u64 = 30_000;

impl LearningRates {
    /// INRIA 3DGS defaults for a scene of the given extent (camera radius).
    pub fn inria(extent: f64) -> Self {
        LearningRates {
            means: 1.6e-4 * extent,
            means_final: 1.6e-6 * extent,
            means_decay_steps: INRIA_MEANS_DECAY_STEPS,
            scales: 5e-3,
            rotations: 1e-3,
            opacity: 0.05,
            sh_dc: 2.5e-3,
            sh_rest: 2.5e-3 / 20.0,
        }
    }

    /// Every rate multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Self {
        LearningRates {
            means: self.means * k,
            means_final: self.means_final * k,
            means_decay_steps: self.means_decay_steps,
            scales: self.scales * k,
            rotations: self.rotations * k,
            opacity: self.opacity * k,
            sh_dc: self.sh_dc * k,
            sh_rest: self.sh_rest * k,
        }
    }

    /// The rate of `group` at (0-based) `step`.
    pub fn at(&self, group: Group, step: u64) -> f64 {
        match group {
            Group::Means => {
                if self.means <= 0.0 || self.means_final <= 0.0 {
                    return self.means.max(0.0);
                }
                let t = (step as f64 / self.means_decay_steps.max(1) as f64).clamp(0.0, 1.0);
                ((1.0 - t) * self.means.ln() + t * self.means_final.ln()).exp()
            }
            Group::Scales => self.scales,
            Group::Rotations => self.rotations,
            Group::Opacity => self.opacity,
            Group::ShDc => self.sh_dc,
            Group::ShRest => self.sh_rest,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct AdamConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub lr: LearningRates,
    /// Groups that do not move (colour-only edits freeze geometry and opacity).
    pub frozen: Vec<Group>,
}

impl AdamConfig {
    pub fn inria(extent: f64) -> Self {
        AdamConfig { beta1: 0.9, beta2: 0.999, eps: 1e-15, lr: LearningRates::inria(extent), frozen: Vec::new() }
    }
    pub fn is_frozen(&self, g: Group) -> bool {
        self.frozen.contains(&g)
    }
}

/// Adam state: first and second moments shaped like the parameters.
#[derive(Clone, Debug)]
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken so far (shared by all groups, as PyTorch keeps it across densification).
    pub step: u64,
    pub m: Gaussians<f32>,
    pub v: Gaussians<f32>,
}

/// Zeros shaped like `g`.
pub fn zeros_like(g: &Gaussians<f32>) -> Gaussians<f32> {
    Gaussians {
        sh_degree: g.sh_degree,
        means: vec![[0.0; 3]; g.len()],
        log_scales: vec![[0.0; 3]; g.len()],
        rotations: vec![[0.0; 4]; g.len()],
        opacity_logits: vec![0.0; g.len()],
        sh: vec![0.0; g.sh.len()],
    }
}

#[derive(Clone, Copy)]
struct StepConsts {
    lr: f32,
    b1: f32,
    b2: f32,
    bc1: f32,
    inv_bc2_sqrt: f32,
    eps: f32,
}

impl StepConsts {
    #[inline]
    fn apply(&self, p: &mut f32, g: f32, m: &mut f32, v: &mut f32, lr: f32) {
        *m = self.b1 * *m + (1.0 - self.b1) * g;
        *v = self.b2 * *v + (1.0 - self.b2) * g * g;
        // lr * m_hat / (sqrt(v_hat) + eps), with one division.
        *p -= (lr / self.bc1) * *m / (v.sqrt() * self.inv_bc2_sqrt + self.eps);
    }
}

const CHUNK: usize = 4096;

fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: StepConsts) {
    p.par_chunks_mut(CHUNK)
        .zip(g.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .for_each(|(((p, g), m), v)| {
            // Zipped iterators: no bounds checks, so the loop vectorises.
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                k.apply(p, g, m, v, k.lr);
            }
        });
}

impl Adam {
    pub fn new(config: AdamConfig, params: &Gaussians<f32>) -> Self {
        Adam { config, step: 0, m: zeros_like(params), v: zeros_like(params) }
    }

    /// One Adam step of every unfrozen group. `grads` has the shape of `params`.
    pub fn step(&mut self, params: &mut Gaussians<f32>, grads: &Gaussians<f32>) {
        assert_eq!(params.len(), grads.len(), "gradient count differs from the Gaussian count");
        assert_eq!(params.len(), self.m.len(), "optimiser state was not kept in step with densification");
        let t = (self.step + 1) as f64;
        let c = &self.config;
        // Bias corrections from the f32 betas the moments really use.
        let (b1, b2) = (c.beta1 as f32, c.beta2 as f32);
        let base = StepConsts {
            lr: 0.0,
            b1,
            b2,
            bc1: (1.0 - (b1 as f64).powf(t)) as f32,
            inv_bc2_sqrt: (1.0 / (1.0 - (b2 as f64).powf(t)).sqrt()) as f32,
            eps: c.eps as f32,
        };
        let lr = |g: Group| StepConsts { lr: c.lr.at(g, self.step) as f32, ..base };
        let (m, v) = (&mut self.m, &mut self.v);
        if !c.is_frozen(Group::Means) {
            update(
                params.means.as_flattened_mut(),
                grads.means.as_flattened(),
                m.means.as_flattened_mut(),
                v.means.as_flattened_mut(),
                lr(Group::Means),
            );
        }
        if !c.is_frozen(Group::Scales) {
            update(
                params.log_scales.as_flattened_mut(),
                grads.log_scales.as_flattened(),
                m.log_scales.as_flattened_mut(),
                v.log_scales.as_flattened_mut(),
                lr(Group::Scales),
            );
        }
        if !c.is_frozen(Group::Rotations) {
            update(
                params.rotations.as_flattened_mut(),
                grads.rotations.as_flattened(),
                m.rotations.as_flattened_mut(),
                v.rotations.as_flattened_mut(),
                lr(Group::Rotations),
            );
        }
        if !c.is_frozen(Group::Opacity) {
            update(
                &mut params.opacity_logits,
                &grads.opacity_logits,
                &mut m.opacity_logits,
                &mut v.opacity_logits,
                lr(Group::Opacity),
            );
        }
        let (dc_frozen, rest_frozen) = (c.is_frozen(Group::ShDc), c.is_frozen(Group::ShRest));
        if !(dc_frozen && rest_frozen) {
            // Interleaved per Gaussian: the first 3 values are DC, the rest are bands 1..3.
            let per = params.coeffs_per_channel() * 3;
            let (dc, rest) = (lr(Group::ShDc), lr(Group::ShRest));
            // Chunks of whole Gaussians; within each, DC and rest are separate zipped runs.
            let chunk = per * (CHUNK / per).max(1);
            params
                .sh
                .par_chunks_mut(chunk)
                .zip(grads.sh.par_chunks(chunk))
                .zip(m.sh.par_chunks_mut(chunk))
                .zip(v.sh.par_chunks_mut(chunk))
                .for_each(|(((p, g), m), v)| {
                    let runs = p
                        .chunks_exact_mut(per)
                        .zip(g.chunks_exact(per))
                        .zip(m.chunks_exact_mut(per))
                        .zip(v.chunks_exact_mut(per));
                    for (((p, g), m), v) in runs {
                        let (pd, pr) = p.split_at_mut(3);
                        let (md, mr) = m.split_at_mut(3);
                        let (vd, vr) = v.split_at_mut(3);
                        let (gd, gr) = g.split_at(3);
                        if !dc_frozen {
                            for (((p, &g), m), v) in pd.iter_mut().zip(gd).zip(md.iter_mut()).zip(vd.iter_mut()) {
                                dc.apply(p, g, m, v, dc.lr);
                            }
                        }
                        if !rest_frozen {
                            for (((p, &g), m), v) in pr.iter_mut().zip(gr).zip(mr.iter_mut()).zip(vr.iter_mut()) {
                                rest.apply(p, g, m, v, rest.lr);
                            }
                        }
                    }
                });
        }
        self.step += 1;
    }

    /// Zeroes the opacity moments (after an opacity reset, as INRIA does).
    pub fn reset_opacity_state(&mut self) {
        self.m.opacity_logits.fill(0.0);
        self.v.opacity_logits.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(n: usize) -> Gaussians<f32> {
        Gaussians {
            sh_degree: 1,
            means: (0..n).map(|i| [i as f32, 1.0, -1.0]).collect(),
            log_scales: vec![[-2.0; 3]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacity_logits: vec![0.5; n],
            sh: (0..n * 12).map(|i| i as f32 * 0.01).collect(),
        }
    }

    /// Gradient of 0.5 |p - target|^2 over every raw parameter.
    fn quad_grad(p: &Gaussians<f32>, target: &Gaussians<f32>) -> Gaussians<f32> {
        let d3 = |a: &[[f32; 3]], b: &[[f32; 3]]| {
            a.iter().zip(b).map(|(x, y)| [x[0] - y[0], x[1] - y[1], x[2] - y[2]]).collect()
        };
        Gaussians {
            sh_degree: p.sh_degree,
            means: d3(&p.means, &target.means),
            log_scales: d3(&p.log_scales, &target.log_scales),
            rotations: p
                .rotations
                .iter()
                .zip(&target.rotations)
                .map(|(x, y)| [0, 1, 2, 3].map(|k| x[k] - y[k]))
                .collect(),
            opacity_logits: p.opacity_logits.iter().zip(&target.opacity_logits).map(|(x, y)| x - y).collect(),
            sh: p.sh.iter().zip(&target.sh).map(|(x, y)| x - y).collect(),
        }
    }

    #[test]
    fn constant_gradient_moves_each_group_by_its_learning_rate() {
        // With a constant gradient, m_hat = g and v_hat = g^2: every step moves by lr exactly.
        let mut p = scene(3);
        let start = p.clone();
        let mut adam = Adam::new(AdamConfig::inria(2.0), &p);
        let mut g = zeros_like(&p);
        g.means.iter_mut().for_each(|m| *m = [0.5, -2.0, 3.0]);
        g.opacity_logits.fill(-1.0);
        g.sh.fill(0.25);
        for _ in 0..4 {
            adam.step(&mut p, &g);
        }
        let lr = &adam.config.lr;
        let means_total: f64 = (0..4).map(|s| lr.at(Group::Means, s)).sum();
        assert!(((start.means[1][0] - p.means[1][0]) as f64 - means_total).abs() < 1e-7);
        assert!(((p.means[1][1] - start.means[1][1]) as f64 - means_total).abs() < 1e-7);
        assert!(((p.opacity_logits[0] - start.opacity_logits[0]) as f64 - 4.0 * 0.05).abs() < 1e-6);
        assert!(((start.sh[0] - p.sh[0]) as f64 - 4.0 * 2.5e-3).abs() < 1e-6);
        assert!(((start.sh[5] - p.sh[5]) as f64 - 4.0 * 2.5e-3 / 20.0).abs() < 1e-6);
        // Zero gradient: scales and rotations do not move.
        assert_eq!(p.log_scales, start.log_scales);
        assert_eq!(p.rotations, start.rotations);
    }

    #[test]
    fn quadratic_matches_the_closed_form_recurrence() {
        let mut p = scene(2);
        let mut target = scene(2);
        target.opacity_logits = vec![-1.0, 2.0];
        let mut config = AdamConfig::inria(1.0);
        config.lr.opacity = 0.3;
        let mut adam = Adam::new(config, &p);
        // Scalar Adam in f64 for opacity 0 (start 0.5, target -1).
        let (mut x, mut m, mut v) = (0.5f64, 0.0f64, 0.0f64);
        for t in 1..=6 {
            let g = quad_grad(&p, &target);
            adam.step(&mut p, &g);
            let gx = x + 1.0;
            m = 0.9 * m + 0.1 * gx;
            v = 0.999 * v + 0.001 * gx * gx;
            let mhat = m / (1.0 - 0.9f64.powi(t));
            let vhat = v / (1.0 - 0.999f64.powi(t));
            x -= 0.3 * mhat / (vhat.sqrt() + 1e-15);
            assert!((p.opacity_logits[0] as f64 - x).abs() < 1e-5, "step {t}: {} vs {x}", p.opacity_logits[0]);
        }
        // It approaches the minimum.
        assert!((p.opacity_logits[0] + 1.0).abs() < 1.5 - 0.3);
    }

    #[test]
    fn frozen_groups_do_not_move() {
        let mut p = scene(4);
        let start = p.clone();
        let mut target = scene(4);
        target.means.iter_mut().for_each(|m| m[0] += 1.0);
        target.log_scales.iter_mut().for_each(|s| s[1] = 0.0);
        target.rotations.iter_mut().for_each(|r| r[2] = 0.5);
        target.opacity_logits.fill(-3.0);
        target.sh.iter_mut().for_each(|v| *v += 1.0);
        let mut config = AdamConfig::inria(1.0);
        config.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity, Group::ShRest];
        let mut adam = Adam::new(config, &p);
        for _ in 0..5 {
            let g = quad_grad(&p, &target);
            adam.step(&mut p, &g);
        }
        assert_eq!(p.means, start.means);
        assert_eq!(p.log_scales, start.log_scales);
        assert_eq!(p.rotations, start.rotations);
        assert_eq!(p.opacity_logits, start.opacity_logits);
        for i in 0..4 {
            for k in 0..12 {
                let j = i * 12 + k;
                if k < 3 {
                    assert!(p.sh[j] > start.sh[j], "DC must train");
                } else {
                    assert_eq!(p.sh[j], start.sh[j], "rest is frozen");
                }
            }
        }
        assert!(adam.m.means.iter().all(|m| *m == [0.0; 3]), "frozen groups keep no moments");
    }

    #[test]
    fn means_rate_decays_exponentially() {
        let lr = LearningRates::inria(2.0);
        assert!((lr.at(Group::Means, 0) - 3.2e-4).abs() < 1e-12);
        assert!((lr.at(Group::Means, 30_000) - 3.2e-6).abs() < 1e-12);
        assert!((lr.at(Group::Means, 15_000) - 3.2e-5).abs() < 1e-10);
        assert_eq!(lr.at(Group::Means, 90_000), lr.at(Group::Means, 30_000));
        assert_eq!(lr.scaled(0.5).at(Group::Opacity, 9), 0.025);
    }
}
