use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image};
use crate::imaging::resample::resize;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum Filter {
    Nearest,
    Triangle,
    CatmullRom,
    Lanczos3,
}

/// Params of `resize`. Give width, height, or both; a missing side keeps the aspect ratio.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ResizeParams {
    /// Output width in pixels.
    #[schemars(range(min = 1, max = 16384))]
    #[serde(default)]
    pub width: Option<u32>,
    /// Output height in pixels.
    #[schemars(range(min = 1, max = 16384))]
    #[serde(default)]
    pub height: Option<u32>,
    /// Resampling filter.
    #[serde(default = "default_filter")]
    pub filter: Filter,
}

fn default_filter() -> Filter {
    Filter::Triangle
}

pub struct Resize;

fn target_size(p: &ResizeParams, img: &Image) -> (u32, u32) {
    let aspect = img.width as f64 / img.height as f64;
    match (p.width, p.height) {
        (Some(w), Some(h)) => (w, h),
        (Some(w), None) => (w, ((w as f64 / aspect).round() as u32).max(1)),
        (None, Some(h)) => (((h as f64 * aspect).round() as u32).max(1), h),
        (None, None) => (img.width, img.height),
    }
}

impl Node for Resize {
    type Params = ResizeParams;
    const NAME: &'static str = "resize";
    const DOC: &'static str = "Resample an image to a new size; a missing side keeps the aspect ratio.";

    fn inputs() -> Vec<Port> {
        vec![Port::required("image", ArtifactType::Image, "image to resize")]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("image", ArtifactType::Image, "resized image")]
    }
    // Ranges come from the schema attributes (checked by the engine); this is the cross-field rule.
    fn check(p: &ResizeParams) -> Result<(), (String, String)> {
        if p.width.is_none() && p.height.is_none() {
            return Err(("width".into(), "give width, height, or both".into()));
        }
        Ok(())
    }
    fn run(p: &ResizeParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let img = inputs.get::<Image>("image")?;
        let (w, h) = target_size(p, img);
        let filter = match p.filter {
            Filter::Nearest => image::imageops::FilterType::Nearest,
            Filter::Triangle => image::imageops::FilterType::Triangle,
            Filter::CatmullRom => image::imageops::FilterType::CatmullRom,
            Filter::Lanczos3 => image::imageops::FilterType::Lanczos3,
        };
        Ok(Outputs::new().with("image", resize(img, w, h, filter)?))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Shrink a photo to 64 pixels wide, keeping its aspect ratio.",
            graph: r##"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "small": (kind: "resize", inputs: { "image": "photo.image" }, params: (width: 64, filter: "lanczos3")),
    "save": (kind: "save_image", inputs: { "image": "small.image" }, params: (path: "out/small.png")),
  },
)"##,
        }]
    }
}
