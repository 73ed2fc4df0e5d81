use anyhow::{Result, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, FeatureMap, Image, NamedImage};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `show_features`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ShowFeaturesParams {
    /// The three descriptor channels drawn as red, green and blue.
    #[serde(default = "first_three")]
    pub channels: [u32; 3],
}

fn first_three() -> [u32; 3] {
    [0, 1, 2]
}

pub struct ShowFeatures;

/// Channel `c` of every map stretched to 0..1 over all maps together, so maps stay comparable.
fn stretch(maps: &[FeatureMap], c: u32) -> (f32, f32) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for m in maps {
        for v in m.data.iter().skip(c as usize).step_by(m.dim as usize) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if hi > lo { (lo, 1.0 / (hi - lo)) } else { (lo, 0.0) }
}

impl Node for ShowFeatures {
    type Params = ShowFeaturesParams;
    const NAME: &'static str = "show_features";
    const DOC: &'static str = "Draw three channels of dense descriptors as an RGB image per map, each channel \
stretched to 0..1 over all the maps, to look at what an embedding sees.";

    fn examples() -> Vec<Example> {
        vec![Example { description: "Draw a photo's colour descriptor channels.", graph: EXAMPLE_GRAPH }]
    }

    fn inputs() -> Vec<Port> {
        vec![Port::required("features", ArtifactType::Features, "descriptor grids to draw")]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("images", ArtifactType::ImageSet, "one RGB image per map at the grid's size")]
    }
    fn run(p: &ShowFeaturesParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let maps = inputs.get::<Vec<FeatureMap>>("features")?;
        for m in maps {
            for &c in &p.channels {
                ensure!(c < m.dim, "channel {c} is not in feature map '{}' ({} channels)", m.name, m.dim);
            }
        }
        let ranges = p.channels.map(|c| stretch(maps, c));
        let images = maps
            .iter()
            .map(|m| {
                let mut img = Image::new(m.width, m.height, 3);
                for (px, f) in img.data.chunks_exact_mut(3).zip(m.data.chunks_exact(m.dim as usize)) {
                    for k in 0..3 {
                        let (lo, inv) = ranges[k];
                        px[k] = (f[p.channels[k] as usize] - lo) * inv;
                    }
                }
                NamedImage { name: m.name.clone(), image: img }
            })
            .collect::<Vec<_>>();
        Ok(Outputs::new().with("images", images))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "data/photo.png")),
    "embed": (kind: "dino_embed", inputs: { "image": "photo.image" }),
    "show": (kind: "show_features", inputs: { "features": "embed.features" }),
    "save": (kind: "save_images", inputs: { "images": "show.images" }, params: (dir: "out/features")),
  },
)
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_stretch_over_all_maps() {
        let a = FeatureMap { name: "a".into(), width: 2, height: 1, dim: 1, data: vec![1.0, 3.0] };
        let b = FeatureMap { name: "b".into(), width: 1, height: 1, dim: 1, data: vec![5.0] };
        let (lo, inv) = stretch(&[a, b], 0);
        assert_eq!((lo, inv), (1.0, 0.25));
    }
}
