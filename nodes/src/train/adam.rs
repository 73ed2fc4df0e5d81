//! Adam over the raw Gaussian parameters, one learning rate per parameter
//! group (INRIA's groups and defaults), with groups that can be frozen.
//! The moment estimates are stored as [`Gaussians`] of the same shape as the
//! parameters, so densification reorders them with the same index operation.

use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use crate::raster::simd::Isa;
use crate::splat::{Gaussians, GaussiansMut, GaussiansRef, sh_coeffs};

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
    Gaussians::zeros(g.sh_degree, g.len())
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
    #[inline(always)]
    fn apply(&self, p: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
        *m = self.b1 * *m + (1.0 - self.b1) * g;
        *v = self.b2 * *v + (1.0 - self.b2) * g * g;
        // lr * m_hat / (sqrt(v_hat) + eps), with one division.
        *p -= (self.lr / self.bc1) * *m / (v.sqrt() * self.inv_bc2_sqrt + self.eps);
    }

    /// Zipped iterators: no bounds checks, so the loop vectorises.
    #[inline(always)]
    fn update(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            self.apply(p, g, m, v);
        }
    }
}

/// Gaussians per run when [`Adam::step`] spreads a step over threads.
const RUN: usize = 512;

/// One step's constants for every group: [`AdamStep::apply`] runs it on any run of Gaussians,
/// so a training step can apply each work item's gradients while they are in cache. Every
/// value is updated on its own, so how the Gaussians are cut into runs changes no bits.
#[derive(Clone, Copy)]
pub struct AdamStep {
    /// Per group (in `Group::ALL` order); None when frozen.
    groups: [Option<StepConsts>; 6],
    /// SH coefficients per channel that can have moved: bands above `live_degree` (see
    /// [`Adam::begin_step`]) are skipped.
    live_coeffs: usize,
}

impl AdamStep {
    fn group(&self, g: Group) -> Option<&StepConsts> {
        self.groups[Group::ALL.iter().position(|&x| x == g).expect("every group is listed")].as_ref()
    }

    /// Updates `params`, `m` and `v` (one run of Gaussians) from `grads` (the same run).
    /// Compiled for the vector width the rasteriser's kernels use (`raster::simd`): IEEE
    /// square roots and divisions are exact at any width, and nothing is fused, so every width
    /// gives the same bits. The baseline build runs 4 lanes (SSE2).
    pub fn apply(
        &self,
        grads: GaussiansRef<f32>,
        params: GaussiansMut<f32>,
        m: GaussiansMut<f32>,
        v: GaussiansMut<f32>,
    ) {
        #[cfg(target_arch = "x86_64")]
        match crate::raster::simd::active() {
            // SAFETY: `active` only picks a width this CPU supports.
            Isa::Avx512 => return unsafe { self.apply_avx512(grads, params, m, v) },
            Isa::Avx2 => return unsafe { self.apply_avx2(grads, params, m, v) },
            Isa::Scalar => {}
        }
        self.apply_run(grads, params, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl")]
    unsafe fn apply_avx512(
        &self,
        grads: GaussiansRef<f32>,
        params: GaussiansMut<f32>,
        m: GaussiansMut<f32>,
        v: GaussiansMut<f32>,
    ) {
        self.apply_run(grads, params, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_avx2(
        &self,
        grads: GaussiansRef<f32>,
        params: GaussiansMut<f32>,
        m: GaussiansMut<f32>,
        v: GaussiansMut<f32>,
    ) {
        self.apply_run(grads, params, m, v)
    }

    #[inline(always)]
    fn apply_run(
        &self,
        grads: GaussiansRef<f32>,
        params: GaussiansMut<f32>,
        m: GaussiansMut<f32>,
        v: GaussiansMut<f32>,
    ) {
        assert!(
            grads.len() == params.len() && m.len() == params.len() && v.len() == params.len(),
            "gradient, parameter and moment runs differ in length"
        );
        if let Some(k) = self.group(Group::Means) {
            let m3 = (params.means.as_flattened_mut(), m.means.as_flattened_mut(), v.means.as_flattened_mut());
            k.update(m3.0, grads.means.as_flattened(), m3.1, m3.2);
        }
        if let Some(k) = self.group(Group::Scales) {
            let s3 = (
                params.log_scales.as_flattened_mut(),
                m.log_scales.as_flattened_mut(),
                v.log_scales.as_flattened_mut(),
            );
            k.update(s3.0, grads.log_scales.as_flattened(), s3.1, s3.2);
        }
        if let Some(k) = self.group(Group::Rotations) {
            let r3 =
                (params.rotations.as_flattened_mut(), m.rotations.as_flattened_mut(), v.rotations.as_flattened_mut());
            k.update(r3.0, grads.rotations.as_flattened(), r3.1, r3.2);
        }
        if let Some(k) = self.group(Group::Opacity) {
            k.update(params.opacity_logits, grads.opacity_logits, m.opacity_logits, v.opacity_logits);
        }
        let (dc, rest) = (self.group(Group::ShDc), self.group(Group::ShRest));
        if dc.is_none() && rest.is_none() {
            return;
        }
        // Interleaved per Gaussian: the first 3 values are DC, then bands 1..3.
        let per = params.coeffs_per_channel() * 3;
        let live = self.live_coeffs.min(params.coeffs_per_channel()) * 3;
        let rows = params
            .sh
            .chunks_exact_mut(per)
            .zip(grads.sh.chunks_exact(per))
            .zip(m.sh.chunks_exact_mut(per))
            .zip(v.sh.chunks_exact_mut(per));
        for (((p, g), m), v) in rows {
            let (pd, pr) = p[..live].split_at_mut(3);
            let (md, mr) = m[..live].split_at_mut(3);
            let (vd, vr) = v[..live].split_at_mut(3);
            let (gd, gr) = g[..live].split_at(3);
            if let Some(k) = dc {
                k.update(pd, gd, md, vd);
            }
            if let Some(k) = rest {
                k.update(pr, gr, mr, vr);
            }
        }
    }
}

impl Adam {
    pub fn new(config: AdamConfig, params: &Gaussians<f32>) -> Self {
        Adam { config, step: 0, m: zeros_like(params), v: zeros_like(params) }
    }

    /// The constants of the next step; [`Adam::end_step`] counts it once every Gaussian has
    /// had [`AdamStep::apply`]. `live_degree`: SH bands above it have had nothing but zero
    /// gradients since this optimiser began (the trainer's degree schedule has not reached
    /// them), so their moments are 0 and a step leaves them, and their parameters, exactly as
    /// they are: they are skipped.
    pub fn begin_step(&self, live_degree: u32) -> AdamStep {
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
        AdamStep {
            groups: Group::ALL
                .map(|g| (!c.is_frozen(g)).then(|| StepConsts { lr: c.lr.at(g, self.step) as f32, ..base })),
            live_coeffs: sh_coeffs(live_degree.min(3)),
        }
    }

    pub fn end_step(&mut self) {
        self.step += 1;
    }

    /// One Adam step of every unfrozen group. `grads` has the shape of `params`.
    pub fn step(&mut self, params: &mut Gaussians<f32>, grads: &Gaussians<f32>) {
        assert_eq!(params.len(), grads.len(), "gradient count differs from the Gaussian count");
        assert_eq!(params.len(), self.m.len(), "optimiser state was not kept in step with densification");
        let k = self.begin_step(params.sh_degree);
        let runs = params
            .view_mut()
            .chunks(RUN)
            .into_par_iter()
            .zip(self.m.view_mut().chunks(RUN))
            .zip(self.v.view_mut().chunks(RUN))
            .enumerate();
        runs.for_each(|(r, ((p, m), v))| {
            let first = r * RUN;
            k.apply(grads.run(first, p.len()), p, m, v);
        });
        self.end_step();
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
    fn bands_above_the_live_degree_are_skipped_with_the_bytes_of_a_full_step() {
        // Degree 2: bands 1 and 2 have had zero gradients (moments 0), so a step that skips
        // them must leave everything as a full step does, whatever values the parameters hold.
        let n = 5;
        let mut p = Gaussians { sh_degree: 2, ..scene(n) };
        p.sh = (0..n * 27).map(|i| (i as f32 * 0.37).sin()).collect();
        p.sh[4] = -0.0;
        let mut g = quad_grad(&p, &scene(n));
        g.sh = (0..n * 27).map(|i| if i % 27 < 3 { 0.1 * (i as f32).cos() } else { 0.0 }).collect();
        let mut full = Adam::new(AdamConfig::inria(1.0), &p);
        let mut skipping = full.clone();
        let (mut p_full, mut p_skip) = (p.clone(), p.clone());
        for _ in 0..3 {
            full.step(&mut p_full, &g);
            let k = skipping.begin_step(0);
            let [m, v] = [&mut skipping.m, &mut skipping.v];
            k.apply(g.view(), p_skip.view_mut(), m.view_mut(), v.view_mut());
            skipping.end_step();
        }
        let bits = |g: &Gaussians<f32>| g.sh.iter().chain(&g.opacity_logits).map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&p_skip), bits(&p_full));
        assert_eq!(bits(&skipping.m), bits(&full.m));
        assert_eq!(bits(&skipping.v), bits(&full.v));
        assert_ne!(p_full.sh[0], p.sh[0], "DC trains");
        // With gradients on band 1, live degree 1 moves it and leaves band 2 alone.
        g.sh[3] = 0.5;
        let k = skipping.begin_step(1);
        let before = p_skip.clone();
        k.apply(g.view(), p_skip.view_mut(), skipping.m.view_mut(), skipping.v.view_mut());
        assert_ne!(p_skip.sh[3], before.sh[3]);
        assert!((12..27).all(|i| p_skip.sh[i].to_bits() == before.sh[i].to_bits()));
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_vector_width_gives_the_bits_of_the_baseline_build() {
        // Degree 3 and an odd count, so the vector loops have tails; values over twelve orders
        // of magnitude, zeros and -0; moments from a few steps. A width whose square root,
        // division or operation order differed would show in some bit.
        let n = 37;
        let wave = |i: usize, k: f32| (i as f32 * k).sin() * 10f32.powi((i % 13) as i32 - 8);
        let mut p = Gaussians { sh_degree: 3, ..scene(n) };
        p.sh = (0..n * 48).map(|i| wave(i, 0.37)).collect();
        let mut g = quad_grad(&p, &Gaussians { sh: vec![0.0; n * 48], ..p.clone() });
        g.sh.iter_mut().enumerate().for_each(|(i, v)| *v = if i % 11 == 0 { -0.0 } else { wave(i, 0.91) });
        g.means.iter_mut().enumerate().for_each(|(i, v)| *v = [wave(i, 1.3), 0.0, wave(i, 2.1)]);
        let mut adam = Adam::new(AdamConfig::inria(1.0), &p);
        for _ in 0..3 {
            adam.step(&mut p, &g);
        }
        let k = adam.begin_step(3);
        let bits = Gaussians::<f32>::bits;
        type Apply<'a> = dyn Fn(GaussiansRef<f32>, GaussiansMut<f32>, GaussiansMut<f32>, GaussiansMut<f32>) + 'a;
        let run = |apply: &Apply| {
            let (mut p, mut m, mut v) = (p.clone(), adam.m.clone(), adam.v.clone());
            apply(g.view(), p.view_mut(), m.view_mut(), v.view_mut());
            [bits(&p), bits(&m), bits(&v)]
        };
        let baseline = run(&|g, p, m, v| k.apply_run(g, p, m, v));
        assert_ne!(baseline[0], bits(&p), "the step moves the parameters");
        let mut widths = 0;
        if Isa::Avx2.supported() {
            // SAFETY: the CPU has AVX2.
            assert_eq!(run(&|g, p, m, v| unsafe { k.apply_avx2(g, p, m, v) }), baseline, "avx2");
            widths += 1;
        }
        if Isa::Avx512.supported() {
            // SAFETY: the CPU has AVX-512.
            assert_eq!(run(&|g, p, m, v| unsafe { k.apply_avx512(g, p, m, v) }), baseline, "avx512");
            widths += 1;
        }
        if widths < 2 {
            eprintln!("this CPU runs {widths} of the 2 vector widths; only those are compared");
        }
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
