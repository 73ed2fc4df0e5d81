use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image};
use crate::imaging::io::write_image;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::OutputPath;

/// Params of `save_image`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveImageParams {
    /// File to write (.png or .jpg), relative to the graph file; folders are created.
    pub path: OutputPath,
    /// Write a 16-bit PNG instead of 8-bit.
    #[serde(default)]
    pub sixteen_bit: bool,
}

pub struct SaveImage;

impl Node for SaveImage {
    type Params = SaveImageParams;
    const NAME: &'static str = "save_image";
    const DOC: &'static str = "Write an Image to a PNG or JPEG file (atomically: temp file, then rename).";

    fn inputs() -> Vec<Port> {
        vec![Port::required("image", ArtifactType::Image, "image to write")]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn check(p: &SaveImageParams) -> Result<(), (String, String)> {
        let ext = p.path.0.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("png") => Ok(()),
            Some("jpg" | "jpeg") if !p.sixteen_bit => Ok(()),
            Some("jpg" | "jpeg") => Err(("sixteen_bit".into(), "16-bit output needs a .png path".into())),
            _ => Err(("path".into(), format!("{} must end in .png, .jpg or .jpeg", p.path.0.display()))),
        }
    }
    fn run(p: &SaveImageParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        write_image(inputs.get::<Image>("image")?, &p.path.0, p.sixteen_bit)?;
        Ok(Outputs::new())
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Write an image as a 16-bit PNG.",
            graph: r##"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "save": (kind: "save_image", inputs: { "image": "photo.image" }, params: (path: "out/photo16.png", sixteen_bit: true)),
  },
)"##,
        }]
    }
}
