use anyhow::{Context, Result, bail};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, View};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;
use crate::vision::hed::Hed;
use crate::vision::sam::{SamModel, SamOptions};
use crate::vision::segment::{SegmentOptions, segment};

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug, Default)]
#[serde(rename_all = "snake_case")]
pub enum SegmentBackend {
    /// Classical segmenter, no download (graph segmentation in Lab merged to `parts`).
    #[default]
    Builtin,
    /// SAM through ONNX Runtime with the `encoder` and `decoder` files.
    Onnx,
}

/// Params of `sam_segment`.
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct SamSegmentParams {
    /// Which segmenter: `builtin` (default, no weights) or `onnx` (SAM).
    #[serde(default)]
    pub backend: SegmentBackend,
    /// Parts per image (object parts; a transparent background is not a part). Fewer come
    /// out when an image has fewer distinct regions (a flat image gives one).
    #[schemars(range(min = 1, max = 64))]
    #[serde(default = "default_parts")]
    pub parts: u32,
    /// Name of the label map made for a linked `image` (views name their own maps).
    #[serde(default = "default_name")]
    pub name: String,
    /// builtin: HED weights (`vgg16_hed.safetensors`); when given, HED edges set the
    /// boundary strength used in merging.
    #[serde(default)]
    pub hed: Option<InputPath>,
    /// builtin: longest image side HED runs at (the edges are upsampled back).
    #[schemars(range(min = 32, max = 2048))]
    #[serde(default = "default_hed_resolution")]
    pub hed_resolution: u32,
    /// onnx: SAM image encoder (.onnx).
    #[serde(default)]
    pub encoder: Option<InputPath>,
    /// onnx: SAM mask decoder (.onnx).
    #[serde(default)]
    pub decoder: Option<InputPath>,
    /// onnx: point prompts per image side.
    #[schemars(range(min = 1, max = 128))]
    #[serde(default = "default_points")]
    pub points_per_side: u32,
    /// onnx: keep masks whose predicted IoU is at least this.
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "default_iou")]
    pub pred_iou_thresh: f32,
    /// onnx: keep masks whose stability score is at least this.
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "default_stability")]
    pub stability_score_thresh: f32,
    /// onnx: logit offset of the stability score.
    #[serde(default = "default_offset")]
    pub stability_score_offset: f32,
    /// onnx: box IoU above which the lower-scoring mask is dropped.
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "default_nms")]
    pub box_nms_thresh: f32,
    /// onnx: masks smaller than this many pixels are dropped.
    #[serde(default)]
    pub min_mask_region_area: u32,
}

fn default_parts() -> u32 {
    6
}
fn default_name() -> String {
    "style".into()
}
fn default_hed_resolution() -> u32 {
    160
}
fn default_points() -> u32 {
    32
}
fn default_iou() -> f32 {
    0.88
}
fn default_stability() -> f32 {
    0.95
}
fn default_offset() -> f32 {
    1.0
}
fn default_nms() -> f32 {
    0.7
}

/// The images a vision node works on: each view's image under the view's name, or the
/// one linked `image` under `image_name`. Exactly one of the two inputs must be linked.
pub fn named_images<'a>(kind: &str, inputs: &'a Inputs, image_name: &str) -> Result<Vec<(String, &'a Image)>> {
    match (inputs.opt::<Vec<View>>("views")?, inputs.opt::<Image>("image")?) {
        (Some(_), Some(_)) => bail!("{kind}: link either `views` or `image`, not both"),
        (None, None) => bail!("{kind}: link `views` (a ViewSet) or `image` (an Image); neither is linked"),
        (None, Some(img)) => Ok(vec![(image_name.to_string(), img)]),
        (Some(views), None) => {
            if views.is_empty() {
                bail!("{kind}: the linked `views` hold no view");
            }
            views
                .iter()
                .map(|v| {
                    let img = v.image.as_ref().with_context(|| {
                        format!("{kind}: view '{}' has no image (render the views or load them with images)", v.name)
                    })?;
                    Ok((v.name.clone(), img))
                })
                .collect()
        }
    }
}

pub struct SamSegment;

impl Node for SamSegment {
    type Params = SamSegmentParams;
    const NAME: &'static str = "sam_segment";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Parts of each view (or of one image) as label maps. Backend `builtin` (default, no \
download): bilateral smoothing, graph segmentation in CIE Lab, region merging down to `parts` (HED edges sharpen \
boundaries when `hed` names vgg16_hed.safetensors). Backend `onnx`: SAM's automatic mask generator with the user's \
`encoder` and `decoder`, largest `parts - 1` masks plus the rest. Transparent pixels (alpha < 0.5) get no label; \
part ids run in decreasing area; a flat image gives a single part.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Segment a small photo into parts with the built-in segmenter.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::optional("views", ArtifactType::ViewSet, "views with images; one label map per view, named like it"),
            Port::optional("image", ArtifactType::Image, "a single image (the style image); its map is named `name`"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("labels", ArtifactType::Labels, "one label map per view, or one for the image")]
    }
    fn check(p: &SamSegmentParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine); these are the other rules.
        if p.name.is_empty() {
            return Err(("name".into(), "name must not be empty".into()));
        }
        if p.backend == SegmentBackend::Onnx {
            let missing: Vec<&str> = [("encoder", &p.encoder), ("decoder", &p.decoder)]
                .into_iter()
                .filter(|(_, v)| v.is_none())
                .map(|(n, _)| n)
                .collect();
            if let Some(first) = missing.first() {
                return Err((
                    first.to_string(),
                    format!("backend onnx needs SAM `encoder` and `decoder` files; missing: {}", missing.join(", ")),
                ));
            }
        }
        for (field, v) in [
            ("pred_iou_thresh", p.pred_iou_thresh),
            ("stability_score_thresh", p.stability_score_thresh),
            ("box_nms_thresh", p.box_nms_thresh),
        ] {
            if v.is_nan() {
                return Err((field.into(), format!("{field} must be a number, not NaN")));
            }
        }
        if !p.stability_score_offset.is_finite() {
            return Err(("stability_score_offset".into(), "stability_score_offset must be finite".into()));
        }
        Ok(())
    }
    fn run(p: &SamSegmentParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let images = named_images(Self::NAME, inputs, &p.name)?;
        ctx.progress.set_steps(images.len() as u64);
        let mut maps: Vec<LabelMap> = Vec::with_capacity(images.len());
        match p.backend {
            SegmentBackend::Builtin => {
                let hed = p.hed.as_ref().map(|h| Hed::load(&h.0)).transpose()?;
                let opts = SegmentOptions { parts: p.parts, ..SegmentOptions::default() };
                for (k, (name, img)) in images.iter().enumerate() {
                    let edges = hed.as_ref().map(|h| h.edges(img, p.hed_resolution)).transpose()?;
                    maps.push(segment(img, name, &opts, edges.as_deref())?);
                    ctx.progress.step(k as u64 + 1, name);
                }
            }
            SegmentBackend::Onnx => {
                let (Some(enc), Some(dec)) = (&p.encoder, &p.decoder) else {
                    bail!("backend onnx needs SAM `encoder` and `decoder` files");
                };
                let mut model = SamModel::load(&enc.0, &dec.0)?;
                let opts = SamOptions {
                    points_per_side: p.points_per_side,
                    pred_iou_thresh: p.pred_iou_thresh,
                    stability_score_thresh: p.stability_score_thresh,
                    stability_score_offset: p.stability_score_offset,
                    box_nms_thresh: p.box_nms_thresh,
                    min_mask_region_area: p.min_mask_region_area,
                    parts: p.parts,
                };
                for (k, (name, img)) in images.iter().enumerate() {
                    maps.push(model.segment(img, name, &opts)?);
                    ctx.progress.step(k as u64 + 1, name);
                }
            }
        }
        for m in &maps {
            ctx.progress.log(&format!("{}: {} parts", m.name, m.count));
        }
        Ok(Outputs::new().with("labels", maps))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"// Segment a photo into 5 parts with the built-in segmenter.
(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "parts": (kind: "sam_segment", inputs: { "image": "photo.image" }, params: (parts: 5)),
    "show": (kind: "show_parts", inputs: { "labels": "parts.labels" }),
    "save": (kind: "save_images", inputs: { "images": "show.images" }, params: (dir: "out/parts")),
  },
)
"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::camera::Camera;
    use crate::node::NoProgress;
    use crate::vision::segment_eval::{mean_best_iou, synthetic_scene};
    use std::sync::Arc;

    /// Params from JSON through serde and the kind's check, as the engine parses them.
    fn params(json: serde_json::Value) -> Result<SamSegmentParams, String> {
        let p: SamSegmentParams = serde_json::from_value(json).map_err(|e| e.to_string())?;
        SamSegment::check(&p).map_err(|(f, m)| format!("{f}: {m}"))?;
        Ok(p)
    }

    fn run(p: &SamSegmentParams, inputs: Inputs) -> Result<Vec<LabelMap>> {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = SamSegment::run(p, &inputs, &ctx)?;
        match out.map.into_values().next().unwrap() {
            Artifact::Labels(l) => Ok(l),
            _ => unreachable!(),
        }
    }

    fn view(name: &str, img: Option<Image>) -> View {
        let camera = Camera::look_at([0.0, 0.0, 3.0], [0.0; 3], [0.0, 1.0, 0.0], 8, 8, 1.0).unwrap();
        View { name: name.into(), camera, image: img, mask: None }
    }

    #[test]
    fn segments_views_by_name_and_an_image_as_style() {
        let (img, truth) = synthetic_scene(80, 60, 3, true);
        let mut inputs = Inputs::default();
        inputs.insert(
            "views",
            Arc::new(Artifact::ViewSet(vec![view("a", Some(img.clone())), view("b", Some(img.clone()))])),
        );
        let p = params(serde_json::json!({"parts": 3})).unwrap();
        let maps = run(&p, inputs).unwrap();
        assert_eq!(maps.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), ["a", "b"]);
        assert!(mean_best_iou(&maps[0], &truth).unwrap() > 0.9);
        let mut inputs = Inputs::default();
        inputs.insert("image", Arc::new(Artifact::Image(img)));
        let maps = run(&p, inputs).unwrap();
        assert_eq!(maps.len(), 1);
        assert_eq!(maps[0].name, "style");
    }

    #[test]
    fn input_and_param_errors_are_clear() {
        let p = params(serde_json::json!({})).unwrap();
        let e = run(&p, Inputs::default()).unwrap_err().to_string();
        assert!(e.contains("neither is linked"), "{e}");
        let mut both = Inputs::default();
        both.insert("views", Arc::new(Artifact::ViewSet(vec![view("a", None)])));
        both.insert("image", Arc::new(Artifact::Image(Image::new(4, 4, 3))));
        assert!(run(&p, both).unwrap_err().to_string().contains("not both"));
        let mut no_image = Inputs::default();
        no_image.insert("views", Arc::new(Artifact::ViewSet(vec![view("cam_7", None)])));
        assert!(run(&p, no_image).unwrap_err().to_string().contains("view 'cam_7' has no image"));
        let e = params(serde_json::json!({"backend": "onnx"})).unwrap_err();
        assert!(e.contains("encoder") && e.contains("decoder"), "{e}");
        let e = params(serde_json::json!({"backend": "onnx", "encoder": "enc.onnx"})).unwrap_err();
        assert!(e.contains("missing: decoder"), "{e}");
        // Ranges are the schema's (the engine checks them at load, with positions).
        let schema = schemars::schema_for!(SamSegmentParams);
        let parts = &schema.as_value()["properties"]["parts"];
        assert_eq!((parts["minimum"].as_f64(), parts["maximum"].as_f64()), (Some(1.0), Some(64.0)));
        let e = params(serde_json::json!({"name": ""})).unwrap_err();
        assert!(e.starts_with("name:"), "{e}");
        assert!(params(serde_json::json!({"colour": 1})).is_err());
        let hed = params(serde_json::json!({"hed": "/nonexistent/vgg16_hed.safetensors"})).unwrap();
        let mut inputs = Inputs::default();
        inputs.insert("image", Arc::new(Artifact::Image(synthetic_scene(20, 20, 1, false).0)));
        let e = run(&hed, inputs).unwrap_err().to_string();
        assert!(e.contains("vgg16_hed.safetensors"), "{e}");
    }
}
