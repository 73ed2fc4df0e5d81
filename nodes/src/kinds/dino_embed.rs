use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sam_segment::named_images;
use crate::artifact::{ArtifactType, FeatureMap, LabelMap};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;
use crate::vision::dino::{DinoModel, DinoOptions};
use crate::vision::embed::{EmbedOptions, embed};
use crate::vision::vgg::Vgg16;

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug, Default)]
#[serde(rename_all = "snake_case")]
pub enum EmbedBackend {
    /// Weight-free descriptors: Lab colour, texture energy, place in the silhouette, part
    /// geometry (with `labels`), VGG16 features (with `vgg`).
    #[default]
    Builtin,
    /// A DINO / DINOv2 ONNX export (`model`).
    Onnx,
}

/// Params of `dino_embed`.
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone)]
#[serde(deny_unknown_fields)]
pub struct DinoEmbedParams {
    /// Which descriptors: `builtin` (default, no weights) or `onnx` (DINO).
    #[serde(default)]
    pub backend: EmbedBackend,
    /// Name of the feature map made for a linked `image` (views name their own maps).
    #[serde(default = "default_name")]
    pub name: String,
    /// builtin: grid cell size in pixels (the map is about width/stride x height/stride).
    #[schemars(range(min = 1, max = 64))]
    #[serde(default = "default_stride")]
    pub stride: u32,
    /// builtin: VGG16 weights (`vgg16_hed.safetensors` or a user's copy in that layout);
    /// adds 16 deep-feature channels from relu3_3 and relu4_3.
    #[serde(default)]
    pub vgg: Option<InputPath>,
    /// onnx: the DINO export (.onnx).
    #[serde(default)]
    pub model: Option<InputPath>,
    /// onnx: longest image side fed to the network (rounded down to the patch multiple).
    #[schemars(range(min = 14, max = 4096))]
    #[serde(default = "default_resolution")]
    pub resolution: u32,
}

fn default_name() -> String {
    "style".into()
}
fn default_stride() -> u32 {
    4
}
fn default_resolution() -> u32 {
    448
}

pub struct DinoEmbed;

/// The label map for image `name`, when labels are linked. Views' maps are matched by
/// name; a single linked `image` takes a single map whatever its name (the style image's
/// map is named by its segment node's `name` param, which need not agree with this one's).
fn labels_for<'a>(labels: Option<&'a Vec<LabelMap>>, name: &str, single_image: bool) -> Result<Option<&'a LabelMap>> {
    let Some(maps) = labels else { return Ok(None) };
    if single_image && maps.len() == 1 {
        return Ok(Some(&maps[0]));
    }
    maps.iter().find(|m| m.name == name).map(Some).with_context(|| {
        let names: Vec<&str> = maps.iter().map(|m| m.name.as_str()).collect();
        format!("dino_embed: no label map named '{name}' among the linked labels ({})", names.join(", "))
    })
}

impl Node for DinoEmbed {
    type Params = DinoEmbedParams;
    const NAME: &'static str = "dino_embed";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Dense descriptors of each view (or of one image) for part matching. Backend \
`builtin` (default, no download): Lab colour, texture energy, the pixel's place in the object's silhouette, and \
with `labels` each part's place, size and elongation in the silhouette, plus VGG16 relu3_3/relu4_3 features when \
`vgg` is given; a grid of `stride`-pixel cells. Backend `onnx`: a DINO / DINOv2 export (`model`), patch grid.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Describe the parts of a small photo with the built-in descriptors.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::optional(
                "views",
                ArtifactType::ViewSet,
                "views with images; one feature map per view, named like it",
            ),
            Port::optional("image", ArtifactType::Image, "a single image (the style image); its map is named `name`"),
            Port::optional(
                "labels",
                ArtifactType::Labels,
                "builtin: part maps (matched by name) for the part channels",
            ),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("features", ArtifactType::Features, "one feature map per view, or one for the image")]
    }
    fn check(p: &DinoEmbedParams) -> Result<(), (String, String)> {
        if p.name.is_empty() {
            return Err(("name".into(), "name must not be empty".into()));
        }
        if p.backend == EmbedBackend::Onnx && p.model.is_none() {
            return Err(("model".into(), "backend onnx needs a DINO `model` file (.onnx); missing: model".into()));
        }
        Ok(())
    }
    fn run(p: &DinoEmbedParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let images = named_images(Self::NAME, inputs, &p.name)?;
        let labels = inputs.opt::<Vec<LabelMap>>("labels")?;
        ctx.progress.set_steps(images.len() as u64);
        let mut maps: Vec<FeatureMap> = Vec::with_capacity(images.len());
        match p.backend {
            EmbedBackend::Builtin => {
                let vgg = p.vgg.as_ref().map(|v| Vgg16::load(&v.0)).transpose()?;
                let opts = EmbedOptions { stride: p.stride };
                for (k, (name, img)) in images.iter().enumerate() {
                    let l = labels_for(labels, name, inputs.raw("image").is_some())?;
                    maps.push(embed(img, name, l, vgg.as_ref(), &opts)?);
                    ctx.progress.step(k as u64 + 1, name);
                }
            }
            EmbedBackend::Onnx => {
                let path = p.model.as_ref().context("backend onnx needs a DINO `model` file")?;
                let mut model = DinoModel::load(&path.0)?;
                let opts = DinoOptions { resolution: p.resolution };
                for (k, (name, img)) in images.iter().enumerate() {
                    maps.push(model.embed(img, name, &opts)?);
                    ctx.progress.step(k as u64 + 1, name);
                }
            }
        }
        Ok(Outputs::new().with("features", maps))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"// Built-in descriptors of a photo, with part channels from the built-in segmenter.
(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "parts": (kind: "sam_segment", inputs: { "image": "photo.image" }, params: (parts: 4)),
    "embed": (kind: "dino_embed", inputs: { "image": "photo.image", "labels": "parts.labels" }),
    "show": (kind: "show_features", inputs: { "features": "embed.features" }, params: (channels: (0, 1, 2))),
    "save": (kind: "save_images", inputs: { "images": "show.images" }, params: (dir: "out/features")),
  },
)
"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::artifact::Image;
    use crate::node::NoProgress;
    use std::sync::Arc;

    fn params(json: serde_json::Value) -> Result<DinoEmbedParams, String> {
        let p: DinoEmbedParams = serde_json::from_value(json).map_err(|e| e.to_string())?;
        DinoEmbed::check(&p).map_err(|(f, m)| format!("{f}: {m}"))?;
        Ok(p)
    }

    fn run(p: &DinoEmbedParams, inputs: Inputs) -> Result<Vec<FeatureMap>> {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        match DinoEmbed::run(p, &inputs, &ctx)?.map.into_values().next().unwrap() {
            Artifact::Features(f) => Ok(f),
            _ => unreachable!(),
        }
    }

    #[test]
    fn image_gets_one_map_and_errors_are_clear() {
        let (img, truth) = crate::vision::segment_eval::synthetic_scene(40, 32, 2, false);
        let mut inputs = Inputs::default();
        inputs.insert("image", Arc::new(Artifact::Image(img.clone())));
        let p = params(serde_json::json!({})).unwrap();
        let maps = run(&p, inputs.clone()).unwrap();
        assert_eq!((maps[0].name.as_str(), maps[0].width, maps[0].height, maps[0].dim), ("style", 10, 8, 13));
        let mut wrong = truth.clone();
        wrong.name = "other".into();
        let mut with_two = inputs.clone();
        with_two.insert("labels", Arc::new(Artifact::Labels(vec![wrong.clone(), wrong])));
        let e = run(&p, with_two).unwrap_err().to_string();
        assert!(e.contains("no label map named 'style'"), "{e}");
        inputs.insert("views", Arc::new(Artifact::ViewSet(vec![])));
        assert!(run(&p, inputs).unwrap_err().to_string().contains("not both"));
        assert!(run(&p, Inputs::default()).unwrap_err().to_string().contains("neither is linked"));
        let e = params(serde_json::json!({"backend": "onnx"})).unwrap_err();
        assert!(e.contains("model"), "{e}");
        let mut one = Inputs::default();
        one.insert("image", Arc::new(Artifact::Image(Image::new(20, 20, 3))));
        let bad_vgg = params(serde_json::json!({"vgg": "/nonexistent/vgg16.safetensors"})).unwrap();
        assert!(run(&bad_vgg, one).unwrap_err().to_string().contains("/nonexistent/vgg16.safetensors"));
    }
}
