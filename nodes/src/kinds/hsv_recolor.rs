use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, View};
use crate::edit::matching::{Assignment, Entry};
use crate::edit::recolor::{PartColor, RecolorOptions, recolor};
use crate::edit::view_inputs::join_edit_mask;
use crate::imaging::color::Color;
use crate::imaging::hsv::{hsv_to_rgb, mean_hue_saturation, rgb_to_hsv};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

/// Params of `hsv_recolor`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HsvRecolorParams {
    /// Target colour; its hue and saturation are copied. Image mode: needed unless a `source`
    /// image is linked. Views mode: every labelled part gets it when no `assignment` is linked.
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
    /// Views mode: radius in pixels of the tent filter that feathers part edges (0 = hard).
    #[schemars(range(min = 0, max = 64))]
    #[serde(default = "two")]
    pub feather: u32,
}

fn two() -> u32 {
    2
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
    const DOC: &'static str = "Set hue and saturation to a target colour, keeping value, so shading and texture \
survive. Image mode (link `image`): the whole image or the region `mask` selects takes the `color` param, or \
the circular-mean hue and mean saturation of a `source` image (within `source_mask`); output `image`, and \
`views` is empty. Views mode (link `views` and `parts`): each view's parts (the part map named like the view) \
take their colour from the `assignment` (the view's own entry first, then the scene's), or all of them the \
`color` param; entries carrying a `texture` (texture_reformer's) are skipped, so only colour entries apply; part \
edges are feathered. Output `views` (image recoloured, mask = edit weight 0..1, joined with the view's own mask \
where it has one, such as texture_reformer's), and \
`image` is the first recoloured view.";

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

    fn inputs() -> Vec<Port> {
        vec![
            Port::optional("image", ArtifactType::Image, "image mode: image to recolour (RGB or RGBA)"),
            Port::optional("mask", ArtifactType::Image, "region weight 0..1 (first channel), same size"),
            Port::optional("source", ArtifactType::Image, "take the colour from this image instead of `color`"),
            Port::optional("source_mask", ArtifactType::Image, "region of `source` to average"),
            Port::optional("views", ArtifactType::ViewSet, "views mode: views to recolour (RGB or RGBA images)"),
            Port::optional("parts", ArtifactType::Labels, "views mode: part map per view, named like it"),
            Port::optional("assignment", ArtifactType::Json, "views mode: colour per part (mask_matcher)"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("image", ArtifactType::Image, "recoloured image (views mode: the first view's)"),
            Port::output("views", ArtifactType::ViewSet, "views mode: recoloured views, mask = edit weight"),
            Port::output(
                "assignment",
                ArtifactType::Json,
                "views mode: the colours applied per part (the input assignment, or one entry per part for `color`)",
            ),
        ]
    }
    fn run(p: &HsvRecolorParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let views_mode = inputs.raw("views").is_some() || inputs.raw("parts").is_some();
        match (inputs.raw("image").is_some(), views_mode) {
            (true, false) => Ok(Outputs::new()
                .with("image", recolor_image(p, inputs)?)
                .with("views", Vec::<View>::new())
                .with("assignment", Assignment::default().to_json())),
            (false, true) => recolor_views(p, inputs, ctx),
            (true, true) => bail!("link either `image` (image mode) or `views` and `parts` (views mode), not both"),
            (false, false) => {
                bail!("nothing to recolour: link `image` (image mode) or `views` and `parts` (views mode)")
            }
        }
    }
}

fn recolor_views(p: &HsvRecolorParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
    let views = inputs.opt::<Vec<View>>("views")?.context("views mode needs the `views` input linked")?;
    let parts = inputs.opt::<Vec<LabelMap>>("parts")?.context("views mode needs the `parts` input linked")?;
    for port in ["mask", "source", "source_mask"] {
        ensure!(inputs.raw(port).is_none(), "input `{port}` belongs to image mode; views mode takes `assignment`");
    }
    let assignment = match inputs.opt::<serde_json::Value>("assignment")? {
        Some(a) => Some(Assignment::from_json(a, "input 'assignment'")?),
        None => None,
    };
    let fixed = match (&assignment, p.color) {
        (Some(_), _) => None,
        (None, Some(c)) => {
            let [h, s, _] = rgb_to_hsv(c.0);
            Some(PartColor { hue: h, saturation: s })
        }
        (None, None) => bail!("views mode needs an `assignment` input or a `color` param"),
    };
    let opts = RecolorOptions { value_shift: p.value_shift, strength: p.strength, feather: p.feather };
    let mut edited_parts = 0usize;
    let out: Vec<View> = views
        .iter()
        .map(|v| {
            let img = v.image.as_ref().with_context(|| format!("view '{}' has no image to recolour", v.name))?;
            let map = parts.iter().find(|m| m.name == v.name).with_context(|| {
                let few: Vec<&str> = parts.iter().take(5).map(|m| m.name.as_str()).collect();
                format!("no part map named '{}' in `parts` (it has {})", v.name, few.join(", "))
            })?;
            let color_of = |l: u32| match &assignment {
                // A textured part (texture_reformer's entry) is not recoloured.
                Some(a) => a.lookup(&v.name, l).filter(|e| e.texture.is_none()).map(|e| PartColor {
                    hue: (e.hue / 360.0).rem_euclid(1.0) as f32,
                    saturation: e.saturation.clamp(0.0, 1.0) as f32,
                }),
                None => fixed,
            };
            edited_parts += (0..map.count).filter(|&l| color_of(l).is_some()).count();
            let (image, mut mask) = recolor(img, map, color_of, &opts).with_context(|| format!("view '{}'", v.name))?;
            // An earlier edit's weights (texture_reformer's) stay: the mask is the union.
            join_edit_mask(v, &mut mask)?;
            Ok(View { name: v.name.clone(), camera: v.camera.clone(), image: Some(image), mask: Some(mask) })
        })
        .collect::<Result<_>>()?;
    if edited_parts == 0 {
        ctx.progress.log("warning: no part of any view has a colour in the assignment; nothing was recoloured");
    }
    let first = out.first().and_then(|v| v.image.clone()).unwrap_or_else(|| Image::new(0, 0, 3));
    // What was applied, as an assignment, so metrics can score a `color` edit like a matched one.
    let applied = match (assignment, fixed) {
        (Some(a), _) => a,
        (None, Some(c)) => Assignment {
            style: "color".into(),
            entries: (0..parts.iter().map(|m| m.count).max().unwrap_or(0))
                .map(|part| Entry {
                    view: None,
                    part,
                    style_part: 0,
                    cost: 0.0,
                    hue: c.hue as f64 * 360.0,
                    saturation: c.saturation as f64,
                    source: None,
                    texture: None,
                })
                .collect(),
            warnings: Vec::new(),
        },
        (None, None) => unreachable!("checked above: an assignment or a colour"),
    };
    Ok(Outputs::new().with("image", first).with("views", out).with("assignment", applied.to_json()))
}

fn recolor_image(p: &HsvRecolorParams, inputs: &Inputs) -> Result<Image> {
    ensure!(inputs.raw("assignment").is_none(), "input `assignment` belongs to views mode");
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
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::NoProgress;

    fn run(p: HsvRecolorParams, inputs: Inputs) -> Image {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = HsvRecolor::run(&p, &inputs, &ctx).unwrap();
        match out.map.into_iter().find(|(k, _)| k == "image").unwrap().1 {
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
        let p = HsvRecolorParams { color: Some(Color([1.0, 0.0, 0.0])), value_shift: 0.0, strength: 1.0, feather: 2 };
        let out = run(p, inputs);
        // Grey pixel becomes pure red at the same value; unmasked pixel untouched.
        assert!((out.data[0] - 0.8).abs() < 1e-6 && out.data[1].abs() < 1e-6 && out.data[2].abs() < 1e-6);
        assert_eq!(&out.data[3..], &img.data[3..]);
    }

    #[test]
    fn textured_entries_are_skipped_and_an_incoming_mask_is_kept() {
        use crate::artifact::LabelMap;
        let (w, h) = (12u32, 6u32);
        let mut img = Image::new(w, h, 3);
        img.data.fill(0.5);
        let labels: Vec<u32> = (0..w * h).map(|i| if i % w < w / 2 { 0 } else { 1 }).collect();
        let mut prev = Image::new(w, h, 1);
        prev.data = labels.iter().map(|&l| l as f32).collect();
        let camera = crate::train::trainer::tests::camera_looking_at_origin(0.0, w);
        let camera = crate::camera::Camera { height: h, ..camera };
        let view = View { name: "v".into(), camera, image: Some(img.clone()), mask: Some(prev) };
        let map = LabelMap { name: "v".into(), width: w, height: h, count: 2, data: labels.clone() };
        let a = serde_json::json!({"style": "s", "warnings": [], "entries": [
            {"view": null, "part": 0, "style_part": 0, "cost": 0.0, "hue": 220.0, "saturation": 0.8},
            {"view": null, "part": 1, "style_part": 1, "cost": 0.0, "hue": 20.0, "saturation": 0.8, "texture": "t"}]});
        let mut inputs = Inputs::default();
        inputs.insert("views", std::sync::Arc::new(crate::Artifact::ViewSet(vec![view])));
        inputs.insert("parts", std::sync::Arc::new(crate::Artifact::Labels(vec![map])));
        inputs.insert("assignment", std::sync::Arc::new(crate::Artifact::Json(a)));
        let p = HsvRecolorParams { color: None, value_shift: 0.0, strength: 1.0, feather: 0 };
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = HsvRecolor::run(&p, &inputs, &ctx).unwrap();
        let crate::Artifact::ViewSet(views) = &out.map["views"] else { panic!() };
        let (got, mask) = (views[0].image.as_ref().unwrap(), views[0].mask.as_ref().unwrap());
        for (i, &l) in labels.iter().enumerate() {
            let px = &got.data[i * 3..i * 3 + 3];
            if l == 0 {
                assert!(px[2] > px[0] + 0.2, "part 0 recoloured blue at {i}: {px:?}");
            } else {
                assert_eq!(px, &img.data[i * 3..i * 3 + 3], "textured part 1 untouched at {i}");
            }
            assert_eq!(mask.data[i], 1.0, "both parts edited at {i}");
        }
    }

    #[test]
    fn views_mode_recolours_each_part_from_the_assignment() {
        use crate::kinds::mask_matcher::tests::{matched, params};
        let m = matched(&params(serde_json::json!({}))).unwrap();
        let mut inputs = Inputs::default();
        inputs.insert("views", std::sync::Arc::new(crate::Artifact::ViewSet(m.views.clone())));
        for port in ["parts", "assignment"] {
            inputs.insert(port, std::sync::Arc::new(m.out.map[port].clone()));
        }
        let p = HsvRecolorParams { color: None, value_shift: 0.0, strength: 1.0, feather: 1 };
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = HsvRecolor::run(&p, &inputs, &ctx).unwrap();
        let crate::Artifact::ViewSet(views) = &out.map["views"] else { panic!() };
        let crate::Artifact::Labels(parts) = &m.out.map["parts"] else { panic!() };
        let crate::Artifact::Json(a) = &m.out.map["assignment"] else { panic!() };
        let a = Assignment::from_json(a, "a").unwrap();
        let mut checked = 0;
        for (v, map) in views.iter().zip(parts) {
            let img = v.image.as_ref().unwrap();
            let mask = v.mask.as_ref().unwrap();
            let (w, h) = (map.width as i64, map.height as i64);
            for (i, &l) in map.data.iter().enumerate() {
                // Two pixels (the feather's reach) inside a part, fully covered: the entry's hue exactly.
                let (x, y) = (i as i64 % w, i as i64 / w);
                let inside = (-2..=2).all(|dy: i64| {
                    (-2..=2).all(|dx: i64| {
                        let (u, v) = (x + dx, y + dy);
                        u >= 0 && v >= 0 && u < w && v < h && map.data[(v * w + u) as usize] == l
                    })
                });
                if l == crate::artifact::NO_LABEL || !inside || mask.data[i] < 0.999 || img.data[i * 4 + 3] < 0.999 {
                    continue;
                }
                let e = a.lookup(&v.name, l).unwrap();
                let [h, s, _] = rgb_to_hsv([img.data[i * 4], img.data[i * 4 + 1], img.data[i * 4 + 2]]);
                let d =
                    ((h as f64 * 360.0 - e.hue).rem_euclid(360.0)).min((e.hue - h as f64 * 360.0).rem_euclid(360.0));
                assert!(d < 0.5 && (s as f64 - e.saturation).abs() < 1e-3, "{} px {i}: {h} {s} vs {e:?}", v.name);
                checked += 1;
            }
        }
        assert!(checked > 500, "{checked}");
        // Image and views at once: an error.
        inputs.insert("image", std::sync::Arc::new(crate::Artifact::Image(Image::new(2, 2, 3))));
        let err = HsvRecolor::run(&p, &inputs, &ctx).unwrap_err().to_string();
        assert!(err.contains("not both"), "{err}");
        // Views mode without assignment or colour.
        let mut bare = Inputs::default();
        bare.insert("views", std::sync::Arc::new(crate::Artifact::ViewSet(m.views.clone())));
        bare.insert("parts", std::sync::Arc::new(m.out.map["parts"].clone()));
        let err = HsvRecolor::run(&p, &bare, &ctx).unwrap_err().to_string();
        assert!(err.contains("`color`"), "{err}");
        // With a colour every labelled part takes it.
        let p = HsvRecolorParams { color: Some(Color([0.0, 0.0, 1.0])), ..p };
        let out = HsvRecolor::run(&p, &bare, &ctx).unwrap();
        let crate::Artifact::ViewSet(views) = &out.map["views"] else { panic!() };
        let w: f32 = views[0].mask.as_ref().unwrap().data.iter().sum();
        assert!(w > 100.0, "{w}");
    }
}
