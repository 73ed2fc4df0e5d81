use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image};
use crate::edit::demo_scene::{DemoOptions, build};
use crate::edit::part_render::render_parts;
use crate::imaging::procedural::bricks;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `demo_scene`.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug)]
#[serde(deny_unknown_fields)]
pub struct DemoSceneParams {
    /// Number of dataset cameras (a spiral band of elevations 18 to 55 degrees around the table).
    #[schemars(range(min = 1, max = 1000))]
    #[serde(default = "thirty_two")]
    pub views: usize,
    /// Width of the dataset images.
    #[schemars(range(min = 8, max = 4096))]
    #[serde(default = "one_sixty")]
    pub width: u32,
    /// Height of the dataset images.
    #[schemars(range(min = 8, max = 4096))]
    #[serde(default = "one_twenty")]
    pub height: u32,
    /// Width of the style image.
    #[schemars(range(min = 8, max = 4096))]
    #[serde(default = "one_ninety_two")]
    pub style_width: u32,
    /// Height of the style image.
    #[schemars(range(min = 8, max = 4096))]
    #[serde(default = "one_forty_four")]
    pub style_height: u32,
    /// Seed of the Gaussians' jitter and the painting's noise.
    #[serde(default)]
    pub seed: u64,
    /// Side of the built-in texture image (`texture`: procedural bricks).
    #[schemars(range(min = 16, max = 1024))]
    #[serde(default = "ninety_six")]
    pub texture_size: u32,
    /// The part whose mask in the first view is the `mask` output (0 floor, 1 table, 2 box, 3 ball).
    #[schemars(range(min = 0, max = 3))]
    #[serde(default = "table")]
    pub mask_part: u32,
}

fn ninety_six() -> u32 {
    96
}
fn table() -> u32 {
    crate::edit::demo_scene::TABLE
}

fn thirty_two() -> usize {
    32
}
fn one_sixty() -> u32 {
    160
}
fn one_twenty() -> u32 {
    120
}
fn one_ninety_two() -> u32 {
    192
}
fn one_forty_four() -> u32 {
    144
}

pub struct DemoScene;

impl Node for DemoScene {
    type Params = DemoSceneParams;
    const NAME: &'static str = "demo_scene";
    const VERSION: u32 = 1;
    const DOC: &'static str = "A built-in procedural scene for trying the edit with no downloads: a floor, a table, \
a box and a ball (part ids 0 to 3), each a few hundred to a few thousand textured, shaded Gaussians in near-grey \
colours, with a ring of dataset cameras (RGBA renders as images), the ground-truth part of every Gaussian, a style \
image painting a different table scene with the same parts in clearly different hues (green floor, red table, blue \
box, yellow ball; RGBA, transparent around it), and that image's true parts. For texture edits also a built-in \
procedural texture (`texture`: bricks) and `mask`: where part `mask_part` shows in the first view (view_000), as a \
mask drawn on it would be. Deterministic.";

    fn examples() -> Vec<Example> {
        vec![Example { description: "Generate the built-in demo scene and save its renders.", graph: EXAMPLE_GRAPH }]
    }

    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("splat", ArtifactType::Splat, "the scene's Gaussians"),
            Port::output("views", ArtifactType::ViewSet, "dataset cameras with RGBA renders"),
            Port::output("truth", ArtifactType::GaussianLabels, "each Gaussian's part (floor, table, box, ball)"),
            Port::output("style", ArtifactType::Image, "the example image whose parts lend their colours"),
            Port::output("style_truth", ArtifactType::Labels, "the style image's true parts, one map named \"style\""),
            Port::output("texture", ArtifactType::Image, "a procedural brick texture (RGB, texture_size square)"),
            Port::output("mask", ArtifactType::Image, "part `mask_part` in view_000 (one channel, 0 or 1)"),
        ]
    }
    fn run(p: &DemoSceneParams, _: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let s = build(&DemoOptions {
            views: p.views,
            width: p.width,
            height: p.height,
            style_width: p.style_width,
            style_height: p.style_height,
            seed: p.seed,
        })?;
        ctx.progress.log(&format!("{} Gaussians, {} views", s.splat.len(), s.views.len()));
        let first = &s.views[0].camera;
        let owner = render_parts(&s.splat, &s.truth.labels, s.truth.count, first).dominant(0.5);
        let mask = Image {
            width: first.width,
            height: first.height,
            channels: 1,
            data: owner.iter().map(|&o| if o == p.mask_part { 1.0 } else { 0.0 }).collect(),
        };
        let texture = bricks(p.texture_size, p.texture_size, p.texture_size / 4, p.texture_size / 8, p.seed ^ 7);
        Ok(Outputs::new()
            .with("splat", s.splat)
            .with("views", s.views)
            .with("truth", s.truth)
            .with("style", s.style)
            .with("style_truth", vec![s.style_truth])
            .with("texture", texture)
            .with("mask", mask))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"(
  nodes: {
    "scene":  (kind: "demo_scene", params: (views: 8, width: 64, height: 48)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "save":   (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/demo_scene")),
    "style":  (kind: "save_image", inputs: { "image": "scene.style" }, params: (path: "out/demo_style.png")),
  },
)"#;
