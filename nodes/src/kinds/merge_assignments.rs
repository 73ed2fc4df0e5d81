use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::edit::matching::{Assignment, merge};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `merge_assignments` (none).
#[derive(Clone, Debug, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MergeAssignmentsParams {}

pub struct MergeAssignments;

/// Two style images matched to the same scene parts, the better match kept per part.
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
    "cosine": (kind: "mask_matcher", params: (metric: "cosine"), inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "scene.style", "style_labels": "style_seg.labels", "style_features": "style_emb.features" }),
    "merged": (kind: "merge_assignments", inputs: { "a": "match.assignment", "b": "cosine.assignment" }),
    "save": (kind: "save_json", inputs: { "json": "merged.assignment" }, params: (path: "out/merged.json")),
  },
)"##;

impl Node for MergeAssignments {
    type Params = MergeAssignmentsParams;
    const NAME: &'static str = "merge_assignments";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Merge two assignments over the same scene parts (two style images): for each \
(view, part) keep the entry of lower cost. Each entry records in `source` which style it came from.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Merge two matchings of the same scene parts, keeping the cheaper entry of each part.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("a", ArtifactType::Json, "an assignment (mask_matcher)"),
            Port::required("b", ArtifactType::Json, "another assignment over the same parts"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("assignment", ArtifactType::Json, "the cheaper entry per part, with its source style")]
    }
    fn run(_: &MergeAssignmentsParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let a = Assignment::from_json(inputs.get("a")?, "input 'a'")?;
        let b = Assignment::from_json(inputs.get("b")?, "input 'b'")?;
        Ok(Outputs::new().with("assignment", merge(&a, &b).to_json()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::node::NoProgress;
    use std::sync::Arc;

    #[test]
    fn merges_by_cost_and_refuses_non_assignments() {
        let a = serde_json::json!({"style": "a", "entries": [
            {"view": null, "part": 0, "style_part": 1, "cost": 0.5, "hue": 10.0, "saturation": 0.5}], "warnings": []});
        let b = serde_json::json!({"style": "b", "entries": [
            {"view": null, "part": 0, "style_part": 0, "cost": 0.25, "hue": 99.0, "saturation": 0.5}], "warnings": []});
        let mut inputs = Inputs::default();
        inputs.insert("a", Arc::new(Artifact::Json(a)));
        inputs.insert("b", Arc::new(Artifact::Json(b)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = MergeAssignments::run(&MergeAssignmentsParams {}, &inputs, &ctx).unwrap();
        let Artifact::Json(m) = &out.map["assignment"] else { panic!() };
        assert_eq!(m["entries"][0]["hue"], 99.0);
        assert_eq!(m["entries"][0]["source"], "b");
        inputs.insert("b", Arc::new(Artifact::Json(serde_json::json!([1, 2]))));
        let err = MergeAssignments::run(&MergeAssignmentsParams {}, &inputs, &ctx).unwrap_err().to_string();
        assert!(err.contains("input 'b'"), "{err}");
    }
}
