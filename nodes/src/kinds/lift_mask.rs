use anyhow::{Context, Result, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, NO_LABEL, View};
use crate::camera::view_key::find_view;
use crate::edit::lift::{self, AssignOptions, LiftView};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::splat::Gaussians;

/// Params of `lift_mask`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LiftMaskParams {
    /// The camera the mask was drawn on: a view name (a frame's file stem) or its index.
    pub view: String,
    /// Multiplies a Gaussian's weight outside the mask before its vote; above 1 keeps
    /// Gaussians on the mask's edge out of the part.
    #[serde(default = "one")]
    #[schemars(range(min = 0.0))]
    pub background_bias: f32,
    /// Pixels where the lifted part covers less than this stay outside it.
    #[serde(default = "half")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub min_coverage: f32,
}

fn one() -> f32 {
    1.0
}
fn half() -> f32 {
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
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("parts", ArtifactType::Labels, "part 0 = the lifted mask, one map per sampled view"),
            Port::output("gaussian_parts", ArtifactType::GaussianLabels, "0 for the part's Gaussians"),
        ]
    }
    fn check(p: &LiftMaskParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine), which let NaN through.
        for (field, v) in [("background_bias", p.background_bias), ("min_coverage", p.min_coverage)] {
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
        let map = mask_labels(inputs.get::<Image>("mask")?, view)?;
        let w = lift::lift_view(splat, &LiftView { camera: &view.camera, labels: &map, coverage: None })?;
        let mut gparts = lift::assign(&w, &AssignOptions { background_bias: p.background_bias, ..Default::default() });
        drop_occluded(splat, &w, views, &mut gparts)?;
        let n = gparts.labels.iter().filter(|&&l| l == 0).count();
        ensure!(n > 0, "no Gaussian lies under the mask on camera '{}'", view.name);
        ctx.progress.log(&format!("{n} Gaussians lifted into the part"));
        let parts = views
            .iter()
            .map(|v| lift::render_labels(splat, &gparts, &v.camera, p.min_coverage, &v.name))
            .collect::<Result<Vec<_>>>()?;
        Ok(Outputs::new().with("parts", parts).with("gaussian_parts", gparts))
    }
}

/// A Gaussian hidden behind the masked surface on the drawn view gets all of its (small)
/// weight there from masked pixels, so plain FlashSplat voting takes it into the part. Such a
/// Gaussian is seen much better from some sampled view: keep it only if the drawn view sees at
/// least `OCCLUSION_RATIO` of the blend weight its best view gives it. Higher ratios also drop
/// the part's own far side (0.25 cut a neighbouring view's IoU from 0.9 to 0.67 in the test).
const OCCLUSION_RATIO: f32 = 0.02;

fn drop_occluded(
    splat: &Gaussians,
    drawn: &lift::LabelWeights,
    views: &[View],
    parts: &mut crate::artifact::GaussianLabels,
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
        let w = lift::lift_view(splat, &LiftView { camera: &v.camera, labels: &all, coverage: None })?;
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
    use crate::node::NoProgress;
    use std::sync::Arc;

    fn run(p: &LiftMaskParams, scene: &PartsScene, mask: Image) -> Result<Outputs> {
        let views = scene.views(&scene.splat);
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(scene.splat.clone())));
        inputs.insert("cameras", Arc::new(Artifact::ViewSet(views.clone())));
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        inputs.insert("mask", Arc::new(Artifact::Image(mask)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        LiftMask::run(p, &inputs, &ctx)
    }

    fn params(view: &str) -> LiftMaskParams {
        serde_json::from_value(serde_json::json!({ "view": view })).unwrap()
    }

    #[test]
    fn a_mask_on_one_view_renders_as_the_part_in_the_others() {
        let s = PartsScene::new(3, 48);
        // The mask: part 1 as seen from camera 2.
        let truth2 = render_labels(&s.splat, &s.truth, &s.cameras[2], 0.5, "m").unwrap();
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
            let t = render_labels(&s.splat, &s.truth, &s.cameras[i], 0.5, "t").unwrap();
            let iou = part_iou(&parts[i], 0, &t, 1);
            assert!(iou > 0.85, "view {i}: IoU {iou}");
        }
        // By index too.
        let by_index = run(&params("2"), &s, mask).unwrap();
        assert_eq!(by_index.map["gaussian_parts"], out.map["gaussian_parts"]);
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
