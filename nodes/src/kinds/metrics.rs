use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::artifact::{ArtifactType, GaussianLabels, LabelMap, NamedImage, View};
use crate::edit::metrics::{MetricsInput, compute, parse_assignment, pick_map};
use crate::edit::texture_metrics::texture_scores;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;
use crate::splat::Gaussians;
use crate::vision::texture_net::texture_net;

/// Params of `metrics`.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug)]
#[serde(deny_unknown_fields)]
pub struct MetricsParams {
    /// Pixels around the edited area left out of `containment_psnr_db` (edges blend two parts).
    #[schemars(range(max = 64))]
    #[serde(default = "two")]
    pub dilate: u32,
    /// With `textures`: VGG16 weights for the texture scores (as finetune's `vgg`); without, the
    /// seeded random conv bank.
    #[serde(default)]
    pub vgg: Option<InputPath>,
    /// Seed of the random conv bank (without `vgg`); use finetune's to score with its features.
    #[serde(default)]
    pub net_seed: u64,
    /// Pixels of context around each textured part's box.
    #[schemars(range(max = 256))]
    #[serde(default = "four")]
    pub texture_margin: u32,
}

fn four() -> u32 {
    4
}

fn two() -> u32 {
    2
}

pub struct Metrics;

impl Node for Metrics {
    type Params = MetricsParams;
    const NAME: &'static str = "metrics";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Measure an edit on held-out cameras: `containment_psnr_db` (unedited pixels of the \
edited splat's renders against the original's), `region_iou` (edited area against the ground-truth parts, with \
`truth`), `hue_error_deg` (edited pixels' hue against the target hue), `hue_spread_deg` (how much a part's mean \
hue varies between views), `matched_correctly` of `parts` (with `truth`, `style_truth` and `style_labels`), and \
`seconds` (per-node times; an empty object, the engine owns the clock). With `textures` linked (texture_reformer's; \
parts textured by the assignment's `texture` entries) also `texture_nnfm_before`, `texture_nnfm_after` (NNFM distance \
of each textured part's held-out renders, cropped to its box, to its texture; lower is closer), `texture_gram_after` \
(relu3 Gram distance), `texture_views` and `texture_net`. The edited splat may have more Gaussians than the original \
(densified texture stage): areas come from the original's parts. Definitions: nodes/src/edit/metrics.rs, \
nodes/src/edit/texture_metrics.rs.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Score a correspondence edit of the demo scene on its held-out views.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("original", ArtifactType::Splat, "the splat before the edit"),
            Port::required(
                "edited",
                ArtifactType::Splat,
                "the splat after it (the same Gaussians, or more after densifying)",
            ),
            Port::required("heldout", ArtifactType::ViewSet, "cameras nobody edited (view_sampler.heldout)"),
            Port::required("gaussian_parts", ArtifactType::GaussianLabels, "lifted parts of the original's Gaussians"),
            Port::required("assignment", ArtifactType::Json, "which parts were edited, to which hue"),
            Port::optional("truth", ArtifactType::GaussianLabels, "ground-truth part of every Gaussian"),
            Port::optional("style_truth", ArtifactType::Labels, "true parts of the style image (same ids as truth)"),
            Port::optional("style_labels", ArtifactType::Labels, "the style image's segmentation the matcher used"),
            Port::optional(
                "textures",
                ArtifactType::ImageSet,
                "textures by name (texture_reformer), for texture scores",
            ),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("metrics", ArtifactType::Json, "the numbers, keys as documented")]
    }
    fn run(p: &MetricsParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let assignment = inputs.get::<serde_json::Value>("assignment")?;
        let targets = parse_assignment(assignment)?;
        if targets.is_empty() {
            ctx.progress.log("the assignment edits no part (for every view): edited-area metrics are null");
        }
        let style_name = assignment.get("style").and_then(|s| s.as_str()).unwrap_or("style");
        let style = match (inputs.opt::<Vec<LabelMap>>("style_truth")?, inputs.opt::<Vec<LabelMap>>("style_labels")?) {
            (Some(t), Some(l)) => {
                Some((pick_map(t, style_name, "style_truth")?, pick_map(l, style_name, "style_labels")?))
            }
            (None, None) => None,
            _ => anyhow::bail!("link both `style_truth` and `style_labels`, or neither"),
        };
        let m = compute(&MetricsInput {
            original: inputs.get::<Gaussians>("original")?,
            edited: inputs.get::<Gaussians>("edited")?,
            heldout: inputs.get::<Vec<View>>("heldout")?,
            gaussian_parts: inputs.get::<GaussianLabels>("gaussian_parts")?,
            targets: &targets,
            truth: inputs.opt::<GaussianLabels>("truth")?,
            style,
            dilate: p.dilate,
        })?;
        // Per-node seconds belong to the engine, which times every node; this node hands on an
        // empty object for it to fill (see the report).
        let mut json = m.to_json(serde_json::json!({}));
        if let Some(textures) = inputs.opt::<Vec<NamedImage>>("textures")? {
            let textured = textured_parts(assignment, textures)?;
            if textured.is_empty() {
                ctx.progress.log("no assignment entry carries a texture: texture scores are null");
            }
            let net = texture_net(crate::kinds::finetune::vgg_path(&p.vgg), p.net_seed)?;
            let t = texture_scores(
                inputs.get::<Gaussians>("original")?,
                inputs.get::<Gaussians>("edited")?,
                inputs.get::<Vec<View>>("heldout")?,
                inputs.get::<GaussianLabels>("gaussian_parts")?,
                &textured,
                textures,
                net.as_ref(),
                p.texture_margin,
            )?;
            if let (Some(obj), Value::Object(more)) = (json.as_object_mut(), t.to_json()) {
                obj.extend(more);
            }
        }
        ctx.progress.log(&serde_json::to_string(&json)?);
        Ok(Outputs::new().with("metrics", json))
    }
}

/// (part, index into `textures`) of each scene-wide entry carrying a `texture`.
fn textured_parts(assignment: &Value, textures: &[NamedImage]) -> Result<Vec<(u32, usize)>> {
    let mut out: Vec<(u32, usize)> = Vec::new();
    for e in assignment.get("entries").and_then(Value::as_array).into_iter().flatten() {
        let (Some(name), Some(part)) =
            (e.get("texture").and_then(Value::as_str), e.get("part").and_then(Value::as_u64))
        else {
            continue;
        };
        if e.get("view").is_some_and(|v| !v.is_null()) || out.iter().any(|o| o.0 == part as u32) {
            continue;
        }
        let t = textures.iter().position(|t| t.name == name).with_context(|| {
            let have: Vec<&str> = textures.iter().map(|t| t.name.as_str()).collect();
            format!(
                "the assignment gives part {part} texture '{name}', which `textures` lacks (it has {})",
                have.join(", ")
            )
        })?;
        out.push((part as u32, t));
    }
    Ok(out)
}

/// The kind's example graph (run by tests/node_examples.rs).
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
    "recolored": (kind: "hsv_recolor", inputs: {
      "views": "sampled.views", "parts": "match.parts", "assignment": "match.assignment" }),
    "tuned": (kind: "finetune", params: (iters: 100), inputs: { "splat": "scene.splat", "views": "recolored.views" }),
    "metrics": (kind: "metrics", inputs: {
      "original": "scene.splat", "edited": "tuned.splat", "heldout": "sampled.heldout",
      "gaussian_parts": "match.gaussian_parts", "assignment": "match.assignment", "truth": "scene.truth",
      "style_truth": "scene.style_truth", "style_labels": "style_seg.labels" }),
    "save": (kind: "save_json", inputs: { "json": "metrics.metrics" }, params: (path: "out/metrics.json")),
  },
)"##;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::edit::demo_scene::{BOX, DemoOptions, build};
    use crate::node::NoProgress;
    use std::sync::Arc;

    #[test]
    fn runs_on_ports_and_wants_both_style_inputs() {
        let s = build(&DemoOptions { views: 4, width: 32, height: 24, style_width: 32, style_height: 24, seed: 0 })
            .unwrap();
        let mut inputs = Inputs::default();
        inputs.insert("original", Arc::new(Artifact::Splat(s.splat.clone())));
        inputs.insert("edited", Arc::new(Artifact::Splat(s.splat)));
        inputs.insert("heldout", Arc::new(Artifact::ViewSet(s.views)));
        inputs.insert("gaussian_parts", Arc::new(Artifact::GaussianLabels(s.truth.clone())));
        inputs.insert("truth", Arc::new(Artifact::GaussianLabels(s.truth)));
        let a = serde_json::json!({"style": "style", "entries": [{"view": null, "part": BOX, "style_part": BOX,
            "cost": 0.0, "hue": 215.0, "saturation": 0.7}], "warnings": []});
        inputs.insert("assignment", Arc::new(Artifact::Json(a)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let p: MetricsParams = serde_json::from_value(serde_json::json!({})).unwrap();
        let out = Metrics::run(&p, &inputs, &ctx).unwrap();
        let Some(Artifact::Json(m)) = out.map.get("metrics") else { panic!("no metrics") };
        assert_eq!(m["containment_psnr_db"], 100.0);
        assert_eq!(m["region_iou"], 1.0);
        assert_eq!(m["seconds"], serde_json::json!({}));
        assert!(m["matched_correctly"].is_null());
        inputs.insert("style_truth", Arc::new(Artifact::Labels(vec![s.style_truth])));
        let err = Metrics::run(&p, &inputs, &ctx).unwrap_err().to_string();
        assert!(err.contains("style_labels"), "{err}");
    }
}
