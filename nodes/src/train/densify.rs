//! INRIA's adaptive density control: clone small Gaussians and split large
//! ones where the view-space positional gradient is high, prune transparent
//! (and, later, oversized) ones, and periodically reset opacity. Every
//! operation is one index gather applied alike to the parameters and to the
//! Adam moments, so optimiser state stays aligned; new Gaussians start with
//! zero moments.

use glam::{DMat3, DVec3};
use rand::Rng;

use crate::geometry::quat_wxyz_to_mat3;
use crate::raster::GaussianGrads;
use crate::splat::Gaussians;
use crate::splat::quant::sigmoid;
use crate::train::adam::Adam;

#[derive(Clone, Debug, PartialEq)]
pub struct DensifyConfig {
    /// Densify at steps from_step < s < until_step with s % interval == 0.
    pub from_step: u64,
    pub until_step: u64,
    pub interval: u64,
    /// Mean view-space gradient norm (NDC units, as INRIA measures it) that triggers densification.
    pub grad_threshold: f64,
    /// Gaussians larger than this fraction of the extent are split, smaller ones cloned.
    pub percent_dense: f64,
    pub min_opacity: f64,
    /// Opacity is reset to at most `reset_opacity` every this many steps.
    pub opacity_reset_interval: u64,
    pub reset_opacity: f64,
    /// After the first opacity reset, prune Gaussians wider than this on screen (pixels)...
    pub max_screen_radius: f64,
    /// ...or larger than this fraction of the extent in world space.
    pub max_world_scale: f64,
    /// Hard cap on the Gaussian count (a CPU budget); the highest gradients densify first.
    pub max_gaussians: usize,
}

impl Default for DensifyConfig {
    fn default() -> Self {
        DensifyConfig {
            from_step: 500,
            until_step: 15_000,
            interval: 100,
            grad_threshold: 2e-4,
            percent_dense: 0.01,
            min_opacity: 0.005,
            opacity_reset_interval: 3000,
            reset_opacity: 0.01,
            max_screen_radius: 20.0,
            max_world_scale: 0.1,
            max_gaussians: 1_000_000,
        }
    }
}

impl DensifyConfig {
    /// Does density control run after step `s` (1-based)?
    pub fn densifies_at(&self, s: u64) -> bool {
        s > self.from_step && s < self.until_step && s.is_multiple_of(self.interval)
    }
    /// Does opacity reset after step `s` (1-based)?
    pub fn resets_opacity_at(&self, s: u64) -> bool {
        s < self.until_step && self.opacity_reset_interval > 0 && s.is_multiple_of(self.opacity_reset_interval)
    }
}

/// Per-Gaussian statistics gathered between density-control steps.
#[derive(Clone, Debug, Default)]
pub struct DensifyStats {
    pub grad_sum: Vec<f64>,
    pub count: Vec<u32>,
    pub max_radius: Vec<f32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> Self {
        DensifyStats { grad_sum: vec![0.0; n], count: vec![0; n], max_radius: vec![0.0; n] }
    }

    /// Adds one view's gradients. INRIA measures the positional gradient in NDC,
    /// which scales pixel x by W/2 and y by H/2; without the vector we use (W + H) / 4.
    pub fn add(&mut self, grads: &GaussianGrads<f32>, width: u32, height: u32) {
        let (sx, sy) = (width as f64 / 2.0, height as f64 / 2.0);
        let have_vec = grads.mean2d.len() == self.count.len();
        for i in 0..self.count.len() {
            if grads.visible[i] {
                let g = if have_vec {
                    let [gx, gy] = grads.mean2d[i];
                    ((gx as f64 * sx).powi(2) + (gy as f64 * sy).powi(2)).sqrt()
                } else {
                    grads.mean2d_norm[i] as f64 * (sx + sy) / 2.0
                };
                self.grad_sum[i] += g;
                self.count[i] += 1;
                self.max_radius[i] = self.max_radius[i].max(grads.radius[i]);
            }
        }
    }

    pub fn mean_grad(&self, i: usize) -> f64 {
        if self.count[i] == 0 { 0.0 } else { self.grad_sum[i] / self.count[i] as f64 }
    }
}

/// What one density-control step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
}

/// The Gaussians at `idx`, in that order (indices may repeat).
pub fn gather<T: Copy>(g: &Gaussians<T>, idx: &[usize]) -> Gaussians<T> {
    let per = g.coeffs_per_channel() * 3;
    let mut sh = Vec::with_capacity(idx.len() * per);
    for &i in idx {
        sh.extend_from_slice(&g.sh[i * per..(i + 1) * per]);
    }
    Gaussians {
        sh_degree: g.sh_degree,
        means: idx.iter().map(|&i| g.means[i]).collect(),
        log_scales: idx.iter().map(|&i| g.log_scales[i]).collect(),
        rotations: idx.iter().map(|&i| g.rotations[i]).collect(),
        opacity_logits: idx.iter().map(|&i| g.opacity_logits[i]).collect(),
        sh,
    }
}

/// Zeroes every parameter of Gaussians `from..`.
fn zero_from(g: &mut Gaussians<f32>, from: usize) {
    let per = g.coeffs_per_channel() * 3;
    g.means[from..].fill([0.0; 3]);
    g.log_scales[from..].fill([0.0; 3]);
    g.rotations[from..].fill([0.0; 4]);
    g.opacity_logits[from..].fill(0.0);
    g.sh[from * per..].fill(0.0);
}

/// Applies one gather to the parameters and the optimiser state; Gaussians at
/// positions >= `fresh_from` get zero moments.
fn apply(g: &mut Gaussians<f32>, adam: &mut Adam, idx: &[usize], fresh_from: usize) {
    *g = gather(g, idx);
    adam.m = gather(&adam.m, idx);
    adam.v = gather(&adam.v, idx);
    zero_from(&mut adam.m, fresh_from);
    zero_from(&mut adam.v, fresh_from);
}

/// A standard normal sample (Box-Muller; rand_distr is not worth a dependency).
fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn max_scale(g: &Gaussians<f32>, i: usize) -> f64 {
    g.log_scales[i].iter().fold(f64::MIN, |m, &s| m.max((s as f64).exp()))
}

/// Split children per Gaussian, and the factor their scales shrink by (INRIA: 0.8 N).
pub const SPLIT_CHILDREN: usize = 2;
pub const SPLIT_SCALE_DIVISOR: f64 = 0.8 * SPLIT_CHILDREN as f64;

/// Clone, split, then prune. `prune_large` enables the screen- and world-size
/// pruning (INRIA: after the first opacity reset). Resets `stats`.
pub fn densify_and_prune(
    g: &mut Gaussians<f32>,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    cfg: &DensifyConfig,
    extent: f64,
    prune_large: bool,
    rng: &mut impl Rng,
) -> DensifyReport {
    densify_and_prune_in(g, adam, stats, cfg, extent, prune_large, rng, None)
}

/// [`densify_and_prune`] restricted to `region` (one flag per Gaussian, None: everywhere):
/// only Gaussians in it are cloned, split or pruned; the flags follow the Gaussians, and
/// clones and children are in the region.
#[allow(clippy::too_many_arguments)]
pub fn densify_and_prune_in(
    g: &mut Gaussians<f32>,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    cfg: &DensifyConfig,
    extent: f64,
    prune_large: bool,
    rng: &mut impl Rng,
    mut region: Option<&mut Vec<bool>>,
) -> DensifyReport {
    let n = g.len();
    assert_eq!(stats.count.len(), n, "densification statistics are out of step with the Gaussians");
    if let Some(r) = &region {
        assert_eq!(r.len(), n, "the density-control region is out of step with the Gaussians");
    }
    let inside = |r: &Option<&mut Vec<bool>>, i: usize| r.as_ref().is_none_or(|r| r[i]);
    // Candidates by descending gradient (index breaks ties), so a capped budget goes to the worst.
    let mut cand: Vec<usize> =
        (0..n).filter(|&i| inside(&region, i) && stats.mean_grad(i) >= cfg.grad_threshold).collect();
    cand.sort_by(|&a, &b| stats.mean_grad(b).total_cmp(&stats.mean_grad(a)).then(a.cmp(&b)));
    cand.truncate(cfg.max_gaussians.saturating_sub(n));
    let big = cfg.percent_dense * extent;
    let (mut clones, mut splits): (Vec<usize>, Vec<usize>) = cand.into_iter().partition(|&i| max_scale(g, i) <= big);
    clones.sort_unstable();
    splits.sort_unstable();

    let mut is_split = vec![false; n];
    splits.iter().for_each(|&i| is_split[i] = true);
    let mut idx: Vec<usize> = (0..n).filter(|&i| !is_split[i]).collect();
    let kept = idx.len();
    idx.extend_from_slice(&clones);
    let first_child = idx.len();
    for &i in &splits {
        idx.extend(std::iter::repeat_n(i, SPLIT_CHILDREN));
    }
    let radius: Vec<f32> =
        idx.iter().enumerate().map(|(j, &i)| if j < first_child { stats.max_radius[i] } else { 0.0 }).collect();
    apply(g, adam, &idx, kept);
    if let Some(r) = region.as_mut() {
        let gathered: Vec<bool> = idx.iter().map(|&i| r[i]).collect();
        **r = gathered;
    }
    // Children: positions sampled from the parent's Gaussian, scales shrunk.
    let shrink = SPLIT_SCALE_DIVISOR.ln() as f32;
    for j in first_child..g.len() {
        let r = quat_wxyz_to_mat3(g.rotations[j].map(f64::from)).unwrap_or(DMat3::IDENTITY);
        let s = g.log_scales[j].map(|v| (v as f64).exp());
        let local = DVec3::new(normal(rng) * s[0], normal(rng) * s[1], normal(rng) * s[2]);
        let offset = r * local;
        for a in 0..3 {
            g.means[j][a] += offset[a] as f32;
        }
        g.log_scales[j] = g.log_scales[j].map(|v| v - shrink);
    }

    let keep: Vec<usize> = (0..g.len())
        .filter(|&i| {
            if !inside(&region, i) {
                return true;
            }
            let transparent = sigmoid(f64::from(g.opacity_logits[i])) < cfg.min_opacity;
            let large = prune_large
                && (radius[i] as f64 > cfg.max_screen_radius || max_scale(g, i) > cfg.max_world_scale * extent);
            !(transparent || large)
        })
        .collect();
    let pruned = g.len() - keep.len();
    if pruned > 0 {
        apply(g, adam, &keep, keep.len());
        if let Some(r) = region.as_mut() {
            let kept: Vec<bool> = keep.iter().map(|&i| r[i]).collect();
            **r = kept;
        }
    }
    *stats = DensifyStats::new(g.len());
    DensifyReport { cloned: clones.len(), split: splits.len(), pruned }
}

/// Sets every opacity to min(opacity, `max`) and zeroes its Adam moments (INRIA).
pub fn reset_opacity(g: &mut Gaussians<f32>, adam: &mut Adam, max: f64) {
    reset_opacity_in(g, adam, max, None);
}

/// [`reset_opacity`] for the Gaussians of `region` only (None: all). Moments of the others
/// are zero anyway when they never train.
pub fn reset_opacity_in(g: &mut Gaussians<f32>, adam: &mut Adam, max: f64, region: Option<&[bool]>) {
    let cap = (max / (1.0 - max)).ln() as f32;
    for (i, o) in g.opacity_logits.iter_mut().enumerate() {
        if region.is_none_or(|r| r[i]) {
            *o = o.min(cap);
        }
    }
    adam.reset_opacity_state();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::adam::AdamConfig;
    use rand::SeedableRng;

    /// Gaussian i has mean (i, 0, 0), scale exp(log_scale), SH value i + k / 100.
    fn scene(log_scales: &[f32], opacities: &[f32]) -> Gaussians<f32> {
        let n = log_scales.len();
        Gaussians {
            sh_degree: 1,
            means: (0..n).map(|i| [i as f32, 0.0, 0.0]).collect(),
            log_scales: log_scales.iter().map(|&s| [s, s - 1.0, s - 2.0]).collect(),
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacity_logits: opacities.to_vec(),
            sh: (0..n * 12).map(|j| (j / 12) as f32 + (j % 12) as f32 / 100.0).collect(),
        }
    }

    fn adam_with_state(g: &Gaussians<f32>) -> Adam {
        let mut adam = Adam::new(AdamConfig::inria(1.0), g);
        // Moments tagged with the Gaussian index + 1 so we can follow them.
        for i in 0..g.len() {
            let t = (i + 1) as f32;
            adam.m.means[i] = [t; 3];
            adam.v.opacity_logits[i] = t;
            adam.m.sh[i * 12 + 4] = t;
        }
        adam
    }

    #[test]
    fn clone_split_prune_keep_parameters_and_state_aligned() {
        // Extent 10, so split above scale 0.1: 0 small with a high gradient (cloned),
        // 1 large with a high gradient (split), 2 low gradient (kept), 3 transparent (pruned).
        let ln = |v: f32| v.ln();
        let mut g = scene(&[ln(0.05), ln(0.5), ln(0.05), ln(0.05)], &[0.0, 1.0, 2.0, -8.0]);
        let mut adam = adam_with_state(&g);
        let mut stats = DensifyStats::new(4);
        stats.grad_sum = vec![3e-4 * 2.0, 5e-4, 1e-4, 1e-4];
        stats.count = vec![2, 1, 1, 1];
        let cfg = DensifyConfig::default();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let rep = densify_and_prune(&mut g, &mut adam, &mut stats, &cfg, 10.0, false, &mut rng);
        assert_eq!(rep, DensifyReport { cloned: 1, split: 1, pruned: 1 });
        g.check_shapes().unwrap();
        adam.m.check_shapes().unwrap();
        adam.v.check_shapes().unwrap();
        // Order: originals 0, 2 (1 split away, 3 pruned), clone of 0, two children of 1.
        assert_eq!(g.len(), 5);
        assert_eq!(stats.count.len(), 5);
        let origin: Vec<f32> = (0..5).map(|i| g.sh[i * 12]).collect();
        assert_eq!(origin, vec![0.0, 2.0, 0.0, 1.0, 1.0]);
        assert!((g.sh[12 * 3 + 11] - 1.11).abs() < 1e-6, "children copy the parent's colour");
        assert_eq!(g.opacity_logits, vec![0.0, 2.0, 0.0, 1.0, 1.0]);
        // Moments follow survivors; clones and children start from zero.
        assert_eq!(adam.m.means[0], [1.0; 3]);
        assert_eq!(adam.m.means[1], [3.0; 3]);
        assert_eq!(adam.v.opacity_logits, vec![1.0, 3.0, 0.0, 0.0, 0.0]);
        assert_eq!(adam.m.sh[4], 1.0);
        assert_eq!(adam.m.sh[12 + 4], 3.0);
        assert!(adam.m.sh[24..].iter().all(|&v| v == 0.0));
        // The clone is an exact copy; children have scale / 1.6 and moved positions.
        assert_eq!(g.means[2], [0.0, 0.0, 0.0]);
        assert_eq!(g.log_scales[2], g.log_scales[0]);
        for j in [3, 4] {
            for a in 0..3 {
                let ratio = (0.5f32.ln() - a as f32).exp() / g.log_scales[j][a].exp();
                assert!((ratio - 1.6).abs() < 1e-5, "axis {a}: ratio {ratio}");
            }
            assert_ne!(g.means[j], [1.0, 0.0, 0.0]);
            assert!((g.means[j][0] - 1.0).abs() < 0.5 * 5.0, "children stay near the parent");
        }
        assert_ne!(g.means[3], g.means[4]);
    }

    #[test]
    fn a_region_limits_clone_split_and_prune_and_follows_the_gaussians() {
        // As above, but Gaussian 0 (would be cloned) and 3 (would be pruned) lie outside the region.
        let ln = |v: f32| v.ln();
        let mut g = scene(&[ln(0.05), ln(0.5), ln(0.05), ln(0.05)], &[0.0, 1.0, 2.0, -8.0]);
        let before = g.clone();
        let mut adam = adam_with_state(&g);
        let mut stats = DensifyStats::new(4);
        stats.grad_sum = vec![3e-4 * 2.0, 5e-4, 1e-4, 1e-4];
        stats.count = vec![2, 1, 1, 1];
        let mut region = vec![false, true, true, false];
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let cfg = DensifyConfig::default();
        let rep = densify_and_prune_in(&mut g, &mut adam, &mut stats, &cfg, 10.0, false, &mut rng, Some(&mut region));
        assert_eq!(rep, DensifyReport { cloned: 0, split: 1, pruned: 0 });
        // Kept 0, 2, 3 (1 split away), then 1's two children, which are in the region.
        assert_eq!(g.len(), 5);
        assert_eq!(region, vec![false, true, false, true, true]);
        assert_eq!(g.means[0], before.means[0]);
        assert_eq!(g.opacity_logits[2], before.opacity_logits[3], "the transparent Gaussian outside stays");
        // Opacity reset caps only the region.
        reset_opacity_in(&mut g, &mut adam, 0.01, Some(&region));
        assert_eq!(g.opacity_logits[0], 0.0);
        assert!(g.opacity_logits[1] < -4.0 && g.opacity_logits[3] < -4.0);
    }

    #[test]
    fn large_gaussians_are_pruned_only_when_asked() {
        let ln = |v: f32| v.ln();
        let g0 = scene(&[ln(0.05), ln(2.0), ln(0.05)], &[0.0, 0.0, 0.0]);
        let mut stats = DensifyStats::new(3);
        stats.max_radius = vec![5.0, 5.0, 40.0];
        let cfg = DensifyConfig::default();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        for (prune_large, expect) in [(false, 3), (true, 1)] {
            let mut g = g0.clone();
            let mut adam = adam_with_state(&g);
            let mut s = stats.clone();
            let rep = densify_and_prune(&mut g, &mut adam, &mut s, &cfg, 10.0, prune_large, &mut rng);
            assert_eq!(g.len(), expect);
            assert_eq!(rep.pruned, 3 - expect);
            assert_eq!(adam.m.len(), expect);
        }
    }

    #[test]
    fn budget_caps_growth_by_gradient() {
        let ln = |v: f32| v.ln();
        let mut g = scene(&[ln(0.05); 4], &[0.0; 4]);
        let mut adam = adam_with_state(&g);
        let mut stats = DensifyStats::new(4);
        stats.grad_sum = vec![3e-4, 9e-4, 5e-4, 1e-3];
        stats.count = vec![1; 4];
        let cfg = DensifyConfig { max_gaussians: 6, ..Default::default() };
        let rep =
            densify_and_prune(&mut g, &mut adam, &mut stats, &cfg, 10.0, false, &mut rand_pcg::Pcg64::seed_from_u64(0));
        assert_eq!(rep.cloned, 2);
        assert_eq!(g.len(), 6);
        // The two highest gradients (3 and 1) were cloned, in index order.
        assert_eq!(g.means[4][0], 1.0);
        assert_eq!(g.means[5][0], 3.0);
    }

    #[test]
    fn opacity_reset_caps_and_clears_moments() {
        let mut g = scene(&[0.0; 3], &[3.0, -6.0, 0.0]);
        let mut adam = adam_with_state(&g);
        reset_opacity(&mut g, &mut adam, 0.01);
        assert!((sigmoid(f64::from(g.opacity_logits[0])) - 0.01).abs() < 1e-6);
        assert_eq!(g.opacity_logits[1], -6.0);
        assert!(adam.v.opacity_logits.iter().all(|&v| v == 0.0));
        assert_eq!(adam.m.means[1], [2.0; 3], "other moments untouched");
    }

    #[test]
    fn schedule() {
        let c = DensifyConfig::default();
        assert!(!c.densifies_at(500) && c.densifies_at(600) && !c.densifies_at(650) && !c.densifies_at(15_000));
        assert!(c.resets_opacity_at(3000) && !c.resets_opacity_at(3100) && !c.resets_opacity_at(15_000));
    }
}
