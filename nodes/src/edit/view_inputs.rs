//! Sampled views with their part and feature maps, matched by name and checked against each
//! other, and the per-view matching steps both matchers share (`mask_matcher`'s `dino`,
//! `lift_mask`'s `dino`).

use crate::raster::backend::AnyRasterizer;
use anyhow::{Context, Result, ensure};

use crate::artifact::{FeatureMap, GaussianLabels, Image, LabelMap, View};
use crate::edit::lift::{self, AssignOptions, LiftView};
use crate::edit::matching::{self, PartStats};
use crate::splat::Gaussians;

/// The coverage (alpha) of a view's RGBA image, h*w.
pub fn coverage(view: &View) -> Option<Vec<f32>> {
    let img = view.image.as_ref()?;
    (img.channels == 4).then(|| img.data.chunks_exact(4).map(|p| p[3]).collect())
}

/// Joins an earlier edit's weights (the view's own mask, first channel) into `mask`, so chained
/// edits (texture_reformer, hsv_recolor) keep every step's edit weight: the union is the max.
pub fn join_edit_mask(view: &View, mask: &mut Image) -> Result<()> {
    let Some(prev) = &view.mask else { return Ok(()) };
    ensure!(
        prev.pixel_count() == mask.pixel_count(),
        "view '{}': its mask is {}x{} but its image is {}x{}",
        view.name,
        prev.width,
        prev.height,
        mask.width,
        mask.height
    );
    let c = prev.channels as usize;
    for (i, m) in mask.data.iter_mut().enumerate() {
        *m = m.max(prev.data[i * c].clamp(0.0, 1.0));
    }
    Ok(())
}

/// The item named `name`; the error lists a few names there are.
pub fn by_name<'a, T>(items: &'a [T], name: &str, what: &str, name_of: impl Fn(&T) -> &str) -> Result<&'a T> {
    items.iter().find(|m| name_of(m) == name).with_context(|| {
        let have: Vec<&str> = items.iter().take(5).map(&name_of).collect();
        format!("no {what} named '{name}' (it has {}: {})", items.len(), have.join(", "))
    })
}

/// A sampled view with its part map and feature map.
pub struct SceneInput<'a> {
    pub view: &'a View,
    pub labels: &'a LabelMap,
    pub features: &'a FeatureMap,
    pub coverage: Option<Vec<f32>>,
}

impl SceneInput<'_> {
    /// Descriptor statistics of each of the view's parts (`labels.count` of them).
    pub fn part_stats(&self, normalize: bool) -> Result<Vec<PartStats>> {
        let mut stats = vec![PartStats::new(self.features.dim as usize); self.labels.count as usize];
        matching::accumulate(
            self.labels,
            self.features,
            self.coverage.as_deref(),
            normalize,
            |l| Some(l as usize),
            &mut stats,
        )?;
        Ok(stats)
    }
}

/// The label map named like `view` (port `labels`), of the view's size.
pub fn labels_of<'a>(view: &View, labels: &'a [LabelMap]) -> Result<&'a LabelMap> {
    let l = by_name(labels, &view.name, "label map in 'labels'", |m| &m.name)?;
    let (w, h) = (view.camera.width, view.camera.height);
    ensure!(
        (l.width, l.height) == (w, h),
        "label map '{}' is {}x{} but view '{}' is {w}x{h}",
        l.name,
        l.width,
        l.height,
        view.name
    );
    Ok(l)
}

/// Pairs every view with the label and feature maps of its name (ports `labels`, `features`).
pub fn scene_inputs<'a>(
    views: &'a [View],
    labels: &'a [LabelMap],
    features: &'a [FeatureMap],
) -> Result<Vec<SceneInput<'a>>> {
    ensure!(!views.is_empty(), "input 'views' holds no views");
    views
        .iter()
        .map(|v| {
            let l = labels_of(v, labels)?;
            let f = by_name(features, &v.name, "feature map in 'features'", |m| &m.name)?;
            Ok(SceneInput { view: v, labels: l, features: f, coverage: coverage(v) })
        })
        .collect()
}

/// Index of the smallest cost (the first on ties).
pub fn cheapest(costs: &[f64]) -> usize {
    (0..costs.len()).fold(0, |b, k| if costs[k] < costs[b] { k } else { b })
}

/// Per Gaussian, the label its pixels took in `maps` (one per scene view, sharing ids),
/// lifted through every view at once.
pub fn lift_view_maps(
    raster: &AnyRasterizer,
    splat: &Gaussians,
    scene: &[SceneInput],
    maps: &[LabelMap],
    background_bias: f32,
) -> Result<GaussianLabels> {
    let views: Vec<LiftView> = scene
        .iter()
        .zip(maps)
        .map(|(s, m)| LiftView { camera: &s.view.camera, labels: m, coverage: s.coverage.as_deref() })
        .collect();
    let w = lift::lift(raster, splat, &views)?;
    Ok(lift::assign(&w, &AssignOptions { background_bias, ..Default::default() }))
}
