//! The colour stage of the edit: fine-tune a splat on recoloured views with L_GS, geometry
//! frozen by default, optionally only the Gaussians of the edited parts (every other
//! Gaussian keeps its exact bytes: their gradients are zero, and Adam with zero moments
//! moves nothing). With frozen geometry the blend weights are replayed from a cache.

use std::time::Instant;

use anyhow::{Result, ensure};

use crate::artifact::{GaussianLabels, NO_LABEL, View};
use crate::camera::Camera;
use crate::edit::finetune_cache::CachedColorRaster;
use crate::edit::matching::Assignment;
use crate::node::Progress;
use crate::raster::backend::AnyRasterizer;
use crate::raster::{ApplyGrads, GaussianGrads, OutputGrads, Rasterizer, RenderSettings, Rendered};
use crate::splat::{Gaussians, GaussiansMut};
use crate::train::session::{self, SessionOptions, Start};
use crate::train::trainer::{keep_trainable_params, keep_trainable_screen};

#[derive(Clone, Debug, PartialEq)]
pub struct FinetuneOptions {
    pub iters: u64,
    pub seed: u64,
    pub lambda: f32,
    pub lr_scale: f64,
    pub background: [f32; 3],
    pub freeze_geometry: bool,
    /// Replay cached blend weights (only with frozen geometry).
    pub cache: bool,
    pub cache_limit_bytes: usize,
    /// The rasteriser for full steps. The blend-weight cache replays CPU weights, so it is
    /// used only with the CPU one (a GPU rasterises every step faster than the replay).
    pub raster: AnyRasterizer,
}

/// A rasteriser whose gradients are zero outside `trainable` (None: everywhere trainable).
pub struct Masked<'a, R> {
    pub inner: R,
    pub trainable: Option<&'a [bool]>,
}

impl<R: Rasterizer<f32>> Rasterizer<f32> for Masked<'_, R> {
    type Saved = R::Saved;
    fn forward(
        &self,
        g: &Gaussians<f32>,
        c: &Camera,
        s: &RenderSettings,
        f: Option<(&[f32], usize)>,
    ) -> (Rendered<f32>, R::Saved) {
        self.inner.forward(g, c, s, f)
    }
    fn backward(
        &self,
        g: &Gaussians<f32>,
        c: &Camera,
        s: &RenderSettings,
        f: Option<(&[f32], usize)>,
        saved: &R::Saved,
        grads: &OutputGrads<f32>,
    ) -> GaussianGrads<f32> {
        let mut out = self.inner.backward(g, c, s, f, saved, grads);
        if let Some(t) = self.trainable {
            crate::train::trainer::keep_trainable(&mut out, t);
        }
        out
    }
    fn backward_apply(
        &self,
        g: &mut Gaussians<f32>,
        state: [&mut Gaussians<f32>; 2],
        c: &Camera,
        s: &RenderSettings,
        f: Option<(&[f32], usize)>,
        saved: &R::Saved,
        grads: &OutputGrads<f32>,
        apply: &ApplyGrads<f32>,
    ) -> GaussianGrads<f32> {
        let Some(t) = self.trainable else {
            return self.inner.backward_apply(g, state, c, s, f, saved, grads, apply);
        };
        // The mask on each run before `apply` sees it, as `backward` masks before returning.
        let masked = |first: usize, mut run: GaussiansMut<f32>, p: GaussiansMut<f32>, st: [GaussiansMut<f32>; 2]| {
            keep_trainable_params(run.reborrow(), &t[first..]);
            apply(first, run, p, st)
        };
        let mut out = self.inner.backward_apply(g, state, c, s, f, saved, grads, &masked);
        keep_trainable_screen(&mut out, t);
        out
    }
}

/// Which Gaussians an edit touches: those whose part the assignment gives a scene-wide
/// (view = null) entry, or, when it has none (per-view matching, or no assignment as in
/// manual mode), every Gaussian with a part.
pub fn edited_gaussians(parts: &GaussianLabels, assignment: Option<&Assignment>) -> Vec<bool> {
    let scene: Vec<u32> =
        assignment.map_or(Vec::new(), |a| a.entries.iter().filter(|e| e.view.is_none()).map(|e| e.part).collect());
    parts.labels.iter().map(|&l| l != NO_LABEL && (scene.is_empty() || scene.contains(&l))).collect()
}

pub struct FinetuneResult {
    pub splat: Gaussians<f32>,
    pub metrics: serde_json::Value,
}

pub fn finetune(
    splat: &Gaussians<f32>,
    views: &[View],
    trainable: Option<&[bool]>,
    opts: &FinetuneOptions,
    progress: &dyn Progress,
) -> Result<FinetuneResult> {
    ensure!(!splat.is_empty(), "the splat has no Gaussians to fine-tune");
    if let Some(t) = trainable {
        ensure!(t.len() == splat.len(), "{} part labels for a splat of {} Gaussians", t.len(), splat.len());
    }
    // View masks are edit weights (hsv_recolor), not loss weights: train on the whole view.
    let views: Vec<View> = views.iter().map(|v| View { mask: None, ..v.clone() }).collect();
    let so = SessionOptions {
        iters: opts.iters,
        seed: opts.seed,
        freeze_geometry: opts.freeze_geometry,
        lr_scale: opts.lr_scale,
        lambda: opts.lambda,
        background: opts.background,
        ..SessionOptions::default()
    };
    let started = Instant::now();
    let mut how = if matches!(opts.raster, AnyRasterizer::Cpu(_)) { "full" } else { "gpu" };
    let cached = if opts.cache && opts.freeze_geometry && matches!(opts.raster, AnyRasterizer::Cpu(_)) {
        let cams: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
        match CachedColorRaster::build(splat, &cams, opts.cache_limit_bytes) {
            Ok(c) => {
                how = "cached";
                Some(c)
            }
            Err(e) => {
                progress.log(&format!("{e}; rasterising every step instead"));
                None
            }
        }
    } else {
        None
    };
    let setup = started.elapsed().as_secs_f64();
    let train_start = Instant::now();
    let result = match cached {
        Some(c) => session::run(&Masked { inner: c, trainable }, Start::Splat(splat), &views, &so, progress)?,
        None => session::run(&Masked { inner: opts.raster, trainable }, Start::Splat(splat), &views, &so, progress)?,
    };
    let train_s = train_start.elapsed().as_secs_f64();
    let k = splat.coeffs_per_channel() * 3;
    let g = &result.splat;
    let changed = (0..splat.len())
        .filter(|&i| {
            g.means[i] != splat.means[i]
                || g.log_scales[i] != splat.log_scales[i]
                || g.rotations[i] != splat.rotations[i]
                || g.opacity_logits[i].to_bits() != splat.opacity_logits[i].to_bits()
                || g.sh[i * k..(i + 1) * k] != splat.sh[i * k..(i + 1) * k]
        })
        .count();
    let s = &result.summary;
    let metrics = serde_json::json!({
        "steps": s.steps,
        "loss": s.loss_ema,
        "train_psnr": s.train_psnr,
        "seconds": setup + train_s,
        "setup_seconds": setup,
        "ms_per_step": 1000.0 * train_s / s.steps.max(1) as f64,
        "rasterizer": how,
        "gaussians": splat.len(),
        "gaussians_trainable": trainable.map_or(splat.len(), |t| t.iter().filter(|&&x| x).count()),
        "gaussians_updated": changed,
        "views": views.len(),
    });
    Ok(FinetuneResult { splat: result.splat, metrics })
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;
    use crate::raster::CpuRasterizer;
    use crate::raster::scene::{SceneSpec, camera, random_gaussians};
    use crate::train::adam::zeros_like;

    #[test]
    fn masked_runs_reach_apply_as_the_masked_backward_returns_them() {
        let cam = camera(48, 40, 50.0);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 1400, 10.0, 1), 2).map(|v| v as f32);
        let trainable: Vec<bool> = (0..g.len()).map(|i| i % 3 != 1).collect();
        let r = Masked { inner: CpuRasterizer, trainable: Some(&trainable) };
        let s = RenderSettings::default();
        let (img, saved) = r.forward(&g, &cam, &s, None);
        let v: Vec<f32> = img.color.iter().map(|c| c - 0.3).collect();
        let out = OutputGrads { color: &v, alpha: None, features: None };
        let want = r.backward(&g, &cam, &s, None, &saved, &out);
        let unmasked = CpuRasterizer.backward(&g, &cam, &s, None, &saved, &out);
        assert!(
            (0..g.len()).any(|i| !trainable[i] && unmasked.params.opacity_logits[i] != 0.0),
            "some frozen Gaussian should get a gradient to mask"
        );
        let got = Mutex::new(zeros_like(&g));
        let record = |first: usize, run: GaussiansMut<f32>, _: GaussiansMut<f32>, _: [GaussiansMut<f32>; 2]| {
            let mut all = got.lock().unwrap();
            let (at, row) = (first..first + run.len(), all.coeffs_per_channel() * 3);
            all.means[at.clone()].copy_from_slice(run.means);
            all.log_scales[at.clone()].copy_from_slice(run.log_scales);
            all.rotations[at.clone()].copy_from_slice(run.rotations);
            all.opacity_logits[at].copy_from_slice(run.opacity_logits);
            all.sh[first * row..first * row + run.sh.len()].copy_from_slice(run.sh);
        };
        let (mut p, mut m, mut st) = (g.clone(), zeros_like(&g), zeros_like(&g));
        let screen = r.backward_apply(&mut p, [&mut m, &mut st], &cam, &s, None, &saved, &out, &record);
        assert_eq!(got.into_inner().unwrap().bits(), want.params.bits());
        let norms = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(norms(&screen.mean2d_norm), norms(&want.mean2d_norm));
        assert_eq!(p, g, "recording changes no parameter");
    }
}
