//! The training loop, generic over the rasteriser and the loss: fine-tuning an
//! existing splat on (edited) views, or training from scratch with density control.

use anyhow::{Result, bail, ensure};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use crate::artifact::Image;
use crate::camera::Camera;
use crate::node::Progress;
use crate::raster::{GaussianGrads, OutputGrads, Rasterizer, RenderSettings};
use crate::splat::{Gaussians, GaussiansMut};
use crate::train::adam::{Adam, AdamConfig};
use crate::train::densify::{self, DensifyConfig, DensifyReport, DensifyStats};
use crate::train::loss::{ImageLoss, psnr};

/// One training target: what the camera should see, optionally weighted per pixel.
#[derive(Clone, Copy)]
pub struct TrainView<'a> {
    pub camera: &'a Camera,
    pub target: &'a Image,
    pub mask: Option<&'a Image>,
    /// Coverage of the target (1 channel, 0..1), for views whose images were
    /// transparent: lets `random_background` re-composite the target each step.
    pub alpha: Option<&'a Image>,
}

#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub iters: u64,
    /// Seeds the view order and split sampling.
    pub seed: u64,
    pub adam: AdamConfig,
    /// Background composited behind the Gaussians (match the targets' background).
    pub background: [f64; 3],
    /// Density control (from-scratch training); None keeps the Gaussian set fixed.
    pub densify: Option<DensifyConfig>,
    /// Raise the rendered SH degree by one every this many steps; 0 uses all bands at once.
    pub sh_degree_interval: u64,
    /// Scene extent (camera radius) for learning rates and densification thresholds.
    pub extent: f64,
    /// Each step, views with an `alpha` are composited onto a fresh uniform random
    /// background and rendered over the same one, so nothing in the scene can stand
    /// in for the background (no floaters painted in its colour, no see-through surfaces).
    pub random_background: bool,
    /// Weight of an L1 penalty on the mean opacity (3DGS-MCMC's regulariser): Gaussians
    /// the data hardly supports fade out and are pruned. 0 turns it off.
    pub opacity_reg: f64,
    /// Only these Gaussians train (None: all). The others keep their exact bytes (zero
    /// gradients, so Adam moves nothing), and density control clones, splits and prunes
    /// only inside the set; Gaussians made from trainable ones are trainable.
    pub trainable: Option<Vec<bool>>,
}

impl TrainConfig {
    /// INRIA defaults for a scene of `extent`, without densification.
    pub fn new(iters: u64, seed: u64, extent: f64) -> Self {
        TrainConfig {
            iters,
            seed,
            adam: AdamConfig::inria(extent),
            background: [0.0; 3],
            densify: None,
            sh_degree_interval: 1000,
            extent,
            random_background: false,
            opacity_reg: 0.0,
            trainable: None,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainSummary {
    pub steps: u64,
    /// Exponential moving average of the loss (weight 0.4 on the newest, as INRIA logs).
    pub loss_ema: f64,
    /// Mean PSNR of the last views.len() steps (each view rendered before its update).
    pub train_psnr: f64,
    pub gaussians: usize,
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
}

/// INRIA's scene extent: 1.1 times the largest distance of a camera centre from their mean.
/// Falls back to 1 for a single camera (or coincident ones).
pub fn scene_extent<'a>(cameras: impl IntoIterator<Item = &'a Camera>) -> f64 {
    let centers: Vec<[f64; 3]> = cameras.into_iter().map(|c| c.center()).collect();
    if centers.is_empty() {
        return 1.0;
    }
    let n = centers.len() as f64;
    let mean = [0, 1, 2].map(|a| centers.iter().map(|c| c[a]).sum::<f64>() / n);
    let radius =
        centers.iter().map(|c| (0..3).map(|a| (c[a] - mean[a]).powi(2)).sum::<f64>().sqrt()).fold(0.0, f64::max);
    if radius > 1e-9 { 1.1 * radius } else { 1.0 }
}

/// Indices of training and held-out views: views 0, 8, 16, ... are held out.
pub fn holdout_split(n: usize) -> (Vec<usize>, Vec<usize>) {
    (0..n).partition(|i| i % 8 != 0)
}

pub(crate) fn check_views(views: &[TrainView]) -> Result<()> {
    ensure!(!views.is_empty(), "no views to train on");
    for (i, v) in views.iter().enumerate() {
        let (w, h) = (v.camera.width, v.camera.height);
        ensure!(w > 0 && h > 0, "view {i}: camera is {w}x{h}");
        ensure!(
            (v.target.width, v.target.height) == (w, h),
            "view {i}: target image is {}x{} but its camera is {w}x{h}",
            v.target.width,
            v.target.height
        );
        ensure!(v.target.channels >= 3, "view {i}: target image has {} channels, needs RGB", v.target.channels);
        if let Some(a) = v.alpha {
            ensure!(
                (a.width, a.height, a.channels) == (w, h, 1),
                "view {i}: alpha is {}x{}x{} but its camera is {w}x{h} (one channel)",
                a.width,
                a.height,
                a.channels
            );
        }
        if let Some(m) = v.mask {
            ensure!(
                (m.width, m.height) == (w, h),
                "view {i}: mask is {}x{} but its camera is {w}x{h}",
                m.width,
                m.height
            );
        }
    }
    Ok(())
}

pub(crate) fn settings(cfg: &TrainConfig, g: &Gaussians<f32>, step: u64) -> RenderSettings {
    let active = step.checked_div(cfg.sh_degree_interval).map(|d| (d as u32).min(g.sh_degree));
    RenderSettings { background: cfg.background, active_sh_degree: active }
}

/// The last step with density control: the final 10% of the run (at least one
/// interval) is left to settle, so the result is never caught right after a split
/// or an opacity reset (INRIA's 7k/30k schedules end the same way).
pub fn density_stop(d: &DensifyConfig, iters: u64) -> u64 {
    d.until_step.min(iters.saturating_sub((iters / 10).max(d.interval)))
}

/// A loss that may depend on the view being trained (index into the `views` given to
/// [`train_views`]): the texture stage adds NNFM terms on each view's edited parts.
pub trait ViewLoss: Send + Sync {
    fn eval(&self, view: usize, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)>;
}

/// The same image loss for every view.
struct EveryView<'a>(&'a dyn ImageLoss);

impl ViewLoss for EveryView<'_> {
    fn eval(&self, _: usize, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        self.0.eval(rendered, target, mask)
    }
}

/// Zeroes every gradient of the Gaussians `trainable` leaves out.
pub fn keep_trainable(grads: &mut GaussianGrads<f32>, trainable: &[bool]) {
    keep_trainable_params(grads.params.view_mut(), trainable);
    keep_trainable_screen(grads, trainable);
}

/// Zeroes the parameter gradients (a run of Gaussians, `trainable` indexed from its first)
/// of the Gaussians `trainable` leaves out.
pub fn keep_trainable_params(p: GaussiansMut<f32>, trainable: &[bool]) {
    let k = p.coeffs_per_channel() * 3;
    for (i, _) in trainable.iter().enumerate().take(p.len()).filter(|(_, t)| !**t) {
        p.means[i] = [0.0; 3];
        p.log_scales[i] = [0.0; 3];
        p.rotations[i] = [0.0; 4];
        p.opacity_logits[i] = 0.0;
        p.sh[i * k..(i + 1) * k].fill(0.0);
    }
}

/// Zeroes the screen-space gradients density control reads of the Gaussians `trainable`
/// leaves out.
pub fn keep_trainable_screen(grads: &mut GaussianGrads<f32>, trainable: &[bool]) {
    for (i, _) in trainable.iter().enumerate().filter(|(_, t)| !**t) {
        grads.mean2d_norm[i] = 0.0;
        grads.mean2d[i] = [0.0; 2];
    }
}

/// Trains `gaussians` in place. Deterministic for a given seed (with a deterministic rasteriser).
pub fn train<R: Rasterizer<f32>>(
    raster: &R,
    gaussians: &mut Gaussians<f32>,
    views: &[TrainView],
    loss: &dyn ImageLoss,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<TrainSummary> {
    train_views(raster, gaussians, views, &EveryView(loss), cfg, progress).map(|(s, _)| s)
}

/// [`train`] with a per-view loss; also returns the trainable set after density control
/// (None when `cfg.trainable` is None).
pub fn train_views<R: Rasterizer<f32>>(
    raster: &R,
    gaussians: &mut Gaussians<f32>,
    views: &[TrainView],
    loss: &dyn ViewLoss,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<(TrainSummary, Option<Vec<bool>>)> {
    check_views(views)?;
    gaussians.check_shapes()?;
    ensure!(cfg.extent > 0.0 && cfg.extent.is_finite(), "scene extent {} must be positive", cfg.extent);
    let mut trainable = cfg.trainable.clone();
    if let Some(t) = &trainable {
        ensure!(t.len() == gaussians.len(), "{} trainable flags for {} Gaussians", t.len(), gaussians.len());
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(cfg.seed);
    // Its own stream, so turning random backgrounds on leaves the view order alone.
    let mut background_rng = rand_pcg::Pcg64::seed_from_u64(cfg.seed ^ 0xb6c0_u64);
    let mut recomposited = Image { width: 0, height: 0, channels: 3, data: Vec::new() };
    let mut adam = Adam::new(cfg.adam.clone(), gaussians);
    let mut stats = DensifyStats::new(gaussians.len());
    let mut totals = DensifyReport::default();
    let mut order = ViewOrder::default();
    // PSNR of the last views.len() steps, oldest first.
    let mut recent_psnr: std::collections::VecDeque<f64> = std::collections::VecDeque::with_capacity(views.len());
    let mut ema = 0.0;
    let mut live_degree = 0;
    progress.set_steps(cfg.iters);
    for step in 0..cfg.iters {
        let view_index = order.next(views.len(), &mut rng);
        let view = views[view_index];
        let mut rs = settings(cfg, gaussians, step);
        let target = match view.alpha {
            Some(alpha) if cfg.random_background => {
                let bg: [f64; 3] = std::array::from_fn(|_| background_rng.random());
                recomposite(view.target, alpha, cfg.background, bg, &mut recomposited);
                rs.background = bg;
                &recomposited
            }
            _ => view.target,
        };
        let (rendered, saved) = raster.forward(gaussians, view.camera, &rs, None);
        let (value, grad) = loss.eval(view_index, &rendered.color, target, view.mask)?;
        if !value.is_finite() {
            bail!("training diverged at step {}: loss is {value}", step + 1);
        }
        let view_psnr = psnr(&rendered.color, target)?;
        if recent_psnr.len() == views.len() {
            recent_psnr.pop_front();
        }
        recent_psnr.push_back(view_psnr);
        ema = if step == 0 { value } else { 0.4 * value + 0.6 * ema };
        let out = OutputGrads { color: &grad, alpha: None, features: None };
        // Bands the schedule has never rendered have had zero gradients only: Adam skips them.
        live_degree = live_degree.max(rs.sh_degree(gaussians.sh_degree));
        let adam_step = adam.begin_step(live_degree);
        let penalty = OpacityPenalty::new(cfg.opacity_reg, gaussians.len());
        let trainable_now = trainable.as_deref();
        // Per run of Gaussians, while its gradients are in cache: the opacity penalty, then
        // (so Gaussians outside the trainable set keep their exact bytes) the trainable mask,
        // then Adam.
        let apply = |first: usize, mut g: GaussiansMut<f32>, p: GaussiansMut<f32>, [m, v]: [GaussiansMut<f32>; 2]| {
            if let Some(k) = penalty {
                k.add(g.opacity_logits, p.opacity_logits);
            }
            if let Some(t) = trainable_now {
                keep_trainable_params(g.reborrow(), &t[first..]);
            }
            adam_step.apply(g.as_ref(), p, m, v);
        };
        let (m, v) = (&mut adam.m, &mut adam.v);
        let mut grads = raster.backward_apply(gaussians, [m, v], view.camera, &rs, None, &saved, &out, &apply);
        adam.end_step();
        if let Some(t) = &trainable {
            keep_trainable_screen(&mut grads, t);
        }
        let s = step + 1;
        if let Some(d) = &cfg.densify
            && s < d.until_step
        {
            stats.add(&grads, view.camera.width, view.camera.height);
        }
        if let Some(due) = DensityStep::after(cfg, s) {
            due.apply(cfg, s, gaussians, &mut adam, &mut stats, &mut rng, trainable.as_mut(), &mut totals);
        }
        progress.step(s, &format!("loss {ema:.4}  psnr {:.2}  gaussians {}", view_psnr, gaussians.len()));
    }
    let summary = TrainSummary {
        steps: cfg.iters,
        loss_ema: ema,
        train_psnr: recent_psnr.iter().sum::<f64>() / recent_psnr.len().max(1) as f64,
        gaussians: gaussians.len(),
        cloned: totals.cloned,
        split: totals.split,
        pruned: totals.pruned,
    };
    Ok((summary, trainable))
}

/// The views a run visits: every view once per shuffled pass. Shared by the CPU and GPU
/// loops, which must draw the same order from the same seed.
#[derive(Default)]
pub(crate) struct ViewOrder(Vec<usize>);

impl ViewOrder {
    /// The next view of `n`, starting a new pass when the last one is used up.
    pub(crate) fn next(&mut self, n: usize, rng: &mut rand_pcg::Pcg64) -> usize {
        if self.0.is_empty() {
            self.0.extend(0..n);
            self.0.shuffle(rng);
        }
        self.0.pop().expect("refilled above")
    }
}

/// What density control does after step `s` (1-based), shared by the CPU and GPU loops.
pub(crate) struct DensityStep {
    /// Clone, split and prune (the statistics start afresh).
    pub densify: bool,
    /// Cap the opacities (INRIA's reset; with a white background also once at the start).
    pub reset_opacity: bool,
}

impl DensityStep {
    /// None when nothing is due after step `s`.
    pub(crate) fn after(cfg: &TrainConfig, s: u64) -> Option<DensityStep> {
        let d = cfg.densify.as_ref().filter(|d| s <= density_stop(d, cfg.iters))?;
        let white = cfg.background.iter().all(|&b| b >= 1.0);
        let due = DensityStep {
            densify: d.densifies_at(s),
            reset_opacity: d.resets_opacity_at(s) || (white && s == d.from_step),
        };
        (due.densify || due.reset_opacity).then_some(due)
    }

    /// Runs it on host Gaussians and optimiser; `stats` is used only when densifying.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn apply(
        &self,
        cfg: &TrainConfig,
        s: u64,
        g: &mut Gaussians<f32>,
        adam: &mut Adam,
        stats: &mut DensifyStats,
        rng: &mut rand_pcg::Pcg64,
        mut trainable: Option<&mut Vec<bool>>,
        totals: &mut DensifyReport,
    ) {
        let d = cfg.densify.as_ref().expect("a density step implies a densify config");
        if self.densify {
            let prune_large = s > d.opacity_reset_interval;
            let r = densify::densify_and_prune_in(
                g,
                adam,
                stats,
                d,
                cfg.extent,
                prune_large,
                rng,
                trainable.as_deref_mut(),
            );
            totals.cloned += r.cloned;
            totals.split += r.split;
            totals.pruned += r.pruned;
        }
        if self.reset_opacity {
            densify::reset_opacity_in(g, adam, d.reset_opacity, trainable.as_deref().map(Vec::as_slice));
        }
    }
}

/// The gradient of `weight * mean(sigmoid(logit))` over `n` Gaussians, added run by run.
#[derive(Clone, Copy)]
struct OpacityPenalty {
    per_gaussian: f32,
}

impl OpacityPenalty {
    /// None when the weight is 0 (no penalty).
    fn new(weight: f64, n: usize) -> Option<Self> {
        (weight > 0.0).then(|| OpacityPenalty { per_gaussian: (weight / n.max(1) as f64) as f32 })
    }

    /// Adds the penalty's gradient for a run's `logits` to its `grad`.
    fn add(&self, grad: &mut [f32], logits: &[f32]) {
        let k = self.per_gaussian;
        for (g, &l) in grad.iter_mut().zip(logits) {
            let s = 1.0 / (1.0 + (-l).exp());
            *g += k * s * (1.0 - s);
        }
    }
}

/// `target` (composited over `old`) moved onto `new`: where coverage is `alpha`, the
/// background shows through by 1 - alpha. Writes into `out`, reusing its buffer.
fn recomposite(target: &Image, alpha: &Image, old: [f64; 3], new: [f64; 3], out: &mut Image) {
    let shift = [0, 1, 2].map(|c| (new[c] - old[c]) as f32);
    out.width = target.width;
    out.height = target.height;
    out.channels = 3;
    out.data.clear();
    let ch = target.channels as usize;
    out.data.extend(
        target
            .data
            .chunks_exact(ch)
            .zip(&alpha.data)
            .flat_map(|(p, &a)| [0, 1, 2].map(|c| p[c] + (1.0 - a) * shift[c])),
    );
}

/// PSNR of each view rendered with all SH bands.
pub fn evaluate<R: Rasterizer<f32>>(
    raster: &R,
    gaussians: &Gaussians<f32>,
    views: &[TrainView],
    background: [f64; 3],
) -> Result<Vec<f64>> {
    check_views(views)?;
    let rs = RenderSettings { background, active_sh_degree: None };
    views
        .iter()
        .map(|v| {
            let (r, _) = raster.forward(gaussians, v.camera, &rs, None);
            psnr(&r.color, v.target)
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::node::NoProgress;
    use crate::raster::{CpuRasterizer, GaussianGrads, Rendered};
    use crate::splat::SH_C0;
    use crate::train::adam::Group;
    use crate::train::adam::zeros_like;
    use crate::train::loss::GsLoss;
    use rand::Rng;

    /// A differentiable stand-in renderer for loop tests: every Gaussian adds a
    /// fixed-width isotropic blob of its DC colour at its projected mean, weighted by
    /// its opacity (no occlusion). Gradients flow to colour and opacity only.
    pub(crate) struct BlobRaster;

    fn blob_weights(g: &Gaussians<f32>, cam: &Camera) -> Vec<Vec<f32>> {
        let (w, h) = (cam.width as usize, cam.height as usize);
        g.means
            .iter()
            .zip(&g.opacity_logits)
            .map(|(m, &o)| {
                let r = &cam.rotation;
                let p = [0, 1, 2].map(|a| {
                    r[a][0] * m[0] as f64 + r[a][1] * m[1] as f64 + r[a][2] * m[2] as f64 + cam.translation[a]
                });
                let mut wt = vec![0.0f32; w * h];
                if p[2] > 0.1 {
                    let (u, v) = (cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy);
                    let a = 1.0 / (1.0 + (-o as f64).exp());
                    for y in 0..h {
                        for x in 0..w {
                            let d2 = (x as f64 + 0.5 - u).powi(2) + (y as f64 + 0.5 - v).powi(2);
                            wt[y * w + x] = (a * (-d2 / 32.0).exp()) as f32;
                        }
                    }
                }
                wt
            })
            .collect()
    }

    impl Rasterizer<f32> for BlobRaster {
        type Saved = Vec<Vec<f32>>;
        fn forward(
            &self,
            g: &Gaussians<f32>,
            cam: &Camera,
            s: &RenderSettings,
            _: Option<(&[f32], usize)>,
        ) -> (Rendered<f32>, Self::Saved) {
            let wts = blob_weights(g, cam);
            let n = cam.width as usize * cam.height as usize;
            let k = g.coeffs_per_channel() * 3;
            let mut color: Vec<f32> = (0..n * 3).map(|i| s.background[i % 3] as f32).collect();
            for (i, wt) in wts.iter().enumerate() {
                for p in 0..n {
                    for c in 0..3 {
                        color[p * 3 + c] += wt[p] * (SH_C0 as f32 * g.sh[i * k + c] + 0.5);
                    }
                }
            }
            let r = Rendered {
                width: cam.width,
                height: cam.height,
                color,
                alpha: vec![0.0; n],
                depth: vec![0.0; n],
                features: None,
                feature_channels: 0,
            };
            (r, wts)
        }
        fn backward(
            &self,
            g: &Gaussians<f32>,
            _: &Camera,
            _: &RenderSettings,
            _: Option<(&[f32], usize)>,
            wts: &Self::Saved,
            out: &OutputGrads<f32>,
        ) -> GaussianGrads<f32> {
            let mut params = zeros_like(g);
            let k = g.coeffs_per_channel() * 3;
            for (i, wt) in wts.iter().enumerate() {
                let a = 1.0 / (1.0 + (-g.opacity_logits[i]).exp());
                for (p, &wp) in wt.iter().enumerate() {
                    for c in 0..3 {
                        let d = out.color[p * 3 + c];
                        params.sh[i * k + c] += d * wp * SH_C0 as f32;
                        params.opacity_logits[i] += d * wp * (1.0 - a) * (SH_C0 as f32 * g.sh[i * k + c] + 0.5);
                    }
                }
            }
            GaussianGrads {
                params,
                mean2d_norm: vec![0.0; g.len()],
                mean2d: vec![[0.0; 2]; g.len()],
                visible: vec![true; g.len()],
                radius: vec![1.0; g.len()],
                features: None,
            }
        }
    }

    pub(crate) fn camera_looking_at_origin(angle: f64, size: u32) -> Camera {
        // Camera on a circle of radius 4 in the xz plane, looking at the origin (OpenCV axes).
        let c = [4.0 * angle.sin(), 0.3, -4.0 * angle.cos()];
        let fwd = [-c[0] / 4.0, -c[1] / 4.0, -c[2] / 4.0];
        let norm = |v: [f64; 3]| {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.map(|x| x / l)
        };
        let fwd = norm(fwd);
        let down = [0.0, 1.0, 0.0];
        let right = norm([
            down[1] * fwd[2] - down[2] * fwd[1],
            down[2] * fwd[0] - down[0] * fwd[2],
            down[0] * fwd[1] - down[1] * fwd[0],
        ]);
        let down = [
            fwd[1] * right[2] - fwd[2] * right[1],
            fwd[2] * right[0] - fwd[0] * right[2],
            fwd[0] * right[1] - fwd[1] * right[0],
        ];
        let rotation = [right, down, fwd];
        let translation = [0, 1, 2].map(|a| -(rotation[a][0] * c[0] + rotation[a][1] * c[1] + rotation[a][2] * c[2]));
        let f = size as f64 * 1.2;
        Camera {
            width: size,
            height: size,
            fx: f,
            fy: f,
            cx: size as f64 / 2.0,
            cy: size as f64 / 2.0,
            rotation,
            translation,
        }
    }

    /// What `raster` renders of `truth` from each camera (training targets).
    fn rendered<R: Rasterizer<f32>>(raster: &R, truth: &Gaussians<f32>, cams: &[Camera]) -> Vec<Image> {
        let image = |c: &Camera| {
            let (r, _) = raster.forward(truth, c, &RenderSettings::default(), None);
            Image { width: c.width, height: c.height, channels: 3, data: r.color }
        };
        cams.iter().map(image).collect()
    }

    fn unmasked_views<'a>(cams: &'a [Camera], targets: &'a [Image]) -> Vec<TrainView<'a>> {
        cams.iter().zip(targets).map(|(c, t)| TrainView { camera: c, target: t, mask: None, alpha: None }).collect()
    }

    fn random_scene(n: usize, seed: u64) -> Gaussians<f32> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        Gaussians {
            sh_degree: 0,
            means: (0..n).map(|_| [0, 1, 2].map(|_| rng.random::<f32>() - 0.5)).collect(),
            log_scales: vec![[-3.0; 3]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacity_logits: (0..n).map(|_| rng.random::<f32>() - 2.5).collect(),
            sh: (0..n * 3).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect(),
        }
    }

    #[test]
    fn fine_tune_with_frozen_geometry_fits_colours() {
        let truth = random_scene(12, 1);
        let cams: Vec<Camera> = (0..6).map(|i| camera_looking_at_origin(i as f64, 24)).collect();
        let targets = rendered(&BlobRaster, &truth, &cams);
        let views = unmasked_views(&cams, &targets);
        let mut g = truth.clone();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
        g.sh.iter_mut().for_each(|v| *v = rng.random::<f32>() * 2.0 - 1.0);
        let before = evaluate(&BlobRaster, &g, &views, [0.0; 3]).unwrap();
        let mut cfg = TrainConfig::new(300, 7, scene_extent(&cams));
        cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity];
        cfg.adam.lr.sh_dc = 0.02;
        let summary = train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        let after = evaluate(&BlobRaster, &g, &views, [0.0; 3]).unwrap();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean(&before) < 32.0, "start {}", mean(&before));
        assert!(mean(&after) > mean(&before) + 20.0, "{} -> {}", mean(&before), mean(&after));
        assert_eq!(g.means, truth.means);
        assert_eq!(g.opacity_logits, truth.opacity_logits);
        assert_eq!(summary.steps, 300);
        assert!(summary.train_psnr > mean(&before));

        // Same seed, same bytes; another seed, another view order.
        let mut g2 = g.clone();
        let mut g3 = g.clone();
        let mut g4 = g.clone();
        let short = TrainConfig { iters: 20, ..cfg.clone() };
        train(&BlobRaster, &mut g2, &views, &GsLoss::default(), &short, &NoProgress).unwrap();
        train(&BlobRaster, &mut g3, &views, &GsLoss::default(), &short, &NoProgress).unwrap();
        train(&BlobRaster, &mut g4, &views, &GsLoss::default(), &TrainConfig { seed: 8, ..short }, &NoProgress)
            .unwrap();
        assert_eq!(g2, g3);
        assert_ne!(g2, g4);
    }

    #[test]
    fn only_trainable_gaussians_move_and_a_view_loss_sees_its_view() {
        let truth = random_scene(6, 1);
        let cams: Vec<Camera> = (0..3).map(|i| camera_looking_at_origin(i as f64, 16)).collect();
        let target = Image { width: 16, height: 16, channels: 3, data: vec![0.8; 16 * 16 * 3] };
        let views: Vec<TrainView> =
            cams.iter().map(|c| TrainView { camera: c, target: &target, mask: None, alpha: None }).collect();
        struct Counting(std::sync::Mutex<Vec<usize>>);
        impl ViewLoss for Counting {
            fn eval(&self, view: usize, r: &[f32], t: &Image, m: Option<&Image>) -> Result<(f64, Vec<f32>)> {
                self.0.lock().unwrap().push(view);
                GsLoss::default().eval(r, t, m)
            }
        }
        let loss = Counting(Default::default());
        let mut cfg = TrainConfig::new(9, 3, 1.0);
        cfg.trainable = Some(vec![true, false, true, false, false, false]);
        // The opacity penalty must not reach the frozen Gaussians either.
        cfg.opacity_reg = 0.5;
        let mut g = truth.clone();
        let (_, t) = train_views(&BlobRaster, &mut g, &views, &loss, &cfg, &NoProgress).unwrap();
        assert_eq!(t, cfg.trainable);
        for i in 0..6 {
            let same = g.sh[i * 3..i * 3 + 3] == truth.sh[i * 3..i * 3 + 3]
                && g.opacity_logits[i].to_bits() == truth.opacity_logits[i].to_bits();
            assert_eq!(same, i != 0 && i != 2, "Gaussian {i}");
        }
        // Every view three times (one shuffled pass per three steps).
        let mut seen = loss.0.into_inner().unwrap();
        seen.sort_unstable();
        assert_eq!(seen, vec![0, 0, 0, 1, 1, 1, 2, 2, 2]);
        cfg.trainable = Some(vec![true]);
        assert!(train_views(&BlobRaster, &mut g, &views, &loss_plain(), &cfg, &NoProgress).is_err());
    }

    /// The CPU rasteriser without its fused backward: `backward` then one `apply` of all.
    struct Unfused;

    impl Rasterizer<f32> for Unfused {
        type Saved = crate::raster::CpuSaved<f32>;
        fn forward(
            &self,
            g: &Gaussians<f32>,
            c: &Camera,
            s: &RenderSettings,
            f: Option<(&[f32], usize)>,
        ) -> (Rendered<f32>, Self::Saved) {
            CpuRasterizer.forward(g, c, s, f)
        }
        fn backward(
            &self,
            g: &Gaussians<f32>,
            c: &Camera,
            s: &RenderSettings,
            f: Option<(&[f32], usize)>,
            saved: &Self::Saved,
            grads: &OutputGrads<f32>,
        ) -> GaussianGrads<f32> {
            CpuRasterizer.backward(g, c, s, f, saved, grads)
        }
    }

    #[test]
    fn adam_inside_the_backward_gives_the_bytes_of_backward_then_adam() {
        // Enough Gaussians for several work items of the fused backward, SH bands the schedule
        // reaches one by one (Adam skips those not yet rendered), density control, the opacity
        // penalty and a trainable set: every part of the fused step.
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let n = 1500;
        let mut g = random_scene(n, 4);
        g.sh_degree = 2;
        g.sh = (0..n * 27).map(|i| if i % 27 < 3 { rng.random::<f32>() - 0.5 } else { 0.0 }).collect();
        g.log_scales.iter_mut().for_each(|s| *s = [0, 1, 2].map(|_| rng.random_range(-4.5f32..-2.5)));
        // Some out of view of some cameras, so runs mix visible and culled Gaussians.
        g.means.iter_mut().step_by(5).for_each(|m| *m = m.map(|x| x * 6.0));
        let truth = random_scene(n, 9);
        let cams: Vec<Camera> = (0..4).map(|i| camera_looking_at_origin(i as f64 * 0.7, 40)).collect();
        let targets = rendered(&CpuRasterizer, &truth, &cams);
        let views = unmasked_views(&cams, &targets);
        let mut cfg = TrainConfig::new(36, 5, scene_extent(&cams));
        cfg.sh_degree_interval = 10;
        cfg.opacity_reg = 0.01;
        cfg.trainable = Some((0..n).map(|i| i % 7 != 3).collect());
        cfg.densify = Some(DensifyConfig {
            from_step: 4,
            interval: 8,
            grad_threshold: 1e-5,
            min_opacity: 0.07,
            // After the last density step (24), before the end of density control (28).
            opacity_reset_interval: 26,
            max_gaussians: 3000,
            ..Default::default()
        });
        let (mut fused, mut reference) = (g.clone(), g.clone());
        let (sf, tf) = train_views(&CpuRasterizer, &mut fused, &views, &loss_plain(), &cfg, &NoProgress).unwrap();
        let (sr, tr) = train_views(&Unfused, &mut reference, &views, &loss_plain(), &cfg, &NoProgress).unwrap();
        assert!(sf.cloned + sf.split > 0 && sf.pruned > 0, "density control should act: {sf:?}");
        let moved = |g: &Gaussians<f32>, k: usize| g.sh.chunks(27).filter(|row| row[k] != 0.0).count();
        assert!(moved(&fused, 3) > 0 && moved(&fused, 12) > 0, "bands 1 and 2 should train");
        assert_eq!(fused.bits(), reference.bits());
        assert_eq!((sf, tf), (sr, tr));
    }

    fn loss_plain() -> EveryView<'static> {
        EveryView(&GsLoss { lambda: 0.2 })
    }

    #[test]
    fn the_run_never_ends_on_an_opacity_reset() {
        let truth = random_scene(4, 1);
        let cam = camera_looking_at_origin(0.0, 16);
        let (r, _) = BlobRaster.forward(&truth, &cam, &RenderSettings::default(), None);
        let target = Image { width: 16, height: 16, channels: 3, data: r.color };
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: None }];
        let mut cfg = TrainConfig::new(300, 0, 1.0);
        cfg.adam.frozen = vec![Group::Opacity];
        cfg.densify =
            Some(DensifyConfig { from_step: 10, interval: 10, opacity_reset_interval: 150, ..Default::default() });
        assert_eq!(density_stop(cfg.densify.as_ref().unwrap(), 300), 270);
        let mut g = truth.clone();
        train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        // Reset at 150 (capped at logit(0.01)), none at 300.
        let cap = (0.01f32 / 0.99).ln();
        assert!(g.opacity_logits.iter().all(|&o| o <= cap + 1e-6), "{:?}", g.opacity_logits);
        let mut g = truth.clone();
        cfg.densify.as_mut().unwrap().opacity_reset_interval = 300;
        train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        assert_eq!(g.opacity_logits, truth.opacity_logits);
    }

    #[test]
    fn recomposite_moves_uncovered_pixels_to_the_new_background() {
        let target = Image { width: 2, height: 1, channels: 3, data: vec![0.5, 0.5, 0.5, 1.0, 1.0, 1.0] };
        let alpha = Image { width: 2, height: 1, channels: 1, data: vec![1.0, 0.25] };
        let mut out = Image::new(0, 0, 3);
        recomposite(&target, &alpha, [1.0; 3], [0.0, 0.5, 1.0], &mut out);
        // Covered: unchanged. A quarter covered white-on-white: 0.25 * 1 + 0.75 * bg.
        assert_eq!(out.data, vec![0.5, 0.5, 0.5, 0.25, 0.625, 1.0]);
    }

    #[test]
    fn random_background_renders_over_a_new_colour_each_step() {
        // A fully transparent target and an invisible Gaussian: the loss
        // must be zero every step whatever colour is drawn, which only holds if the
        // render and the target share the drawn background.
        let cam = camera_looking_at_origin(0.0, 8);
        let target = Image { width: 8, height: 8, channels: 3, data: vec![1.0; 8 * 8 * 3] };
        let alpha = Image::new(8, 8, 1);
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: Some(&alpha) }];
        let mut g = random_scene(1, 3);
        g.opacity_logits[0] = -40.0;
        let mut cfg = TrainConfig::new(5, 0, 1.0);
        cfg.background = [1.0; 3];
        cfg.random_background = true;
        let s = train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        assert!(s.loss_ema < 1e-6, "{}", s.loss_ema);
        // With an opaque target the drawn colours show up as loss.
        let opaque = Image { width: 8, height: 8, channels: 1, data: vec![1.0; 64] };
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: Some(&opaque) }];
        let s = train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        assert!(s.loss_ema > 0.01, "{}", s.loss_ema);
        let bad = Image::new(8, 8, 3);
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: Some(&bad) }];
        let err = train(&BlobRaster, &mut g, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap_err();
        assert!(err.to_string().contains("alpha"), "{err}");
    }

    #[test]
    fn opacity_penalty_is_the_gradient_of_the_weighted_mean_opacity() {
        let logits = [-3.0f32, 0.0, 0.7, 4.0];
        let weight = 0.01;
        let penalty = |l: &[f64]| weight * l.iter().map(|&x| 1.0 / (1.0 + (-x).exp())).sum::<f64>() / l.len() as f64;
        let mut grad = [0.0f32; 4];
        // Two runs: the weight is spread over all four Gaussians, not over each run.
        let k = OpacityPenalty::new(weight, 4).unwrap();
        k.add(&mut grad[..1], &logits[..1]);
        k.add(&mut grad[1..], &logits[1..]);
        assert!(OpacityPenalty::new(0.0, 4).is_none(), "no penalty at weight 0");
        for i in 0..4 {
            let h = 1e-4;
            let mut up: Vec<f64> = logits.iter().map(|&v| v as f64).collect();
            let mut down = up.clone();
            up[i] += h;
            down[i] -= h;
            let fd = (penalty(&up) - penalty(&down)) / (2.0 * h);
            assert!((grad[i] as f64 - fd).abs() < 1e-5 * fd, "logit {i}: {} vs {fd}", grad[i]);
        }
    }

    #[test]
    fn opacity_penalty_fades_gaussians_the_views_do_not_need() {
        // Two coincident Gaussians explain the target; the penalty trades the pair for less opacity.
        let truth = random_scene(2, 5);
        let cam = camera_looking_at_origin(0.0, 16);
        let (r, _) = BlobRaster.forward(&truth, &cam, &RenderSettings::default(), None);
        let target = Image { width: 16, height: 16, channels: 3, data: r.color };
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: None }];
        let mut far = truth.clone();
        far.means[1] = [0.0, 0.0, -40.0]; // behind the camera
        far.opacity_logits[1] = 0.0;
        let mut cfg = TrainConfig::new(200, 0, 1.0);
        cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::ShDc, Group::ShRest];
        let mut plain = far.clone();
        train(&BlobRaster, &mut plain, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        cfg.opacity_reg = 0.01;
        let mut reg = far.clone();
        train(&BlobRaster, &mut reg, &views, &GsLoss::default(), &cfg, &NoProgress).unwrap();
        // The Gaussian out of sight gets no data gradient: only the penalty moves it.
        assert_eq!(plain.opacity_logits[1], 0.0);
        assert!(reg.opacity_logits[1] < -3.0, "{:?}", reg.opacity_logits);
    }

    #[test]
    fn bad_views_are_errors() {
        let cam = camera_looking_at_origin(0.0, 8);
        let target = Image::new(8, 7, 3);
        let mut g = random_scene(2, 1);
        let views = [TrainView { camera: &cam, target: &target, mask: None, alpha: None }];
        let err = train(&BlobRaster, &mut g, &views, &GsLoss::default(), &TrainConfig::new(1, 0, 1.0), &NoProgress)
            .unwrap_err();
        assert!(err.to_string().contains("view 0"), "{err}");
        assert!(
            train(&BlobRaster, &mut g, &[], &GsLoss::default(), &TrainConfig::new(1, 0, 1.0), &NoProgress).is_err()
        );
    }

    #[test]
    fn extent_and_holdout() {
        let cams: Vec<Camera> =
            (0..4).map(|i| camera_looking_at_origin(i as f64 * std::f64::consts::FRAC_PI_2, 8)).collect();
        let e = scene_extent(&cams);
        let r = (16.0f64 + 0.0).sqrt();
        assert!((e - 1.1 * r).abs() < 1e-9, "{e}");
        assert_eq!(scene_extent(&cams[..1]), 1.0);
        let (tr, te) = holdout_split(25);
        assert_eq!(te, vec![0, 8, 16, 24]);
        assert_eq!(tr.len(), 21);
    }
}
