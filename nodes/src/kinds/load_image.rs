use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::imaging::io::read_image;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;

/// Params of `load_image`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LoadImageParams {
    /// Image file to read (PNG 8 or 16 bit, or JPEG), relative to the graph file.
    pub path: InputPath,
}

pub struct LoadImage;

impl Node for LoadImage {
    type Params = LoadImageParams;
    const NAME: &'static str = "load_image";
    const DOC: &'static str = "Read an image file (PNG 8/16-bit or JPEG) into an Image.";

    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("image", ArtifactType::Image, "the decoded image, 0..1 per channel")]
    }
    fn run(p: &LoadImageParams, _: &Inputs, _: &RunContext) -> Result<Outputs> {
        Ok(Outputs::new().with("image", read_image(&p.path.0)?))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Read a PNG and write it back out.",
            graph: r##"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "save": (kind: "save_image", inputs: { "image": "photo.image" }, params: (path: "out/photo.png")),
  },
)"##,
        }]
    }
}
