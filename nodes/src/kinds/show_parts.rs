use anyhow::{Context, Result, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, NO_LABEL, NamedImage, View};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `show_parts`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ShowPartsParams {
    /// Weight of the part colours over the view's image (with `views` linked); 1 hides the image.
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "half")]
    pub opacity: f32,
}

fn half() -> f32 {
    0.5
}

pub struct ShowParts;

/// A colour per part id, far apart for neighbouring ids (golden-angle hues).
pub fn part_colour(label: u32) -> [f32; 3] {
    if label == NO_LABEL {
        return [0.0; 3];
    }
    // Golden-angle steps in turns (imaging::hsv takes hue in 0..1).
    let hue = (label as f32 * 0.381_966).fract();
    let value = if label.is_multiple_of(2) { 0.95 } else { 0.7 };
    crate::imaging::hsv::hsv_to_rgb([hue, 0.75, value])
}

fn show(map: &LabelMap, under: Option<&Image>, opacity: f32) -> Image {
    let mut out = Image::new(map.width, map.height, 3);
    for (i, (&l, px)) in map.data.iter().zip(out.data.chunks_exact_mut(3)).enumerate() {
        let c = part_colour(l);
        let base = under.map(|img| {
            let p = img.pixel((i % map.width as usize) as u32, (i / map.width as usize) as u32);
            if p.len() >= 3 { [p[0], p[1], p[2]] } else { [p[0]; 3] }
        });
        for k in 0..3 {
            px[k] = match base {
                Some(b) if l == NO_LABEL => b[k],
                Some(b) => b[k] + opacity * (c[k] - b[k]),
                None => c[k],
            };
        }
    }
    out
}

impl Node for ShowParts {
    type Params = ShowPartsParams;
    const NAME: &'static str = "show_parts";
    const DOC: &'static str = "Draw part label maps as images, one colour per part (\"no part\" black, or the \
view's own pixels when `views` are linked), to look at what a segmentation or a lifting found.";

    fn examples() -> Vec<Example> {
        vec![Example { description: "Segment a photo and draw its parts.", graph: EXAMPLE_GRAPH }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("labels", ArtifactType::Labels, "part maps to draw"),
            Port::optional("views", ArtifactType::ViewSet, "views of the same names to draw the parts over"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("images", ArtifactType::ImageSet, "one RGB image per map, named like it")]
    }
    fn run(p: &ShowPartsParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let maps = inputs.get::<Vec<LabelMap>>("labels")?;
        let views = inputs.opt::<Vec<View>>("views")?;
        let mut images = Vec::with_capacity(maps.len());
        for m in maps {
            let under = match views {
                None => None,
                Some(vs) => {
                    let v = vs
                        .iter()
                        .find(|v| v.name == m.name)
                        .with_context(|| format!("no view is named '{}' (the label map's name)", m.name))?;
                    let img = v.image.as_ref().with_context(|| format!("view '{}' has no image", v.name))?;
                    ensure!(
                        (img.width, img.height) == (m.width, m.height),
                        "view '{}' is {}x{} but its label map is {}x{}",
                        v.name,
                        img.width,
                        img.height,
                        m.width,
                        m.height
                    );
                    Some(img)
                }
            };
            images.push(NamedImage { name: m.name.clone(), image: show(m, under, p.opacity) });
        }
        Ok(Outputs::new().with("images", images))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"(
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

    #[test]
    fn parts_get_distinct_colours_and_no_part_shows_the_image() {
        let cs: Vec<[f32; 3]> = (0..8).map(part_colour).collect();
        for i in 0..8 {
            for j in i + 1..8 {
                let d: f32 = (0..3).map(|k| (cs[i][k] - cs[j][k]).abs()).sum();
                assert!(d > 0.1, "parts {i} and {j} look alike: {:?} {:?}", cs[i], cs[j]);
            }
        }
        let mut m = LabelMap::new("v", 2, 1, 1);
        m.data[0] = 0;
        let mut img = Image::new(2, 1, 3);
        img.data = vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        let out = show(&m, Some(&img), 1.0);
        assert_eq!(&out.data[..3], &part_colour(0));
        assert_eq!(&out.data[3..], &img.data[3..]);
    }
}
