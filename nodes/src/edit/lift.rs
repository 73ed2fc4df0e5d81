//! Lifting 2D part maps onto Gaussians and rendering Gaussian parts back into views
//! (FlashSplat's idea). A Gaussian's blend weight at a pixel is alpha * T, the factor its
//! colour gets there; summed over the pixels of part k it says how much of part k the
//! Gaussian makes up. The rasteriser composites per-Gaussian features with exactly these
//! weights, so its adjoint with one-hot label images as feature gradients returns the sums.

use anyhow::{Result, ensure};
use rayon::prelude::*;

use crate::artifact::{GaussianLabels, LabelMap, NO_LABEL};
use crate::camera::Camera;
use crate::raster::backend::AnyRasterizer;
use crate::raster::{OutputGrads, Rasterizer, RenderSettings};
use crate::splat::Gaussians;

/// Pixels whose coverage (the view's alpha) is below this count as unlabelled when lifting.
pub const COVERAGE_MIN: f32 = 0.5;

/// One view to lift: its camera, its part map, and optionally its coverage per pixel.
#[derive(Clone, Copy)]
pub struct LiftView<'a> {
    pub camera: &'a Camera,
    pub labels: &'a LabelMap,
    /// h*w coverage (alpha) in 0..1; pixels under [`COVERAGE_MIN`] count as unlabelled.
    pub coverage: Option<&'a [f32]>,
}

/// Accumulated blend weight per Gaussian and label: `data[i * (count + 1) + k]`, column
/// `count` holding the weight on unlabelled pixels (background, or no part).
#[derive(Clone, Debug, PartialEq)]
pub struct LabelWeights {
    pub count: u32,
    pub data: Vec<f32>,
}

impl LabelWeights {
    pub fn zeros(gaussians: usize, count: u32) -> Self {
        LabelWeights { count, data: vec![0.0; gaussians * (count as usize + 1)] }
    }
    pub fn stride(&self) -> usize {
        self.count as usize + 1
    }
    pub fn row(&self, i: usize) -> &[f32] {
        let s = self.stride();
        &self.data[i * s..(i + 1) * s]
    }
    pub fn gaussians(&self) -> usize {
        self.data.len() / self.stride()
    }
}

/// How lifted weights become one label per Gaussian.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AssignOptions {
    /// The unlabelled column is multiplied by this before the argmax (FlashSplat's
    /// background bias): above 1 keeps doubtful Gaussians out of every part.
    pub background_bias: f32,
    /// Gaussians whose total weight is below this (hardly seen) get no label.
    pub min_weight: f32,
}

impl Default for AssignOptions {
    fn default() -> Self {
        AssignOptions { background_bias: 1.0, min_weight: 1e-3 }
    }
}

fn check_view(g: &Gaussians<f32>, v: &LiftView) -> Result<()> {
    let (w, h) = (v.camera.width, v.camera.height);
    ensure!(
        (v.labels.width, v.labels.height) == (w, h),
        "label map '{}' is {}x{} but its camera is {w}x{h}",
        v.labels.name,
        v.labels.width,
        v.labels.height
    );
    if let Some(c) = v.coverage {
        ensure!(c.len() == (w * h) as usize, "coverage of '{}' has {} values for {w}x{h}", v.labels.name, c.len());
    }
    ensure!(!g.is_empty(), "the splat has no Gaussians to lift labels onto");
    Ok(())
}

/// Lifts one view's part map: per Gaussian, its blend weight summed over each part's pixels.
pub fn lift_view(raster: &AnyRasterizer, g: &Gaussians<f32>, view: &LiftView) -> Result<LabelWeights> {
    check_view(g, view)?;
    let count = view.labels.count;
    let ch = count as usize + 1;
    let px = view.labels.data.len();
    let mut one_hot = vec![0.0f32; px * ch];
    for (p, &l) in view.labels.data.iter().enumerate() {
        let covered = view.coverage.is_none_or(|c| c[p] >= COVERAGE_MIN);
        let k = if l == NO_LABEL || !covered { count as usize } else { l as usize };
        one_hot[p * ch + k] = 1.0;
    }
    // Zero features: the values do not matter for d/d(features), only the weights do.
    let features = vec![0.0f32; g.len() * ch];
    let rs = RenderSettings::default();
    let (_, saved) = raster.forward(g, view.camera, &rs, Some((&features, ch)));
    let zeros = vec![0.0f32; px * 3];
    let grads = OutputGrads { color: &zeros, alpha: None, features: Some(&one_hot) };
    let out = raster.backward(g, view.camera, &rs, Some((&features, ch)), &saved, &grads);
    let data = out.features.expect("features were rendered");
    Ok(LabelWeights { count, data })
}

/// Lifts several views that share label ids (summing their weights).
pub fn lift(raster: &AnyRasterizer, g: &Gaussians<f32>, views: &[LiftView]) -> Result<LabelWeights> {
    ensure!(!views.is_empty(), "no views to lift labels from");
    let count = views[0].labels.count;
    let mut total = LabelWeights::zeros(g.len(), count);
    for v in views {
        ensure!(
            v.labels.count == count,
            "label map '{}' has {} parts, '{}' has {count}: lifted views must share part ids",
            v.labels.name,
            v.labels.count,
            views[0].labels.name
        );
        let w = lift_view(raster, g, v)?;
        for (t, x) in total.data.iter_mut().zip(&w.data) {
            *t += x;
        }
    }
    Ok(total)
}

/// The label of each Gaussian: the part with the most weight, unless the (biased)
/// unlabelled weight is larger or the Gaussian was hardly seen.
pub fn assign(w: &LabelWeights, opts: &AssignOptions) -> GaussianLabels {
    let k = w.count as usize;
    let labels = (0..w.gaussians())
        .into_par_iter()
        .map(|i| {
            let row = w.row(i);
            let total: f32 = row.iter().sum();
            if total < opts.min_weight {
                return NO_LABEL;
            }
            let (best, best_w) = row[..k]
                .iter()
                .enumerate()
                .fold((NO_LABEL, 0.0f32), |acc, (j, &v)| if v > acc.1 { (j as u32, v) } else { acc });
            if best == NO_LABEL || best_w <= row[k] * opts.background_bias { NO_LABEL } else { best }
        })
        .collect();
    GaussianLabels { count: w.count, labels }
}

/// One-hot per-Gaussian features of `labels` (`count` channels; unlabelled Gaussians are zero).
pub fn one_hot_features(labels: &GaussianLabels) -> Vec<f32> {
    let ch = labels.count as usize;
    let mut f = vec![0.0f32; labels.labels.len() * ch];
    for (i, &l) in labels.labels.iter().enumerate() {
        if l != NO_LABEL {
            f[i * ch + l as usize] = 1.0;
        }
    }
    f
}

/// Renders Gaussian parts into `camera`: per pixel the part with the largest composited
/// weight, where the labelled Gaussians cover at least `min_coverage`; [`NO_LABEL`] elsewhere.
pub fn render_labels(
    raster: &AnyRasterizer,
    g: &Gaussians<f32>,
    labels: &GaussianLabels,
    camera: &Camera,
    min_coverage: f32,
    name: &str,
) -> Result<LabelMap> {
    ensure!(
        labels.labels.len() == g.len(),
        "{} Gaussian labels for a splat of {} Gaussians",
        labels.labels.len(),
        g.len()
    );
    let mut map = LabelMap::new(name, camera.width, camera.height, labels.count);
    let ch = labels.count as usize;
    if ch == 0 || g.is_empty() {
        return Ok(map);
    }
    let features = one_hot_features(labels);
    let (r, _) = raster.forward(g, camera, &RenderSettings::default(), Some((&features, ch)));
    let f = r.features.expect("features were rendered");
    map.data.par_iter_mut().zip(f.par_chunks(ch)).for_each(|(out, px)| {
        let covered: f32 = px.iter().sum();
        if covered < min_coverage {
            return;
        }
        let (best, _) = px.iter().enumerate().fold((0usize, f32::MIN), |a, (j, &v)| if v > a.1 { (j, v) } else { a });
        *out = best as u32;
    });
    Ok(map)
}

/// Intersection over union of part `a` in `x` and part `b` in `y` (same size maps).
pub fn part_iou(x: &LabelMap, a: u32, y: &LabelMap, b: u32) -> f64 {
    let (mut inter, mut union) = (0u64, 0u64);
    for (&p, &q) in x.data.iter().zip(&y.data) {
        let (ip, iq) = (p == a, q == b);
        inter += (ip && iq) as u64;
        union += (ip || iq) as u64;
    }
    if union == 0 { 1.0 } else { inter as f64 / union as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::parts_scene::PartsScene;

    #[test]
    fn lifted_weights_are_the_blend_weights_summed_per_label() {
        // Against a direct sum: the weights of one label over all pixels add up to the
        // rendered alpha over those pixels (sum_i alpha_i T_i = 1 - T_final).
        let s = PartsScene::new(3, 48);
        let cam = &s.cameras[0];
        let truth = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, cam, 0.5, "v0").unwrap();
        let w = lift_view(&AnyRasterizer::CPU, &s.splat, &LiftView { camera: cam, labels: &truth, coverage: None })
            .unwrap();
        let (r, _) = crate::raster::CpuRasterizer.forward(&s.splat, cam, &RenderSettings::default(), None);
        for k in 0..=truth.count {
            let direct: f64 = truth
                .data
                .iter()
                .zip(&r.alpha)
                .filter(|(l, _)| if k == truth.count { **l == NO_LABEL } else { **l == k })
                .map(|(_, &a)| a as f64)
                .sum();
            let lifted: f64 = (0..s.splat.len()).map(|i| w.row(i)[k as usize] as f64).sum();
            assert!((direct - lifted).abs() < 1e-3 * direct.max(1.0), "label {k}: {direct} vs {lifted}");
        }
    }

    #[test]
    fn parts_lifted_from_some_views_render_back_into_others() {
        // Known parts: label maps rendered from the truth in 4 views are lifted, and the lifted
        // labels rendered into the 4 other views match the truth's maps there.
        let s = PartsScene::new(3, 64);
        let maps: Vec<LabelMap> = s
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, c, 0.5, &format!("v{i}")).unwrap())
            .collect();
        let views: Vec<LiftView> =
            (0..8).step_by(2).map(|i| LiftView { camera: &s.cameras[i], labels: &maps[i], coverage: None }).collect();
        let lifted = assign(&lift(&AnyRasterizer::CPU, &s.splat, &views).unwrap(), &AssignOptions::default());
        // Gaussians: the ones the views saw carry their true part.
        let agree = lifted.labels.iter().zip(&s.truth.labels).filter(|(a, b)| a == b).count();
        assert!(agree as f64 >= 0.9 * s.splat.len() as f64, "{agree} of {} Gaussians", s.splat.len());
        for i in (1..8).step_by(2) {
            let back = render_labels(&AnyRasterizer::CPU, &s.splat, &lifted, &s.cameras[i], 0.5, "back").unwrap();
            for k in 0..3 {
                let iou = part_iou(&back, k, &maps[i], k);
                assert!(iou >= 0.95, "view {i} part {k}: IoU {iou}");
            }
        }
    }

    #[test]
    fn background_bias_and_coverage_keep_unlabelled_pixels_out() {
        let s = PartsScene::new(3, 48);
        let cam = &s.cameras[0];
        let mut map = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, cam, 0.5, "v0").unwrap();
        // Only part 1 is labelled; the rest is "no part".
        for l in map.data.iter_mut() {
            *l = if *l == 1 { 0 } else { NO_LABEL };
        }
        map.count = 1;
        let w =
            lift_view(&AnyRasterizer::CPU, &s.splat, &LiftView { camera: cam, labels: &map, coverage: None }).unwrap();
        let lab = assign(&w, &AssignOptions::default());
        // One view cannot see behind the part: Gaussians hidden behind it are lifted with it,
        // but with little weight. By weight, the lifted part is the true part.
        let (mut right, mut wrong) = (0.0f64, 0.0f64);
        for (i, &l) in lab.labels.iter().enumerate() {
            if l == 0 {
                *(if s.truth.labels[i] == 1 { &mut right } else { &mut wrong }) += w.row(i)[0] as f64;
            }
        }
        assert!(right > 0.0 && wrong < 0.02 * right, "{right} {wrong}");
        // An infinite bias labels nothing that any unlabelled pixel saw.
        let none = assign(&w, &AssignOptions { background_bias: f32::INFINITY, ..Default::default() });
        assert!(none.labels.iter().enumerate().all(|(i, &l)| l == NO_LABEL || w.row(i)[1] == 0.0));
        // Zero coverage everywhere: everything is unlabelled.
        let zero = vec![0.0; map.data.len()];
        let w =
            lift_view(&AnyRasterizer::CPU, &s.splat, &LiftView { camera: cam, labels: &map, coverage: Some(&zero) })
                .unwrap();
        assert!(assign(&w, &AssignOptions::default()).labels.iter().all(|&l| l == NO_LABEL));
        // A map of the wrong size is an error naming it.
        let small = LabelMap::new("tiny", 3, 3, 1);
        let err = lift_view(&AnyRasterizer::CPU, &s.splat, &LiftView { camera: cam, labels: &small, coverage: None })
            .unwrap_err();
        assert!(err.to_string().contains("'tiny' is 3x3"), "{err}");
    }
}
