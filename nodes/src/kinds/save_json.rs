use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::atomic_file::write_atomic;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::OutputPath;

/// Params of `save_json`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveJsonParams {
    /// File to write, relative to the graph file (pretty-printed JSON).
    pub path: OutputPath,
}

pub struct SaveJson;

impl Node for SaveJson {
    type Params = SaveJsonParams;
    const NAME: &'static str = "save_json";
    const DOC: &'static str = "Write a Json artifact (an assignment, metrics, a report) to a file, pretty-printed, \
atomically (temp file, then rename).";

    fn inputs() -> Vec<Port> {
        vec![Port::required("json", ArtifactType::Json, "document to write")]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn run(p: &SaveJsonParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let doc = inputs.get::<serde_json::Value>("json")?;
        let mut text = serde_json::to_string_pretty(doc).context("the document does not serialise")?;
        text.push('\n');
        write_atomic(&p.path.0, |w| Ok(w.write_all(text.as_bytes())?))
            .with_context(|| format!("cannot write {}", p.path.0.display()))?;
        Ok(Outputs::new())
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Write what the demo's matcher decided.",
            graph: r##"(
  nodes: {
    "scene": (kind: "demo_scene", params: (views: 8, width: 64, height: 48)),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "seg": (kind: "sam_segment", inputs: { "views": "sampled.views" }, params: (parts: 4)),
    "emb": (kind: "dino_embed", inputs: { "views": "sampled.views", "labels": "seg.labels" }),
    "style_seg": (kind: "sam_segment", inputs: { "image": "scene.style" }, params: (parts: 4)),
    "style_emb": (kind: "dino_embed", inputs: { "image": "scene.style", "labels": "style_seg.labels" }),
    "match": (kind: "mask_matcher", inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "scene.style", "style_labels": "style_seg.labels", "style_features": "style_emb.features" }),
    "save": (kind: "save_json", inputs: { "json": "match.assignment" }, params: (path: "out/assignment.json")),
  },
)"##,
        }]
    }
}
