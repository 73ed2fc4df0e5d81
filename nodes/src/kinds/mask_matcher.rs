use crate::raster::backend::{AnyRasterizer, Backend};
use anyhow::{Context, Result, bail, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, FeatureMap, GaussianLabels, Image, LabelMap, NO_LABEL, View};
use crate::edit::lift::{self, AssignOptions, LiftView};
use crate::edit::matching::{self, Assignment, Entry, Metric, PartStats};
use crate::edit::scene_parts::{ScenePartOptions, scene_parts};
use crate::edit::view_inputs::{SceneInput, cheapest, lift_view_maps, scene_inputs};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::splat::Gaussians;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Lift every view's parts onto the Gaussians, join them into scene parts that are the
    /// same Gaussians from every angle, and match scene parts to style parts one-to-one.
    Lift3d,
    /// The paper's per-view matching: each part of each view takes its nearest style part.
    Dino,
}

/// Params of `mask_matcher`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaskMatcherParams {
    /// `lift3d` (consistent 3D scene parts, one-to-one matching) or `dino` (per view, the paper).
    #[serde(default = "lift3d")]
    pub strategy: Strategy,
    /// Part cost: `squared_scene` (mean squared distance of the scene part's descriptors to the
    /// style part's mean), `squared_style` (the paper's 1/N_E normalisation) or `cosine`.
    #[serde(default = "squared")]
    pub metric: Metric,
    /// Scale each descriptor to unit length before comparing (backends differ in scale).
    #[serde(default = "yes")]
    pub normalize: bool,
    /// lift3d: match scene parts to style parts one-to-one where there are enough style parts
    /// (Hungarian); extra scene parts take their best style part. false: each takes its best.
    #[serde(default = "yes")]
    pub one_to_one: bool,
    /// Multiplies a Gaussian's weight on unlabelled pixels before its label vote (FlashSplat).
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub background_bias: f32,
    /// lift3d: two views' parts are one scene part when at least this fraction of each one's
    /// Gaussian weight lies in the other.
    #[serde(default = "overlap")]
    #[schemars(range(min = 0.5, max = 1.0))]
    pub merge_overlap: f64,
    /// lift3d: scene parts with less than this fraction of the lifted weight are fragments whose
    /// Gaussians join their next-best part.
    #[serde(default = "fragment")]
    #[schemars(range(min = 0.0, max = 0.5))]
    pub min_part_fraction: f64,
    /// Pixels where lifted parts cover less than this are left without a part.
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_coverage: f32,
    /// Rasteriser for lifting parts: `cpu`, `gpu`, or `auto` (a GPU when one exists that is
    /// not a software one).
    #[serde(default)]
    pub backend: Backend,
}

fn lift3d() -> Strategy {
    Strategy::Lift3d
}
fn squared() -> Metric {
    Metric::SquaredScene
}
fn yes() -> bool {
    true
}
fn one() -> f32 {
    1.0
}
fn fragment() -> f64 {
    0.02
}
fn overlap() -> f64 {
    0.6
}
fn half() -> f32 {
    0.5
}

pub struct MaskMatcher;

/// A graph that matches a demo scene's parts to its style image (for the examples test).
pub const EXAMPLE_GRAPH: &str = r##"(
  nodes: {
    "scene": (kind: "demo_scene", params: (views: 12, width: 80, height: 60)),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "seg": (kind: "sam_segment", inputs: { "views": "sampled.views" }, params: (parts: 4)),
    "emb": (kind: "dino_embed", inputs: { "views": "sampled.views", "labels": "seg.labels" }),
    "style_seg": (kind: "sam_segment", inputs: { "image": "scene.style" }, params: (parts: 4)),
    "style_emb": (kind: "dino_embed", inputs: { "image": "scene.style", "labels": "style_seg.labels" }),
    "match": (kind: "mask_matcher", inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "scene.style", "style_labels": "style_seg.labels", "style_features": "style_emb.features" }),
    "show": (kind: "show_parts", inputs: { "labels": "match.parts", "views": "sampled.views" }),
    "save": (kind: "save_images", inputs: { "images": "show.images" }, params: (dir: "out/parts")),
  },
)"##;

/// Style parts: their descriptors and colours; warnings for what cannot take part.
struct Style {
    stats: Vec<PartStats>,
    colors: Vec<(f64, f64)>,
    /// Style label id of each usable part.
    ids: Vec<u32>,
}

fn style_parts(
    image: &Image,
    labels: &[LabelMap],
    features: &[FeatureMap],
    p: &MaskMatcherParams,
    warnings: &mut Vec<String>,
) -> Result<Style> {
    ensure!(labels.len() == 1, "input 'style_labels' must hold one label map, it holds {}", labels.len());
    ensure!(features.len() == 1, "input 'style_features' must hold one feature map, it holds {}", features.len());
    let (labels, features) = (&labels[0], &features[0]);
    ensure!(
        !matching::is_flat(image),
        "the style image is one flat colour: it has no parts whose colours could be matched"
    );
    let colors = matching::part_colors(image, labels)?;
    let alpha: Option<Vec<f32>> = (image.channels == 4).then(|| image.data.chunks_exact(4).map(|px| px[3]).collect());
    let mut all = vec![PartStats::new(features.dim as usize); labels.count as usize];
    matching::accumulate(labels, features, alpha.as_deref(), p.normalize, |l| Some(l as usize), &mut all)?;
    let mut style = Style { stats: Vec::new(), colors: Vec::new(), ids: Vec::new() };
    for (k, (s, c)) in all.into_iter().zip(colors).enumerate() {
        match c {
            Some(c) if s.pixels > 0.0 => {
                style.stats.push(s);
                style.colors.push(c);
                style.ids.push(k as u32);
            }
            _ => warnings.push(format!("style part {k} has no visible pixels; it is not matched")),
        }
    }
    ensure!(!style.ids.is_empty(), "the style labels hold no part with visible pixels");
    if style.ids.len() == 1 {
        warnings.push("the style image has one part: every scene part takes its colour".into());
    }
    Ok(style)
}

fn entry(view: Option<&str>, part: u32, style: &Style, k: usize, cost: f64) -> Entry {
    Entry {
        view: view.map(str::to_string),
        part,
        style_part: style.ids[k],
        cost,
        hue: style.colors[k].0,
        saturation: style.colors[k].1,
        source: None,
        texture: None,
    }
}

fn run_lift3d(
    p: &MaskMatcherParams,
    raster: &AnyRasterizer,
    splat: &Gaussians,
    scene: &[SceneInput],
    style: &Style,
    warnings: &mut Vec<String>,
) -> Result<(Vec<LabelMap>, GaussianLabels, Vec<Entry>)> {
    let views: Vec<LiftView> = scene
        .iter()
        .map(|s| LiftView { camera: &s.view.camera, labels: s.labels, coverage: s.coverage.as_deref() })
        .collect();
    let opts = ScenePartOptions {
        assign: AssignOptions { background_bias: p.background_bias, ..Default::default() },
        merge_overlap: p.merge_overlap,
        min_part_fraction: p.min_part_fraction,
    };
    let gparts = scene_parts(raster, splat, &views, &opts)?;
    let count = gparts.count as usize;
    let dim = style.stats[0].sum.len();
    let mut stats = vec![PartStats::new(dim); count];
    let mut maps = Vec::with_capacity(scene.len());
    for s in scene {
        ensure!(
            s.features.dim as usize == dim,
            "feature map '{}' has {} channels but the style's has {dim}",
            s.features.name,
            s.features.dim
        );
        let map = lift::render_labels(raster, splat, &gparts, &s.view.camera, p.min_coverage, &s.view.name)?;
        matching::accumulate(&map, s.features, s.coverage.as_deref(), p.normalize, |l| Some(l as usize), &mut stats)?;
        maps.push(map);
    }
    let visible: Vec<usize> = (0..count).filter(|&k| stats[k].pixels > 0.0).collect();
    for k in (0..count).filter(|k| stats[*k].pixels == 0.0) {
        warnings.push(format!("scene part {k} is not visible in any sampled view; no part matched"));
    }
    if visible.is_empty() {
        warnings.push("no scene part was found in the sampled views; no part matched".into());
    }
    let costs: Vec<Vec<f64>> =
        visible.iter().map(|&k| style.stats.iter().map(|e| matching::cost(&stats[k], e, p.metric)).collect()).collect();
    let chosen = if p.one_to_one { matching::assign_one_to_one(&costs) } else { vec![None; visible.len()] };
    let mut entries = Vec::new();
    for (r, &k) in visible.iter().enumerate() {
        let col = chosen[r].unwrap_or_else(|| cheapest(&costs[r]));
        entries.push(entry(None, k as u32, style, col, costs[r][col]));
    }
    Ok((maps, gparts, entries))
}

fn run_dino(
    p: &MaskMatcherParams,
    raster: &AnyRasterizer,
    splat: Option<&Gaussians>,
    scene: &[SceneInput],
    style: &Style,
    warnings: &mut Vec<String>,
) -> Result<(Vec<LabelMap>, GaussianLabels, Vec<Entry>)> {
    let dim = style.stats[0].sum.len();
    let mut entries = Vec::new();
    let mut style_maps = Vec::with_capacity(scene.len());
    for s in scene {
        ensure!(
            s.features.dim as usize == dim,
            "feature map '{}' has {} channels but the style's has {dim}",
            s.features.name,
            s.features.dim
        );
        let stats = s.part_stats(p.normalize)?;
        let mut chosen = vec![NO_LABEL; stats.len()];
        for (part, st) in stats.iter().enumerate().filter(|(_, st)| st.pixels > 0.0) {
            let costs: Vec<f64> = style.stats.iter().map(|e| matching::cost(st, e, p.metric)).collect();
            let k = cheapest(&costs);
            chosen[part] = style.ids[k];
            entries.push(entry(Some(&s.view.name), part as u32, style, k, costs[k]));
        }
        if chosen.iter().all(|&c| c == NO_LABEL) {
            warnings.push(format!("view '{}' has no labelled pixels; no part matched", s.view.name));
        }
        let mut m = s.labels.clone();
        m.count = style.ids.iter().max().map_or(0, |&x| x + 1);
        for l in m.data.iter_mut().filter(|l| **l != NO_LABEL) {
            *l = chosen[*l as usize];
        }
        style_maps.push(m);
    }
    // Per Gaussian, the style part its pixels took (so a fine-tune can tell edited Gaussians).
    let gparts = match splat {
        Some(g) => lift_view_maps(raster, g, scene, &style_maps, p.background_bias)?,
        None => {
            warnings.push("no splat linked: gaussian_parts is empty".into());
            GaussianLabels::default()
        }
    };
    Ok((scene.iter().map(|s| s.labels.clone()).collect(), gparts, entries))
}

impl Node for MaskMatcher {
    type Params = MaskMatcherParams;
    const NAME: &'static str = "mask_matcher";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Match the parts of the sampled views to the parts of a style image by their dense \
features, and give each matched part the style part's colour (circular-mean hue, mean saturation). \
`lift3d` (default) lifts every view's parts onto the splat's Gaussians, joins them across views into scene \
parts (the same Gaussians from every angle), renders those into every view and matches them one-to-one; \
`dino` is the paper's per-view matching. Misses are warnings in the assignment.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Match the demo scene's parts to its example image and draw them.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("views", ArtifactType::ViewSet, "sampled views (RGBA renders: alpha = coverage)"),
            Port::required("labels", ArtifactType::Labels, "part map of each view, named like the view"),
            Port::required("features", ArtifactType::Features, "descriptors of each view, named like the view"),
            Port::required("style", ArtifactType::Image, "the style (edit) image"),
            Port::required("style_labels", ArtifactType::Labels, "the style image's part map (one)"),
            Port::required("style_features", ArtifactType::Features, "the style image's descriptors (one)"),
            Port::optional("splat", ArtifactType::Splat, "the scene (needed by lift3d)"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("parts", ArtifactType::Labels, "part map per sampled view (lift3d: scene parts rendered)"),
            Port::output(
                "gaussian_parts",
                ArtifactType::GaussianLabels,
                "per Gaussian its scene part (dino: its matched style part)",
            ),
            Port::output("assignment", ArtifactType::Json, "matched parts with hue/saturation, and warnings"),
        ]
    }
    fn environment(p: &MaskMatcherParams) -> Option<String> {
        Some(p.backend.environment())
    }
    fn check(p: &MaskMatcherParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine), which let NaN through.
        for (field, v) in [
            ("merge_overlap", p.merge_overlap),
            ("background_bias", p.background_bias.into()),
            ("min_coverage", p.min_coverage.into()),
        ] {
            if v.is_nan() {
                return Err((field.into(), format!("{field} must be a number, not NaN")));
            }
        }
        Ok(())
    }
    fn run(p: &MaskMatcherParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let views = inputs.get::<Vec<View>>("views")?;
        let scene =
            scene_inputs(views, inputs.get::<Vec<LabelMap>>("labels")?, inputs.get::<Vec<FeatureMap>>("features")?)?;
        let mut warnings = Vec::new();
        let style_img = inputs.get::<Image>("style")?;
        let style_labels = inputs.get::<Vec<LabelMap>>("style_labels")?;
        let style =
            style_parts(style_img, style_labels, inputs.get::<Vec<FeatureMap>>("style_features")?, p, &mut warnings)
                .context("style image")?;
        let splat = inputs.opt::<Gaussians>("splat")?;
        let raster = p.backend.rasterizer()?;
        let (parts, gparts, entries) = match p.strategy {
            Strategy::Lift3d => {
                let Some(g) = splat else { bail!("strategy lift3d needs the `splat` input linked") };
                run_lift3d(p, &raster, g, &scene, &style, &mut warnings)?
            }
            Strategy::Dino => run_dino(p, &raster, splat, &scene, &style, &mut warnings)?,
        };
        for w in &warnings {
            ctx.progress.log(&format!("warning: {w}"));
        }
        // The style's name is its label map's (sam_segment's `name`), so merges can tell styles apart.
        let name = style_labels.first().map_or("style", |m| m.name.as_str());
        let a = Assignment { style: name.into(), entries, warnings };
        Ok(Outputs::new().with("parts", parts).with("gaussian_parts", gparts).with("assignment", a.to_json()))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::Artifact;
    use crate::edit::lift::render_labels;
    use crate::edit::parts_scene::{PART_COLORS, PartsScene};
    use crate::imaging::hsv::rgb_to_hsv;
    use crate::node::NoProgress;
    use std::sync::Arc;

    /// Features of a map: one-hot of a "semantic" id per label (what a perfect DINO would give).
    pub(crate) fn features_of(map: &LabelMap, semantic: impl Fn(u32) -> usize, dim: usize) -> FeatureMap {
        let mut data = vec![0.0f32; map.data.len() * dim];
        for (i, &l) in map.data.iter().enumerate() {
            if l != NO_LABEL {
                data[i * dim + semantic(l)] = 1.0;
            }
        }
        FeatureMap { name: map.name.clone(), width: map.width, height: map.height, dim: dim as u32, data }
    }

    /// A style image of `k` vertical stripes of the given colours, labelled 0..k, features
    /// one-hot by `semantic`.
    pub(crate) fn style(colors: &[[f32; 3]], semantic: impl Fn(u32) -> usize) -> (Image, LabelMap, FeatureMap) {
        let (w, h) = (12 * colors.len() as u32, 12);
        let mut img = Image::new(w, h, 3);
        let mut map = LabelMap::new("style", w, h, colors.len() as u32);
        for y in 0..h {
            for x in 0..w {
                let k = x / 12;
                let i = (y * w + x) as usize;
                img.data[i * 3..i * 3 + 3].copy_from_slice(&colors[k as usize]);
                map.data[i] = k;
            }
        }
        let f = features_of(&map, semantic, 4);
        (img, map, f)
    }

    pub(crate) struct Matched {
        pub scene: PartsScene,
        pub views: Vec<View>,
        pub out: Outputs,
    }

    /// The parts scene, per-view label maps with ids permuted per view, features coarser than
    /// the views (half size), and a style image whose stripe k is semantically scene part
    /// `(k + 1) % 3`.
    pub(crate) fn matched(p: &MaskMatcherParams) -> Result<Matched> {
        let scene = PartsScene::new(3, 48);
        let views = scene.views(&scene.splat);
        let mut labels = Vec::new();
        let mut feats = Vec::new();
        for (i, c) in scene.cameras.iter().enumerate() {
            let mut m =
                render_labels(&AnyRasterizer::CPU, &scene.splat, &scene.truth, c, 0.5, &format!("v{i}")).unwrap();
            let full = features_of(&m, |l| l as usize, 4);
            // Coarse 24x24 grid.
            let mut coarse = FeatureMap { width: 24, height: 24, data: vec![0.0; 24 * 24 * 4], ..full.clone() };
            for y in 0..24 {
                for x in 0..24 {
                    let src = ((y * 2) * 48 + x * 2) as usize * 4;
                    let dst = (y * 24 + x) as usize * 4;
                    coarse.data[dst..dst + 4].copy_from_slice(&full.data[src..src + 4]);
                }
            }
            for l in m.data.iter_mut().filter(|l| **l != NO_LABEL) {
                *l = (*l + i as u32) % 3;
            }
            labels.push(m);
            feats.push(coarse);
        }
        let style_colors = [[0.9, 0.9, 0.1], [0.1, 0.8, 0.9], [0.8, 0.1, 0.8]];
        let (simg, smap, sfeat) = style(&style_colors, |k| ((k + 1) % 3) as usize);
        let mut inputs = Inputs::default();
        inputs.insert("views", Arc::new(Artifact::ViewSet(views.clone())));
        inputs.insert("labels", Arc::new(Artifact::Labels(labels)));
        inputs.insert("features", Arc::new(Artifact::Features(feats)));
        inputs.insert("style", Arc::new(Artifact::Image(simg)));
        inputs.insert("style_labels", Arc::new(Artifact::Labels(vec![smap])));
        inputs.insert("style_features", Arc::new(Artifact::Features(vec![sfeat])));
        inputs.insert("splat", Arc::new(Artifact::Splat(scene.splat.clone())));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = MaskMatcher::run(p, &inputs, &ctx)?;
        Ok(Matched { scene, views, out })
    }

    pub(crate) fn params(v: serde_json::Value) -> MaskMatcherParams {
        serde_json::from_value(v).unwrap()
    }

    #[test]
    fn lift3d_matches_scene_parts_one_to_one_with_consistent_parts() {
        let m = matched(&params(serde_json::json!({}))).unwrap();
        let Artifact::Json(a) = &m.out.map["assignment"] else { panic!() };
        let a = Assignment::from_json(a, "a").unwrap();
        let Artifact::GaussianLabels(g) = &m.out.map["gaussian_parts"] else { panic!() };
        assert_eq!(g.count, 3);
        assert_eq!(a.entries.len(), 3, "{a:?}");
        assert!(a.warnings.is_empty(), "{:?}", a.warnings);
        for e in &a.entries {
            assert!(e.view.is_none());
            // Scene part e.part is some true part t; its style part must be the one with semantic t.
            let members: Vec<u32> =
                g.labels.iter().zip(&m.scene.truth.labels).filter(|(l, _)| **l == e.part).map(|(_, t)| *t).collect();
            let t = members[0];
            assert_eq!((e.style_part + 1) % 3, t, "{e:?}");
            let hue = rgb_to_hsv([[0.9, 0.9, 0.1], [0.1, 0.8, 0.9], [0.8, 0.1, 0.8]][e.style_part as usize])[0] * 360.0;
            assert!((e.hue - hue as f64).abs() < 0.5, "{} vs {hue}", e.hue);
        }
        // Parts: one map per view, named like it, the same scene part ids in every view.
        let Artifact::Labels(parts) = &m.out.map["parts"] else { panic!() };
        assert_eq!(
            parts.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            ["v0", "v1", "v2", "v3", "v4", "v5", "v6", "v7"]
        );
        let _ = PART_COLORS;
    }

    #[test]
    fn dino_matches_each_views_parts_by_name() {
        let m = matched(&params(serde_json::json!({"strategy": "dino", "metric": "cosine"}))).unwrap();
        let Artifact::Json(a) = &m.out.map["assignment"] else { panic!() };
        let a = Assignment::from_json(a, "a").unwrap();
        assert_eq!(a.entries.len(), 24);
        for e in &a.entries {
            let i: u32 = e.view.as_ref().unwrap()[1..].parse().unwrap();
            // View i's label l is true part (l + 3 - i % 3) % 3; its style part k has semantic (k + 1) % 3.
            let truth = (e.part + 3 - i % 3) % 3;
            assert_eq!((e.style_part + 1) % 3, truth, "{e:?}");
        }
        let Artifact::GaussianLabels(g) = &m.out.map["gaussian_parts"] else { panic!() };
        assert_eq!(g.labels.len(), m.scene.splat.len());
    }

    #[test]
    fn bad_style_images_and_missing_maps_are_clear() {
        // Flat style: an error naming it.
        let scene = PartsScene::new(2, 32);
        let views = scene.views(&scene.splat);
        let mut inputs = Inputs::default();
        let maps: Vec<LabelMap> = scene
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                render_labels(&AnyRasterizer::CPU, &scene.splat, &scene.truth, c, 0.5, &format!("v{i}")).unwrap()
            })
            .collect();
        let feats: Vec<FeatureMap> = maps.iter().map(|m| features_of(m, |l| l as usize, 4)).collect();
        let (mut simg, smap, sfeat) = style(&[[0.5, 0.2, 0.2], [0.5, 0.2, 0.2]], |k| k as usize);
        inputs.insert("views", Arc::new(Artifact::ViewSet(views.clone())));
        inputs.insert("labels", Arc::new(Artifact::Labels(maps.clone())));
        inputs.insert("features", Arc::new(Artifact::Features(feats.clone())));
        inputs.insert("style", Arc::new(Artifact::Image(simg.clone())));
        inputs.insert("style_labels", Arc::new(Artifact::Labels(vec![smap.clone()])));
        inputs.insert("style_features", Arc::new(Artifact::Features(vec![sfeat])));
        inputs.insert("splat", Arc::new(Artifact::Splat(scene.splat.clone())));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let p = params(serde_json::json!({}));
        let err = format!("{:#}", MaskMatcher::run(&p, &inputs, &ctx).unwrap_err());
        assert!(err.contains("flat colour"), "{err}");
        // One style part: runs, with a warning.
        simg.data[0] = 0.9;
        let mut one = smap.clone();
        one.count = 1;
        one.data.fill(0);
        inputs.insert("style", Arc::new(Artifact::Image(simg)));
        inputs.insert("style_labels", Arc::new(Artifact::Labels(vec![one])));
        let out = MaskMatcher::run(&p, &inputs, &ctx).unwrap();
        let Artifact::Json(a) = &out.map["assignment"] else { panic!() };
        assert!(a["warnings"][0].as_str().unwrap().contains("one part"), "{a}");
        assert_eq!(a["entries"].as_array().unwrap().len(), 2);
        // A view without its label map: named, with the maps there are.
        inputs.insert("labels", Arc::new(Artifact::Labels(maps[1..].to_vec())));
        let err = format!("{:#}", MaskMatcher::run(&p, &inputs, &ctx).unwrap_err());
        assert!(err.contains("no label map in 'labels' named 'v0'") && err.contains("v1"), "{err}");
    }
}
