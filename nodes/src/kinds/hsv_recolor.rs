use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image};
use crate::imaging::color::Color;
use crate::imaging::hsv::{hsv_to_rgb, mean_hue_saturation, rgb_to_hsv};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `hsv_recolor`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HsvRecolorParams {
    /// Target colour; its hue and saturation are copied. Needed unless a `source` image is linked.
    #[serde(default)]
    pub color: Option<Color>,
    /// Added to value (brightness) in the edited region, -1..1.
    #[schemars(range(min = -1.0, max = 1.0))]
    #[serde(default)]
    pub value_shift: f32,
    /// Blend between the original (0) and the recoloured image (1).
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "one")]
    pub strength: f32,
}

fn one() -> f32 {
    1.0
}

pub struct HsvRecolor;

fn channel_weight(mask: Option<&Image>, i: usize) -> f32 {
    mask.map_or(1.0, |m| m.data[i * m.channels as usize].clamp(0.0, 1.0))
}

fn rgb_at(img: &Image, i: usize) -> [f32; 3] {
    let c = img.channels as usize;
    let p = &img.data[i * c..i * c + c];
    if c >= 3 { [p[0], p[1], p[2]] } else { [p[0], p[0], p[0]] }
}

impl Node for HsvRecolor {
    type Params = HsvRecolorParams;
    const NAME: &'static str = "hsv_recolor";
    const DOC: &'static str = "Set hue and saturation of an image (or of the region an optional mask selects) \
to a target colour, keeping value, so shading and texture survive. The target is the `color` param, or \
the circular-mean hue and mean saturation of a `source` image (within `source_mask`).";

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("image", ArtifactType::Image, "image to recolour (RGB or RGBA)"),
            Port::optional("mask", ArtifactType::Image, "region weight 0..1 (first channel), same size"),
            Port::optional("source", ArtifactType::Image, "take the colour from this image instead of `color`"),
            Port::optional("source_mask", ArtifactType::Image, "region of `source` to average"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("image", ArtifactType::Image, "recoloured image")]
    }
    fn run(p: &HsvRecolorParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let img = inputs.get::<Image>("image")?;
        ensure!(img.channels >= 3, "hsv_recolor needs an RGB or RGBA image, got {} channels", img.channels);
        let mask = inputs.opt::<Image>("mask")?;
        if let Some(m) = mask {
            ensure!(
                (m.width, m.height) == (img.width, img.height),
                "mask is {}x{} but the image is {}x{}",
                m.width,
                m.height,
                img.width,
                img.height
            );
        }
        let (hue, sat) = match (inputs.opt::<Image>("source")?, p.color) {
            (Some(src), _) => {
                let smask = inputs.opt::<Image>("source_mask")?;
                if let Some(m) = smask {
                    ensure!((m.width, m.height) == (src.width, src.height), "source_mask size differs from source");
                }
                mean_hue_saturation((0..src.pixel_count()).map(|i| (rgb_at(src, i), channel_weight(smask, i))))
                    .context("source region is empty (source_mask is all zero)")?
            }
            (None, Some(c)) => {
                let [h, s, _] = rgb_to_hsv(c.0);
                (h, s)
            }
            (None, None) => bail!("give a `color` param or link a `source` image"),
        };
        let mut out = img.clone();
        let c = img.channels as usize;
        out.data.par_chunks_mut(c * img.width as usize).enumerate().for_each(|(y, row)| {
            for (x, px) in row.chunks_exact_mut(c).enumerate() {
                let i = y * img.width as usize + x;
                let w = channel_weight(mask, i) * p.strength;
                if w <= 0.0 {
                    continue;
                }
                let [_, _, v] = rgb_to_hsv([px[0], px[1], px[2]]);
                let new = hsv_to_rgb([hue, sat, (v + p.value_shift).clamp(0.0, 1.0)]);
                for k in 0..3 {
                    px[k] += w * (new[k] - px[k]);
                }
            }
        });
        Ok(Outputs::new().with("image", out))
    }
    fn examples() -> Vec<Example> {
        vec![
            Example {
                description: "Recolour a photo to a fixed blue, keeping its shading.",
                graph: r##"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "tinted": (kind: "hsv_recolor", inputs: { "image": "photo.image" }, params: (color: "#3060ff", strength: 0.8)),
    "save": (kind: "save_image", inputs: { "image": "tinted.image" }, params: (path: "out/tinted.png")),
  },
)"##,
            },
            Example {
                description: "Take the colour from a second image instead of a param.",
                graph: r##"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "style": (kind: "load_image", params: (path: "data/palette.png")),
    "styled": (kind: "hsv_recolor", inputs: { "image": "photo.image", "source": "style.image" }),
    "save": (kind: "save_image", inputs: { "image": "styled.image" }, params: (path: "out/styled.png")),
  },
)"##,
            },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::NoProgress;

    fn run(p: HsvRecolorParams, inputs: Inputs) -> Image {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path() };
        let out = HsvRecolor::run(&p, &inputs, &ctx).unwrap();
        match out.map.into_values().next().unwrap() {
            crate::Artifact::Image(i) => i,
            _ => unreachable!(),
        }
    }

    #[test]
    fn recolours_masked_region_only_and_keeps_value() {
        let mut img = Image::new(2, 1, 3);
        img.data = vec![0.8, 0.8, 0.8, 0.2, 0.4, 0.6];
        let mut mask = Image::new(2, 1, 1);
        mask.data = vec![1.0, 0.0];
        let mut inputs = Inputs::default();
        inputs.insert("image", std::sync::Arc::new(crate::Artifact::Image(img.clone())));
        inputs.insert("mask", std::sync::Arc::new(crate::Artifact::Image(mask)));
        let p = HsvRecolorParams { color: Some(Color([1.0, 0.0, 0.0])), value_shift: 0.0, strength: 1.0 };
        let out = run(p, inputs);
        // Grey pixel becomes pure red at the same value; unmasked pixel untouched.
        assert!((out.data[0] - 0.8).abs() < 1e-6 && out.data[1].abs() < 1e-6 && out.data[2].abs() < 1e-6);
        assert_eq!(&out.data[3..], &img.data[3..]);
    }
}
