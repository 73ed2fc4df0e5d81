use crate::raster::backend::{AnyRasterizer, Backend};
use anyhow::{Context, Result, bail, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, FeatureMap, GaussianLabels, Image, LabelMap, NO_LABEL, View};
use crate::camera::view_key::find_view;
use crate::edit::lift::{self, AssignOptions, LiftView};
use crate::edit::mask_parts;
use crate::edit::matching::Metric;
use crate::edit::view_inputs::{coverage, labels_of, lift_view_maps, scene_inputs};
use crate::imaging::resample::resize;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::splat::Gaussians;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LiftStrategy {
    /// Lift the mask onto the Gaussians and render the part into the sampled views; with
    /// `labels` linked and `grow`, snap it to the views' segments and lift again from all.
    Lift3d,
    /// The paper's manual mode: in each sampled view, the segments whose features are nearer
    /// the mask's than any other part of the drawn-on view (needs `labels` and `features`).
    Dino,
}

/// Params of `lift_mask`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LiftMaskParams {
    /// The camera the mask was drawn on: a view name (a frame's file stem) or its index.
    pub view: String,
    /// `lift3d` (lift the mask onto the Gaussians) or `dino` (match segments by features).
    #[serde(default = "lift3d")]
    pub strategy: LiftStrategy,
    /// Multiplies a Gaussian's weight outside the mask before its vote; above 1 keeps
    /// Gaussians on the mask's edge out of the part.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub background_bias: f32,
    /// Pixels where the lifted part covers less than this stay outside it.
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_coverage: f32,
    /// lift3d with `labels` linked: grow the one-view part through the sampled views'
    /// segments (so the part's far side, unseen from the drawn view, joins it).
    #[serde(default = "yes")]
    pub grow: bool,
    /// lift3d growth: a view's segment joins the part when at least this fraction of its
    /// pixels lies inside the rendered part.
    #[serde(default = "half_f64")]
    #[schemars(range(max = 1.0))]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub grow_overlap: f64,
    /// dino: segment-to-candidate cost, as `mask_matcher`'s `metric`.
    #[serde(default = "squared")]
    pub metric: Metric,
    /// dino: scale each descriptor to unit length before comparing.
    #[serde(default = "yes")]
    pub normalize: bool,
    /// Rasteriser: `cpu`, `gpu`, or `auto` (a GPU when one exists that is not a software one).
    #[serde(default)]
    pub backend: Backend,
}

fn lift3d() -> LiftStrategy {
    LiftStrategy::Lift3d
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
fn half() -> f32 {
    0.5
}
fn half_f64() -> f64 {
    0.5
}

pub struct LiftMask;

/// Manual mode: a mask drawn on dataset frame 0 recoloured into the sampled views.
pub const EXAMPLE_GRAPH: &str = r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat" }, params: (width: 128, up: (0.0, 0.0, 1.0))),
    "mask": (kind: "load_image", params: (path: "data/blobs_mask.png")),
    "lifted": (kind: "lift_mask", params: (view: "0"), inputs: {
      "splat": "scene.splat", "cameras": "sampled.cameras", "views": "sampled.views", "mask": "mask.image" }),
    "show": (kind: "show_parts", inputs: { "labels": "lifted.parts", "views": "sampled.views" }),
    "save": (kind: "save_images", inputs: { "images": "show.images" }, params: (dir: "out/parts")),
  },
)"##;

/// White (first channel, or RGB mean, above 0.5) is the part.
fn mask_labels(mask: &Image, view: &View) -> Result<LabelMap> {
    let (w, h) = (view.camera.width, view.camera.height);
    ensure!(
        (mask.width, mask.height) == (w, h),
        "the mask is {}x{} but camera '{}' is {w}x{h}",
        mask.width,
        mask.height,
        view.name
    );
    let c = mask.channels as usize;
    let mut map = LabelMap::new(view.name.clone(), w, h, 1);
    for (l, px) in map.data.iter_mut().zip(mask.data.chunks_exact(c)) {
        let v = if c >= 3 { (px[0] + px[1] + px[2]) / 3.0 } else { px[0] };
        let a = if c == 4 || c == 2 { px[c - 1] } else { 1.0 };
        *l = if v * a > 0.5 { 0 } else { NO_LABEL };
    }
    ensure!(map.data.contains(&0), "the mask is empty: no white pixels (above 0.5) mark the part");
    Ok(map)
}

impl Node for LiftMask {
    type Params = LiftMaskParams;
    const NAME: &'static str = "lift_mask";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Manual mode: lift a mask drawn on one camera's image (white = the part) onto the \
splat's Gaussians and render it into the sampled views. Part 0 is the masked part; `gaussian_parts` marks \
its Gaussians.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Lift a mask drawn on one orbit view of a splat and recolour that part in the sampled views.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("splat", ArtifactType::Splat, "the scene"),
            Port::required("cameras", ArtifactType::ViewSet, "the dataset cameras, holding the drawn-on view"),
            Port::required("views", ArtifactType::ViewSet, "sampled views to render the part into"),
            Port::required("mask", ArtifactType::Image, "white = the part, the size of that camera's image"),
            Port::optional("labels", ArtifactType::Labels, "segments of the sampled views (lift3d growth, dino)"),
            Port::optional("features", ArtifactType::Features, "descriptors of the sampled views (dino)"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("parts", ArtifactType::Labels, "part 0 = the lifted mask, one map per sampled view"),
            Port::output("gaussian_parts", ArtifactType::GaussianLabels, "0 for the part's Gaussians"),
        ]
    }
    fn environment(p: &LiftMaskParams) -> Option<String> {
        Some(p.backend.environment())
    }
    fn check(p: &LiftMaskParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine), which let NaN through.
        for (field, v) in [
            ("background_bias", p.background_bias.into()),
            ("min_coverage", p.min_coverage.into()),
            ("grow_overlap", p.grow_overlap),
        ] {
            if v.is_nan() {
                return Err((field.into(), format!("{field} must be a number, not NaN")));
            }
        }
        Ok(())
    }
    fn run(p: &LiftMaskParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let splat = inputs.get::<Gaussians>("splat")?;
        ensure!(!splat.is_empty(), "the splat has no Gaussians");
        let cameras = inputs.get::<Vec<View>>("cameras")?;
        let views = inputs.get::<Vec<View>>("views")?;
        let view = find_view(cameras, &p.view).context("param `view`")?;
        let mask = inputs.get::<Image>("mask")?;
        let map = mask_labels(mask, view)?;
        let labels = inputs.opt::<Vec<LabelMap>>("labels")?;
        let raster = p.backend.rasterizer()?;
        let (parts, gparts) = match p.strategy {
            LiftStrategy::Lift3d => {
                let gparts = lift3d_part(p, &raster, splat, view, &map, views, labels, ctx)?;
                let parts = views
                    .iter()
                    .map(|v| lift::render_labels(&raster, splat, &gparts, &v.camera, p.min_coverage, &v.name))
                    .collect::<Result<Vec<_>>>()?;
                (parts, gparts)
            }
            LiftStrategy::Dino => {
                let (Some(labels), Some(features)) = (labels, inputs.opt::<Vec<FeatureMap>>("features")?) else {
                    bail!(
                        "strategy dino needs the `labels` and `features` inputs linked (segments and descriptors of the sampled views)"
                    )
                };
                let scene = scene_inputs(views, labels, features)?;
                let drawn = scene.iter().position(|s| s.view.name == view.name).with_context(|| {
                    format!(
                        "strategy dino matches the mask's segments, so the drawn-on view '{}' must be among the \
                         sampled views: add it to view_sampler's `include` (e.g. include: [\"$view\"])",
                        view.name
                    )
                })?;
                let cam = &scene[drawn].view.camera;
                let small = if (cam.width, cam.height) == (mask.width, mask.height) {
                    map
                } else {
                    let resized = resize(mask, cam.width, cam.height, image::imageops::FilterType::Triangle)?;
                    mask_labels(&resized, scene[drawn].view).context("the mask at the sampled view's size")?
                };
                let maps = mask_parts::match_segments(&scene, drawn, &small, p.metric, p.normalize)?;
                let gparts = lift_view_maps(&raster, splat, &scene, &maps, p.background_bias)?;
                (maps, gparts)
            }
        };
        let n = gparts.labels.iter().filter(|&&l| l == 0).count();
        ensure!(n > 0, "no Gaussian lies under the mask on camera '{}'", view.name);
        ctx.progress.log(&format!("{n} Gaussians lifted into the part"));
        Ok(Outputs::new().with("parts", parts).with("gaussian_parts", gparts))
    }
}

/// lift3d: the mask lifted from its view; with segments (and `grow`), the part rendered into
/// every sampled view, snapped to the segments it covers there, and lifted again from the mask
/// and every sampled view together (views where nothing joined vote against the part).
#[allow(clippy::too_many_arguments)]
fn lift3d_part(
    p: &LiftMaskParams,
    raster: &AnyRasterizer,
    splat: &Gaussians,
    view: &View,
    map: &LabelMap,
    views: &[View],
    labels: Option<&Vec<LabelMap>>,
    ctx: &RunContext,
) -> Result<GaussianLabels> {
    let assign = AssignOptions { background_bias: p.background_bias, ..Default::default() };
    let w = lift::lift_view(raster, splat, &LiftView { camera: &view.camera, labels: map, coverage: None })?;
    let mut gparts = lift::assign(&w, &assign);
    drop_occluded(raster, splat, &w, views, &mut gparts)?;
    let Some(labels) = labels.filter(|_| p.grow) else { return Ok(gparts) };
    let before = gparts.labels.iter().filter(|&&l| l == 0).count();
    let coverages: Vec<Option<Vec<f32>>> = views.iter().map(coverage).collect();
    // The drawn view's votes are the same every round: lifted once (above), laid out as the
    // growth maps' (part, abstain, background) with no abstaining weight.
    let drawn_votes: Vec<f32> = w.data.chunks_exact(2).flat_map(|r| [r[0], 0.0, r[1]]).collect();
    // Each round a segment that now lies mostly inside the part joins it; stop when the
    // part no longer changes (a part seen edge-on from the drawn view needs a few rounds).
    for round in 1..=GROW_ROUNDS {
        let grown = views
            .iter()
            .zip(&coverages)
            .map(|(v, c)| {
                let segments = labels_of(v, labels)?;
                let rendered = lift::render_labels(raster, splat, &gparts, &v.camera, p.min_coverage, &v.name)?;
                Ok(mask_parts::grow(segments, &rendered, c.as_deref(), p.grow_overlap))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut votes = drawn_votes.clone();
        for ((v, g), c) in views.iter().zip(&grown).zip(&coverages) {
            let lv =
                lift::lift_view(raster, splat, &LiftView { camera: &v.camera, labels: g, coverage: c.as_deref() })?;
            votes.iter_mut().zip(&lv.data).for_each(|(t, x)| *t += x);
        }
        // Abstaining weight counts for neither the part nor the background.
        let part_or_background =
            lift::LabelWeights { count: 1, data: votes.chunks_exact(3).flat_map(|r| [r[0], r[2]]).collect() };
        let next = lift::assign(&part_or_background, &assign);
        let changed = next.labels.iter().zip(&gparts.labels).filter(|(a, b)| a != b).count();
        gparts = next;
        let after = gparts.labels.iter().filter(|&&l| l == 0).count();
        ctx.progress.log(&format!(
            "growth round {round} through {} views' segments: {before} -> {after} Gaussians",
            views.len()
        ));
        if changed == 0 || (changed as f64) < CONVERGED_SHARE * after as f64 {
            break;
        }
    }
    Ok(gparts)
}

/// At most this many growth rounds.
const GROW_ROUNDS: usize = 4;
/// Growth has converged when fewer than this share of the part's Gaussians change.
const CONVERGED_SHARE: f64 = 0.01;

/// A Gaussian hidden behind the masked surface on the drawn view gets all of its (small)
/// weight there from masked pixels, so plain FlashSplat voting takes it into the part. Such a
/// Gaussian is seen much better from some sampled view: keep it only if the drawn view sees at
/// least `OCCLUSION_RATIO` of the blend weight its best view gives it. Higher ratios also drop
/// the part's own far side (0.25 cut a neighbouring view's IoU from 0.9 to 0.67 in the test).
const OCCLUSION_RATIO: f32 = 0.02;

fn drop_occluded(
    raster: &AnyRasterizer,
    splat: &Gaussians,
    drawn: &lift::LabelWeights,
    views: &[View],
    parts: &mut GaussianLabels,
) -> Result<()> {
    let mut best = vec![0.0f32; splat.len()];
    for v in views {
        let all = LabelMap {
            name: v.name.clone(),
            width: v.camera.width,
            height: v.camera.height,
            count: 1,
            data: vec![0; v.camera.width as usize * v.camera.height as usize],
        };
        let w = lift::lift_view(raster, splat, &LiftView { camera: &v.camera, labels: &all, coverage: None })?;
        for (i, b) in best.iter_mut().enumerate() {
            *b = b.max(w.row(i).iter().sum());
        }
    }
    for (i, l) in parts.labels.iter_mut().enumerate() {
        let here: f32 = drawn.row(i).iter().sum();
        if *l == 0 && here < OCCLUSION_RATIO * best[i] {
            *l = NO_LABEL;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::edit::lift::{part_iou, render_labels};
    use crate::edit::parts_scene::PartsScene;
    use crate::kinds::mask_matcher::tests::features_of;
    use crate::node::NoProgress;
    use std::sync::Arc;

    fn run(p: &LiftMaskParams, scene: &PartsScene, mask: Image) -> Result<Outputs> {
        run_with(p, scene, mask, &[0, 1, 2, 3, 4, 5, 6, 7], false)
    }

    /// Sampled views `sampled`; with `segments`, each view's true parts split in a left and a
    /// right half (ids shuffled per view) as `labels`, and one-hot true-part `features`.
    fn run_with(
        p: &LiftMaskParams,
        scene: &PartsScene,
        mask: Image,
        sampled: &[usize],
        segments: bool,
    ) -> Result<Outputs> {
        let all = scene.views(&scene.splat);
        let views: Vec<View> = sampled.iter().map(|&i| all[i].clone()).collect();
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(scene.splat.clone())));
        inputs.insert("cameras", Arc::new(Artifact::ViewSet(all)));
        if segments {
            let (labels, features) = segments_of(scene, &views);
            inputs.insert("labels", Arc::new(Artifact::Labels(labels)));
            inputs.insert("features", Arc::new(Artifact::Features(features)));
        }
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        inputs.insert("mask", Arc::new(Artifact::Image(mask)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        LiftMask::run(p, &inputs, &ctx)
    }

    fn segments_of(scene: &PartsScene, views: &[View]) -> (Vec<LabelMap>, Vec<FeatureMap>) {
        let k = scene.truth.count;
        let mut labels = Vec::new();
        let mut features = Vec::new();
        for (i, v) in views.iter().enumerate() {
            let truth =
                render_labels(&AnyRasterizer::CPU, &scene.splat, &scene.truth, &v.camera, 0.5, &v.name).unwrap();
            features.push(features_of(&truth, |l| l as usize, 4));
            let mut m = LabelMap::new(v.name.clone(), truth.width, truth.height, 2 * k);
            for (p, (o, &t)) in m.data.iter_mut().zip(&truth.data).enumerate() {
                if t != NO_LABEL {
                    let half = (p as u32 % truth.width >= truth.width / 2) as u32;
                    *o = ((2 * t + half) + 3 * i as u32) % (2 * k);
                }
            }
            labels.push(m);
        }
        (labels, features)
    }

    /// Part 1 as seen from camera `cam`, as a white mask.
    fn mask_of_part(s: &PartsScene, cam: usize) -> Image {
        let truth = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, &s.cameras[cam], 0.5, "m").unwrap();
        let (w, h) = (s.cameras[cam].width, s.cameras[cam].height);
        let mut mask = Image::new(w, h, 3);
        for (i, &l) in truth.data.iter().enumerate() {
            if l == 1 {
                mask.data[i * 3..i * 3 + 3].fill(1.0);
            }
        }
        mask
    }

    /// (found, false, IoU) of part 0 of `out`'s gaussian_parts against true part 1.
    fn gaussian_scores(s: &PartsScene, out: &Outputs) -> (f64, f64, f64) {
        let Artifact::GaussianLabels(g) = &out.map["gaussian_parts"] else { panic!() };
        let (mut tp, mut fp, mut truth) = (0.0, 0.0, 0.0);
        for (&l, &t) in g.labels.iter().zip(&s.truth.labels) {
            tp += (l == 0 && t == 1) as u8 as f64;
            fp += (l == 0 && t != 1) as u8 as f64;
            truth += (t == 1) as u8 as f64;
        }
        (tp / truth, fp / truth, tp / (truth + fp))
    }

    fn params(view: &str) -> LiftMaskParams {
        serde_json::from_value(serde_json::json!({ "view": view })).unwrap()
    }

    #[test]
    fn a_mask_on_one_view_renders_as_the_part_in_the_others() {
        let s = PartsScene::new(3, 48);
        // The mask: part 1 as seen from camera 2.
        let truth2 = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, &s.cameras[2], 0.5, "m").unwrap();
        let mut mask = Image::new(48, 48, 3);
        for (i, &l) in truth2.data.iter().enumerate() {
            if l == 1 {
                mask.data[i * 3..i * 3 + 3].fill(1.0);
            }
        }
        let out = run(&params("v2"), &s, mask.clone()).unwrap();
        let Artifact::Labels(parts) = &out.map["parts"] else { panic!() };
        assert_eq!(parts.len(), 8);
        // Views near the drawn one see the part where the truth has it.
        for i in [1, 2, 3] {
            let t = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, &s.cameras[i], 0.5, "t").unwrap();
            let iou = part_iou(&parts[i], 0, &t, 1);
            assert!(iou > 0.85, "view {i}: IoU {iou}");
        }
        // By index too.
        let by_index = run(&params("2"), &s, mask).unwrap();
        assert_eq!(by_index.map["gaussian_parts"], out.map["gaussian_parts"]);
    }

    #[test]
    fn growth_through_segments_finds_the_far_side_of_the_part() {
        let s = PartsScene::new(3, 48);
        let sampled = [0, 2, 5];
        let mut p = params("v2");
        p.grow = false;
        let one_view = run_with(&p, &s, mask_of_part(&s, 2), &sampled, true).unwrap();
        p.grow = true;
        let grown = run_with(&p, &s, mask_of_part(&s, 2), &sampled, true).unwrap();
        let (found0, false0, iou0) = gaussian_scores(&s, &one_view);
        let (found1, false1, iou1) = gaussian_scores(&s, &grown);
        eprintln!(
            "one view: found {found0:.3} false {false0:.3} IoU {iou0:.3}; grown: {found1:.3} {false1:.3} {iou1:.3}"
        );
        assert!(found1 > found0 + 0.1, "growth finds more: {found0} -> {found1}");
        assert!(false1 < 0.05, "few false Gaussians: {false1}");
        assert!(iou1 > 0.8 && iou1 > iou0, "IoU {iou0} -> {iou1}");
        // The far view (5, opposite the drawn 2 across the circle) sees the part where the truth has it.
        let Artifact::Labels(parts) = &grown.map["parts"] else { panic!() };
        let t = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, &s.cameras[5], 0.5, "t").unwrap();
        assert!(part_iou(&parts[2], 0, &t, 1) > 0.85, "far view IoU {}", part_iou(&parts[2], 0, &t, 1));
    }

    #[test]
    fn dino_matches_the_masks_segments_in_every_sampled_view() {
        let s = PartsScene::new(3, 48);
        let sampled = [0, 2, 5];
        let mut p = params("v2");
        p.strategy = LiftStrategy::Dino;
        let out = run_with(&p, &s, mask_of_part(&s, 2), &sampled, true).unwrap();
        let Artifact::Labels(parts) = &out.map["parts"] else { panic!() };
        for (m, &i) in parts.iter().zip(&sampled) {
            let t = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, &s.cameras[i], 0.5, "t").unwrap();
            let iou = part_iou(m, 0, &t, 1);
            assert!(iou > 0.9, "view {i}: IoU {iou}");
        }
        let (found, false_, iou) = gaussian_scores(&s, &out);
        eprintln!("dino: found {found:.3} false {false_:.3} IoU {iou:.3}");
        assert!(iou > 0.8, "{iou}");
        // The drawn view must be sampled; both inputs must be linked.
        let err = format!("{:#}", run_with(&p, &s, mask_of_part(&s, 2), &[0, 5], true).unwrap_err());
        assert!(err.contains("'v2' must be among the sampled views") && err.contains("include"), "{err}");
        let err = format!("{:#}", run_with(&p, &s, mask_of_part(&s, 2), &sampled, false).unwrap_err());
        assert!(err.contains("`labels` and `features`"), "{err}");
    }

    #[test]
    fn bad_masks_and_views_are_clear_errors() {
        let s = PartsScene::new(2, 32);
        let err = run(&params("v0"), &s, Image::new(20, 10, 1)).unwrap_err().to_string();
        assert!(err.contains("20x10") && err.contains("32x32"), "{err}");
        let err = run(&params("v0"), &s, Image::new(32, 32, 1)).unwrap_err().to_string();
        assert!(err.contains("empty"), "{err}");
        let err = format!("{:#}", run(&params("front"), &s, Image::new(32, 32, 1)).unwrap_err());
        assert!(err.contains("'front' names no camera") && err.contains("v0, v1"), "{err}");
    }
}
