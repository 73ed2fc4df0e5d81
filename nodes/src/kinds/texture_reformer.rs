use std::collections::BTreeMap;

use anyhow::{Context, Result, bail, ensure};
use glam::DVec3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, NamedImage, View};
use crate::edit::matching::{Assignment, Entry};
use crate::edit::texture::backend::{Backend, synth};
use crate::edit::texture::paste::{MipCanvas, PasteOptions, Placement, Shading, canvas_for, part_boxes, paste};
use crate::edit::texture::quilt::{QuiltOptions, candidates};
use crate::edit::texture::source::TextureSource;
use crate::edit::texture::styles::{own_entries, texture_name};
use crate::edit::texture::surface::{PartFrame, Taps, surface_points, view_taps};
use crate::edit::view_inputs::join_edit_mask;
use crate::imaging::hsv::mean_hue_saturation;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::splat::Gaussians;

/// Params of `texture_reformer`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TextureReformerParams {
    /// Synthesis backend: `quilting` (image quilting with minimum-error boundary cuts, no weights).
    #[serde(default)]
    pub backend: Backend,
    /// Manual mode: the part id (in every view's part map) that takes the `texture` image.
    #[serde(default)]
    pub part: u32,
    /// Side of a synthesis patch, in texture pixels.
    #[schemars(range(min = 4, max = 256))]
    #[serde(default = "patch")]
    pub patch: u32,
    /// Overlap of neighbouring patches, as a fraction of the patch side (Efros & Freeman: 1/6).
    #[schemars(range(min = 0.05, max = 0.5))]
    #[serde(default = "overlap")]
    pub overlap: f32,
    /// A patch is drawn uniformly among the windows whose overlap error is within
    /// (1 + tolerance) x the best one's.
    #[schemars(range(min = 0.0, max = 10.0))]
    #[serde(default = "tolerance")]
    pub tolerance: f32,
    /// At most this many candidate windows are searched per patch (positions are thinned on a
    /// regular grid above it).
    #[schemars(range(min = 1))]
    #[serde(default = "max_candidates")]
    pub max_candidates: u32,
    /// Where each canvas lands: `surface` (the part's 3D surface from the linked `splat`'s
    /// depth, so all views agree), `box_corner` (each view's part box corner), or `auto`
    /// (surface when `splat` is linked).
    #[serde(default)]
    pub placement: Placement,
    /// Texture pixels per view pixel (2: the texture shows at half size); with `surface`
    /// placement, at the median depth of the part's pixels.
    #[schemars(range(min = 0.05, max = 16.0))]
    #[serde(default = "one")]
    pub scale: f32,
    /// Radius in view pixels of the tent filter that feathers part edges (0 = hard).
    #[schemars(range(min = 0, max = 64))]
    #[serde(default = "two")]
    pub feather: u32,
    /// Blend between the original view (0) and the textured one (1).
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "one")]
    pub strength: f32,
    /// The view's shading: `none` (paste the texture as synthesised), `relative` (texture value
    /// times the view's smoothed value over the part's mean), `value` (the view's smoothed value
    /// times the texture's relative value; hue, saturation and pattern from the texture).
    #[serde(default)]
    pub shading: Shading,
    /// Blur radius in view pixels of the shading taken from the view.
    #[schemars(range(min = 0, max = 64))]
    #[serde(default = "four")]
    pub shading_radius: u32,
    /// Correspondence mode: a style part is a texture when its texture energy (RMS of luma
    /// minus its 5x5 mean, inside the part) is at least this; other parts stay colour entries.
    #[schemars(range(min = 0.0))]
    #[serde(default = "threshold")]
    pub texture_threshold: f32,
    /// Seed of the synthesis (each texture source draws from its own stream).
    #[serde(default)]
    pub seed: u64,
    /// Correspondence mode, several styles (a merged assignment, entries carrying `source`): the
    /// other styles, by name, whose entries this reformer passes on untouched (another
    /// texture_reformer in the chain takes them, or they stay colour entries). This reformer's
    /// own style is its `style_labels` map's name; an entry of a style in neither is an error.
    #[serde(default)]
    pub other_styles: Vec<String>,
}

fn patch() -> u32 {
    32
}
fn overlap() -> f32 {
    0.25
}
fn tolerance() -> f32 {
    0.1
}
fn max_candidates() -> u32 {
    16384
}
fn one() -> f32 {
    1.0
}
fn two() -> u32 {
    2
}
fn four() -> u32 {
    4
}
fn threshold() -> f32 {
    0.02
}

/// The canvas side is capped: a bigger part box at this scale is an error, not hours of synthesis.
const MAX_CANVAS: usize = 4096;

pub struct TextureReformer;

pub const EXAMPLE_GRAPH: &str = r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat" }, params: (width: 128, up: (0.0, 0.0, 1.0))),
    "mask": (kind: "load_image", params: (path: "data/blobs_mask.png")),
    "lifted": (kind: "lift_mask", params: (view: "0"), inputs: {
      "splat": "scene.splat", "cameras": "sampled.cameras", "views": "sampled.views", "mask": "mask.image" }),
    "weave": (kind: "load_image", params: (path: "data/texture.png")),
    "reformed": (kind: "texture_reformer", params: (part: 0, patch: 24, seed: 1), inputs: {
      "views": "sampled.views", "parts": "lifted.parts", "texture": "weave.image" }),
    "save": (kind: "save_images", inputs: { "images": "reformed.images" }, params: (dir: "out/textured")),
    "save_canvas": (kind: "save_images", inputs: { "images": "reformed.canvases" }, params: (dir: "out/canvas")),
  },
)"##;

pub const CORRESPONDENCE_GRAPH: &str = r##"(
  nodes: {
    "scene": (kind: "demo_scene", params: (views: 12, width: 80, height: 60)),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "seg": (kind: "sam_segment", inputs: { "views": "sampled.views" }, params: (parts: 4)),
    "emb": (kind: "dino_embed", inputs: { "views": "sampled.views", "labels": "seg.labels" }),
    "style_seg": (kind: "sam_segment", inputs: { "image": "scene.style" }, params: (parts: 4)),
    "style_emb": (kind: "dino_embed", inputs: { "image": "scene.style", "labels": "style_seg.labels" }),
    "match": (kind: "mask_matcher", inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "scene.style", "style_labels": "style_seg.labels", "style_features": "style_emb.features" }),
    "reformed": (kind: "texture_reformer", params: (patch: 8, texture_threshold: 0.01), inputs: {
      "views": "sampled.views", "parts": "match.parts", "style": "scene.style", "style_labels": "style_seg.labels",
      "assignment": "match.assignment" }),
    "save": (kind: "save_images", inputs: { "images": "reformed.images" }, params: (dir: "out/textured")),
    "save_json": (kind: "save_json", inputs: { "json": "reformed.assignment" }, params: (path: "out/assignment.json")),
  },
)"##;

/// Two styles merged, one reformer per style chained: the stones image's textured parts and the
/// demo style image's parts each go to the scene parts that matched them best.
pub const CHAIN_GRAPH: &str = r##"(
  nodes: {
    "scene": (kind: "demo_scene", params: (views: 12, width: 80, height: 60)),
    "sampled": (kind: "view_sampler", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "seg": (kind: "sam_segment", inputs: { "views": "sampled.views" }, params: (parts: 4)),
    "emb": (kind: "dino_embed", inputs: { "views": "sampled.views", "labels": "seg.labels" }),
    "stones": (kind: "load_image", params: (path: "data/texture.png")),
    "a_seg": (kind: "sam_segment", inputs: { "image": "scene.style" }, params: (parts: 4, name: "demo")),
    "a_emb": (kind: "dino_embed", inputs: { "image": "scene.style", "labels": "a_seg.labels" }, params: (name: "demo")),
    "b_seg": (kind: "sam_segment", inputs: { "image": "stones.image" }, params: (parts: 2, name: "stones")),
    "b_emb": (kind: "dino_embed", inputs: { "image": "stones.image", "labels": "b_seg.labels" }, params: (name: "stones")),
    "a": (kind: "mask_matcher", inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "scene.style", "style_labels": "a_seg.labels", "style_features": "a_emb.features" }),
    "b": (kind: "mask_matcher", inputs: {
      "splat": "scene.splat", "views": "sampled.views", "labels": "seg.labels", "features": "emb.features",
      "style": "stones.image", "style_labels": "b_seg.labels", "style_features": "b_emb.features" }),
    "merged": (kind: "merge_assignments", inputs: { "a": "a.assignment", "b": "b.assignment" }),
    "reform_a": (kind: "texture_reformer", params: (patch: 8, other_styles: ["stones"]), inputs: {
      "views": "sampled.views", "parts": "a.parts", "style": "scene.style", "style_labels": "a_seg.labels",
      "assignment": "merged.assignment" }),
    "reform_b": (kind: "texture_reformer", params: (patch: 16, other_styles: ["demo"]), inputs: {
      "views": "reform_a.views", "parts": "a.parts", "style": "stones.image", "style_labels": "b_seg.labels",
      "assignment": "reform_a.assignment", "textures": "reform_a.textures" }),
    "save": (kind: "save_images", inputs: { "images": "reform_b.images" }, params: (dir: "out/textured")),
    "save_textures": (kind: "save_images", inputs: { "images": "reform_b.textures" }, params: (dir: "out/textures")),
    "save_json": (kind: "save_json", inputs: { "json": "reform_b.assignment" }, params: (path: "out/assignment.json")),
  },
)"##;

impl Node for TextureReformer {
    type Params = TextureReformerParams;
    const NAME: &'static str = "texture_reformer";
    const DOC: &'static str = "Give parts of the sampled views a texture. Each texture source is expanded once \
onto a canvas that covers its largest target part box (at `scale` texture pixels per view pixel) by image \
quilting with minimum-error boundary cuts (Efros & Freeman 2001; weight-free, `backend` leaves room for a \
learned one), drawing only patches that lie entirely inside the source's mask, deterministic by `seed`; the \
canvas is then cropped into each target part of each view from the part box's corner, feathered at the part \
edge, optionally keeping the view's shading. Manual mode (link `texture`): part `part` of every view takes the \
texture image (its transparent pixels are not texture). Correspondence mode (link `style`, `style_labels`, \
`assignment`): each style part the assignment names whose texture energy reaches `texture_threshold` is a \
texture for the scene parts matched to it; other entries stay colour entries for `hsv_recolor`. Several styles \
(merge_assignments' entries carry `source`): chain one reformer per style, each taking the previous one's \
`views`, `assignment` and `textures`; each textures only the entries of its own style (its `style_labels` \
map's name) and passes those of `other_styles` on; an entry of any other style is an error. Outputs: \
`views` (image = textured view, mask = edit weight 0..1 joined with the incoming view's mask), `images` (those \
images), `textures` (the incoming ones, then one RGBA image per own source: `texture` or `STYLE_part_K`, alpha = \
source mask), `canvases` (this reformer's synthesised canvases, same names), `assignment` (the entries, textured \
ones carrying `texture`: the name in `textures`).";

    fn examples() -> Vec<Example> {
        vec![
            Example {
                description: "Lift a mask drawn on one view of a splat and give that part a woven texture in every sampled view.",
                graph: EXAMPLE_GRAPH,
            },
            Example {
                description: "Textured parts of the demo's style image go to their matched scene parts, colours to the rest.",
                graph: CORRESPONDENCE_GRAPH,
            },
            Example {
                description: "Two styles merged, one reformer per style chained: each part takes its texture or colour from the style it matched.",
                graph: CHAIN_GRAPH,
            },
        ]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("views", ArtifactType::ViewSet, "sampled views to texture (RGB or RGBA images)"),
            Port::required("parts", ArtifactType::Labels, "part map per view, named like it"),
            Port::optional("texture", ArtifactType::Image, "manual mode: the texture image for part `part`"),
            Port::optional("splat", ArtifactType::Splat, "the scene: its depth places textures on the parts' surfaces"),
            Port::optional("style", ArtifactType::Image, "correspondence mode: the style image"),
            Port::optional(
                "style_labels",
                ArtifactType::Labels,
                "correspondence mode: the style image's part map (one)",
            ),
            Port::optional(
                "assignment",
                ArtifactType::Json,
                "correspondence mode: scene part -> style part entries (mask_matcher, merge_assignments)",
            ),
            Port::optional(
                "textures",
                ArtifactType::ImageSet,
                "correspondence mode, chained: the textures of the reformers before this one, passed on",
            ),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("views", ArtifactType::ViewSet, "textured views, mask = edit weight 0..1"),
            Port::output("images", ArtifactType::ImageSet, "the textured view images, named like the views"),
            Port::output("textures", ArtifactType::ImageSet, "each texture source, RGBA, alpha = source mask"),
            Port::output("canvases", ArtifactType::ImageSet, "each source's synthesised canvas, named like it"),
            Port::output(
                "assignment",
                ArtifactType::Json,
                "the entries; textured ones carry \"texture\": the name in `textures`",
            ),
        ]
    }
    fn check(p: &TextureReformerParams) -> Result<(), (String, String)> {
        for (field, v) in [("overlap", p.overlap), ("tolerance", p.tolerance), ("scale", p.scale)] {
            if v.is_nan() {
                return Err((field.into(), format!("{field} must be a number, not NaN")));
            }
        }
        if (p.patch as f32 * p.overlap).round() < 1.0 {
            return Err((
                "overlap".into(),
                format!("overlap {} of a {}-px patch is under one pixel", p.overlap, p.patch),
            ));
        }
        Ok(())
    }
    fn run(p: &TextureReformerParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let views = inputs.get::<Vec<View>>("views")?;
        let parts = inputs.get::<Vec<LabelMap>>("parts")?;
        let manual = inputs.raw("texture").is_some();
        let corr = ["style", "style_labels", "assignment"].map(|k| inputs.raw(k).is_some());
        ensure!(
            !(manual && inputs.raw("textures").is_some()),
            "`textures` (a chain's earlier textures) works in correspondence mode only, not with `texture`"
        );
        let plan = match (manual, corr) {
            (true, [false, false, false]) => manual_plan(p, inputs.get::<Image>("texture")?, views, parts)?,
            (false, [true, true, true]) => correspondence_plan(p, inputs)?,
            (true, _) => bail!(
                "link either `texture` (manual mode) or `style`, `style_labels` and `assignment` (correspondence mode), not both"
            ),
            (false, [false, false, false]) => bail!(
                "nothing to texture with: link `texture` (manual mode) or `style`, `style_labels` and `assignment` (correspondence mode)"
            ),
            (false, _) => bail!("correspondence mode needs all of `style`, `style_labels` and `assignment` linked"),
        };
        let earlier = inputs.opt::<Vec<NamedImage>>("textures")?.map_or(&[][..], Vec::as_slice);
        let splat = match inputs.raw("splat") {
            Some(_) => Some(inputs.get::<Gaussians>("splat")?),
            None => None,
        };
        reform(p, plan, earlier, views, parts, splat, ctx)
    }
}

/// The texture sources and the assignment that says which (view, part) takes which.
struct Plan {
    sources: Vec<TextureSource>,
    assignment: Assignment,
}

fn quilt_options(p: &TextureReformerParams) -> QuiltOptions {
    QuiltOptions {
        patch: p.patch as usize,
        overlap: ((p.patch as f32 * p.overlap).round() as usize).clamp(1, p.patch as usize - 1),
        tolerance: p.tolerance,
        max_candidates: p.max_candidates as usize,
        cut: true,
        seed: p.seed,
    }
}

fn mean_color(src: &TextureSource) -> (f64, f64) {
    let px = src.rgb.chunks_exact(3).zip(&src.mask).map(|(c, &m)| ([c[0], c[1], c[2]], m as u8 as f32));
    mean_hue_saturation(px).map_or((0.0, 0.0), |(h, s)| (h as f64 * 360.0, s as f64))
}

fn manual_plan(p: &TextureReformerParams, texture: &Image, views: &[View], parts: &[LabelMap]) -> Result<Plan> {
    let src = TextureSource::from_texture("texture", texture)?;
    candidates(&src, &quilt_options(p))?;
    let in_views = views
        .iter()
        .filter_map(|v| parts.iter().find(|m| m.name == v.name))
        .filter(|m| m.data.contains(&p.part))
        .count();
    if in_views == 0 {
        let mut present: Vec<u32> =
            parts.iter().flat_map(|m| m.data.iter().copied()).filter(|&l| l != crate::artifact::NO_LABEL).collect();
        present.sort_unstable();
        present.dedup();
        let few: Vec<String> = present.iter().take(12).map(u32::to_string).collect();
        bail!(
            "part {} is in no view's part map: the views' maps hold parts {}",
            p.part,
            if few.is_empty() { "none (every pixel is unlabelled)".into() } else { few.join(", ") }
        );
    }
    let (hue, saturation) = mean_color(&src);
    let entry = Entry {
        view: None,
        part: p.part,
        style_part: 0,
        cost: 0.0,
        hue,
        saturation,
        source: None,
        texture: Some(src.name.clone()),
    };
    Ok(Plan {
        sources: vec![src],
        assignment: Assignment { style: "texture".into(), entries: vec![entry], warnings: vec![] },
    })
}

fn correspondence_plan(p: &TextureReformerParams, inputs: &Inputs) -> Result<Plan> {
    let style = inputs.get::<Image>("style")?;
    let labels = inputs.get::<Vec<LabelMap>>("style_labels")?;
    let labels = labels.first().context("`style_labels` holds no part map")?;
    ensure!(style.channels >= 3, "the style image has {} channels, needs RGB or RGBA", style.channels);
    let mut assignment = Assignment::from_json(inputs.get::<serde_json::Value>("assignment")?, "input 'assignment'")?;
    let own = own_entries(&assignment, &labels.name, &p.other_styles)?;
    let mut style_parts: Vec<u32> =
        assignment.entries.iter().zip(&own).filter(|&(_, &o)| o).map(|(e, _)| e.style_part).collect();
    style_parts.sort_unstable();
    style_parts.dedup();
    let opts = quilt_options(p);
    let mut sources = Vec::new();
    for k in style_parts {
        if k >= labels.count {
            assignment.warnings.push(format!(
                "style part {k} of the assignment is not in style labels '{}' ({} parts); left a colour entry",
                labels.name, labels.count
            ));
            continue;
        }
        let name = texture_name(&labels.name, k);
        let src = match TextureSource::from_style_part(&name, style, labels, k) {
            Ok(s) => s,
            Err(e) => {
                assignment.warnings.push(format!("{e:#}; left a colour entry"));
                continue;
            }
        };
        let energy = src.texture_energy();
        if energy < p.texture_threshold as f64 {
            continue;
        }
        if let Err(e) = candidates(&src, &opts) {
            assignment.warnings.push(format!(
                "style part {k} is textured (energy {energy:.3}) but cannot be synthesised: {e:#}; left a colour entry"
            ));
            continue;
        }
        for (e, _) in assignment.entries.iter_mut().zip(&own).filter(|(e, o)| **o && e.style_part == k) {
            e.texture = Some(name.clone());
        }
        sources.push(src);
    }
    Ok(Plan { sources, assignment })
}

fn reform(
    p: &TextureReformerParams,
    plan: Plan,
    earlier: &[NamedImage],
    views: &[View],
    parts: &[LabelMap],
    splat: Option<&Gaussians>,
    ctx: &RunContext,
) -> Result<Outputs> {
    let Plan { sources, assignment } = plan;
    let splat = match (p.placement, splat) {
        (Placement::Surface, None) => bail!("placement `surface` needs the scene: link `splat`"),
        (Placement::BoxCorner, _) | (Placement::Auto, None) => None,
        (_, Some(s)) => {
            ensure!(!s.is_empty(), "the splat has no Gaussians to place textures on");
            Some(s)
        }
    };
    if let Some(s) = sources.iter().find(|s| earlier.iter().any(|t| t.name == s.name)) {
        bail!(
            "texture '{}' is already in the incoming `textures`: two reformers of the chain hold the same style (name \
the styles apart with sam_segment's `name`)",
            s.name
        );
    }
    // Per view: its part map and, per label, the index of its texture source.
    let mut per_view: Vec<(&LabelMap, Vec<Option<usize>>)> = Vec::with_capacity(views.len());
    for v in views {
        let map = parts.iter().find(|m| m.name == v.name).with_context(|| {
            let few: Vec<&str> = parts.iter().take(5).map(|m| m.name.as_str()).collect();
            format!("no part map named '{}' in `parts` (it has {})", v.name, few.join(", "))
        })?;
        let tex = (0..map.count)
            .map(|l| {
                let name = assignment.lookup(&v.name, l)?.texture.as_deref()?;
                sources.iter().position(|s| s.name == name)
            })
            .collect();
        per_view.push((map, tex));
    }
    // Canvas per source: large enough for its largest target part box in any view, or for
    // the largest projection plane of its parts' surface frames.
    let mut sizes = vec![(0usize, 0usize); sources.len()];
    let taps: Option<Vec<Vec<Taps>>> = match splat {
        None => {
            for (map, tex) in &per_view {
                for (l, b) in part_boxes(map).iter().enumerate() {
                    if let (Some(b), Some(k)) = (b, tex[l]) {
                        let (w, h) = canvas_for(b[2] - b[0], b[3] - b[1], p.scale);
                        sizes[k] = (sizes[k].0.max(w), sizes[k].1.max(h));
                    }
                }
            }
            None
        }
        Some(splat) => Some(surface_taps(p, splat, views, &per_view, &mut sizes, ctx)?),
    };
    let synth = synth(p.backend, quilt_options(p));
    ctx.progress.set_steps(sources.len() as u64);
    let mut canvases = Vec::with_capacity(sources.len());
    for (k, (src, &(w, h))) in sources.iter().zip(&sizes).enumerate() {
        if w == 0 {
            ctx.progress
                .log(&format!("texture '{}' is assigned to no part of any view; nothing to synthesise", src.name));
            canvases.push(Image::new(1, 1, 3));
            continue;
        }
        ensure!(
            w <= MAX_CANVAS && h <= MAX_CANVAS,
            "texture '{}' needs a {w}x{h} canvas at scale {} (at most {MAX_CANVAS} a side): lower `scale`",
            src.name,
            p.scale
        );
        // Each source its own stream, so adding a source leaves the others' canvases alone.
        let seed = p.seed ^ blake3_seed(&src.name);
        let syn = synth.synthesize(src, w, h, seed).with_context(|| format!("texture '{}'", src.name))?;
        ctx.progress.log(&format!(
            "texture '{}': {}x{} source ({} texture pixels, energy {:.3}) -> {w}x{h} canvas by {}",
            src.name,
            src.width,
            src.height,
            src.texture_pixels(),
            src.texture_energy(),
            synth.label()
        ));
        canvases.push(syn.image);
        ctx.progress.step(k as u64 + 1, &src.name);
    }
    let opts = PasteOptions {
        scale: p.scale,
        feather: p.feather,
        strength: p.strength,
        shading: p.shading,
        shading_radius: p.shading_radius,
    };
    let mips: Vec<MipCanvas> = canvases.iter().cloned().map(MipCanvas::new).collect();
    let out: Vec<View> = views
        .iter()
        .zip(&per_view)
        .enumerate()
        .map(|(vi, (v, (map, tex)))| {
            let img = v.image.as_ref().with_context(|| format!("view '{}' has no image to texture", v.name))?;
            let view_taps = taps.as_ref().map(|t| t[vi].as_slice());
            let (image, mut mask) = paste(img, map, |l| tex[l as usize], &mips, view_taps, &opts)
                .with_context(|| format!("view '{}'", v.name))?;
            // An earlier reformer's weights (a chain of styles) stay.
            join_edit_mask(v, &mut mask)?;
            Ok(View { name: v.name.clone(), camera: v.camera.clone(), image: Some(image), mask: Some(mask) })
        })
        .collect::<Result<_>>()?;
    if per_view.iter().all(|(_, t)| t.iter().all(Option::is_none)) {
        ctx.progress.log("warning: no part of any view takes a texture; the views are unchanged");
    }
    let textures: Vec<NamedImage> = earlier
        .iter()
        .cloned()
        .chain(sources.iter().map(|s| NamedImage { name: s.name.clone(), image: s.to_rgba() }))
        .collect();
    let canvases: Vec<NamedImage> =
        sources.iter().zip(canvases).map(|(s, image)| NamedImage { name: s.name.clone(), image }).collect();
    let images: Vec<NamedImage> = out
        .iter()
        .map(|v| NamedImage { name: v.name.clone(), image: v.image.clone().expect("every output view has an image") })
        .collect();
    Ok(Outputs::new()
        .with("views", out)
        .with("images", images)
        .with("textures", textures)
        .with("canvases", canvases)
        .with("assignment", assignment.to_json()))
}

/// A textured part's pixels pooled over the views: surface points, the world size of a view
/// pixel at each, and the sources the part takes.
type PartPixels = (Vec<DVec3>, Vec<f64>, Vec<usize>);

/// Surface placement: each textured part's frame from its pixels' depth pooled over the
/// views, each source's canvas sized for its parts' frames, and every view's taps.
fn surface_taps(
    p: &TextureReformerParams,
    splat: &Gaussians,
    views: &[View],
    per_view: &[(&LabelMap, Vec<Option<usize>>)],
    sizes: &mut [(usize, usize)],
    ctx: &RunContext,
) -> Result<Vec<Vec<Taps>>> {
    let points: Vec<_> = views.iter().map(|v| surface_points(splat, &v.camera)).collect();
    let mut pooled: BTreeMap<u32, PartPixels> = BTreeMap::new();
    for ((v, (map, tex)), pts) in views.iter().zip(per_view).zip(&points) {
        for (i, &l) in map.data.iter().enumerate() {
            let (Some(Some(k)), Some(pt)) = (tex.get(l as usize), pts[i]) else { continue };
            let e = pooled.entry(l).or_default();
            e.0.push(pt);
            e.1.push(v.camera.world_to_camera(pt.to_array())[2] / v.camera.fx);
            if !e.2.contains(k) {
                e.2.push(*k);
            }
        }
    }
    let mut frames: BTreeMap<u32, PartFrame> = BTreeMap::new();
    for (l, (pts, mut footprint, used)) in pooled {
        footprint.sort_by(f64::total_cmp);
        let texel = footprint[footprint.len() / 2] / p.scale as f64;
        let frame = PartFrame::fit(&pts, texel).with_context(|| format!("part {l}"))?;
        let side = frame.canvas_side();
        ensure!(
            side <= MAX_CANVAS,
            "part {l} needs a {side}x{side} canvas at scale {} (at most {MAX_CANVAS} a side): lower `scale`",
            p.scale
        );
        for k in used {
            sizes[k] = (sizes[k].0.max(side), sizes[k].1.max(side));
        }
        ctx.progress.log(&format!(
            "part {l}: surface frame {:.0} x {:.0} x {:.0} texture pixels ({:.4} world units each), {} surface points",
            frame.span[0],
            frame.span[1],
            frame.span[2],
            texel,
            pts.len()
        ));
        frames.insert(l, frame);
    }
    Ok(per_view
        .iter()
        .zip(&points)
        .map(|((map, tex), pts)| {
            view_taps(pts, map, |l| tex.get(l as usize).copied().flatten().and_then(|_| frames.get(&l)))
        })
        .collect())
}

fn blake3_seed(name: &str) -> u64 {
    let h = blake3::hash(name.as_bytes());
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::Artifact;
    use crate::artifact::NO_LABEL;
    use crate::camera::Camera;
    use crate::edit::texture::quilt::tests::blobs_texture;
    use crate::node::NoProgress;

    const W: u32 = 48;
    const H: u32 = 40;

    /// Two grey views; part 0 a rectangle placed differently in each, part 1 the rest.
    fn scene() -> (Vec<View>, Vec<LabelMap>) {
        let cam = Camera::look_at([0.0, -3.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0], W, H, 0.9).unwrap();
        let mut views = Vec::new();
        let mut maps = Vec::new();
        for (k, (x0, y0)) in [(8u32, 6u32), (14, 12)].into_iter().enumerate() {
            let name = format!("v{k}");
            let mut img = Image::new(W, H, 3);
            let mut map = LabelMap::new(&name, W, H, 2);
            for y in 0..H {
                for x in 0..W {
                    let i = (y * W + x) as usize;
                    img.data[i * 3..i * 3 + 3].fill(0.3 + 0.01 * x as f32);
                    map.data[i] = if (x0..x0 + 24).contains(&x) && (y0..y0 + 20).contains(&y) { 0 } else { 1 };
                }
            }
            views.push(View { name: name.clone(), camera: cam.clone(), image: Some(img), mask: None });
            maps.push(map);
        }
        (views, maps)
    }

    fn params(v: serde_json::Value) -> TextureReformerParams {
        let mut base = serde_json::json!({ "patch": 12 });
        base.as_object_mut().unwrap().extend(v.as_object().unwrap().clone());
        serde_json::from_value(base).unwrap()
    }

    fn run(p: &TextureReformerParams, ports: Vec<(&str, Artifact)>) -> Result<Outputs> {
        let (views, parts) = scene();
        run_on(views, parts, p, ports)
    }

    fn run_on(
        views: Vec<View>,
        parts: Vec<LabelMap>,
        p: &TextureReformerParams,
        ports: Vec<(&str, Artifact)>,
    ) -> Result<Outputs> {
        let mut inputs = Inputs::default();
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        inputs.insert("parts", Arc::new(Artifact::Labels(parts)));
        for (k, a) in ports {
            inputs.insert(k, Arc::new(a));
        }
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        TextureReformer::run(p, &inputs, &ctx)
    }

    fn is_magenta(p: &[f32]) -> bool {
        p[0] > 0.9 && p[1] < 0.1 && p[2] > 0.9
    }

    /// RGBA blobs inside a disc; outside fully transparent and magenta.
    fn disc_texture() -> Image {
        let rgb = blobs_texture(64, 4);
        let mut img = Image::new(64, 64, 4);
        for (i, px) in img.data.chunks_exact_mut(4).enumerate() {
            let (x, y) = ((i % 64) as f32 - 31.5, (i / 64) as f32 - 31.5);
            if x * x + y * y < 31.0f32.powi(2) {
                px.copy_from_slice(&[rgb.data[i * 3], rgb.data[i * 3 + 1], rgb.data[i * 3 + 2], 1.0]);
            } else {
                px.copy_from_slice(&[1.0, 0.0, 1.0, 0.0]);
            }
        }
        img
    }

    fn views_of(out: &Outputs) -> &Vec<View> {
        let Artifact::ViewSet(v) = &out.map["views"] else { panic!("views") };
        v
    }

    /// Mean colour difference of the pasted table between views, over surface points both
    /// views see (the same point within a fraction of a pixel's footprint).
    fn cross_view_disagreement(placement: &str) -> f64 {
        use crate::edit::demo_scene::{DemoOptions, TABLE, build};
        use crate::edit::part_render::render_parts;
        let s = build(&DemoOptions { views: 4, width: 96, height: 72, style_width: 16, style_height: 16, seed: 0 })
            .unwrap();
        let views: Vec<View> = s.views.clone();
        let parts: Vec<LabelMap> = views
            .iter()
            .map(|v| {
                let m = render_parts(&s.splat, &s.truth.labels, s.truth.count, &v.camera).label_map(&v.name, 0.5);
                LabelMap {
                    count: 1,
                    data: m.data.iter().map(|&l| if l == TABLE { 0 } else { NO_LABEL }).collect(),
                    ..m
                }
            })
            .collect();
        let p = params(serde_json::json!({ "feather": 0, "placement": placement, "scale": 1.0 }));
        let mut inputs = Inputs::default();
        inputs.insert("views", Arc::new(Artifact::ViewSet(views.clone())));
        inputs.insert("parts", Arc::new(Artifact::Labels(parts.clone())));
        inputs.insert("texture", Arc::new(Artifact::Image(blobs_texture(64, 5))));
        inputs.insert("splat", Arc::new(Artifact::Splat(s.splat.clone())));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = TextureReformer::run(&p, &inputs, &ctx).unwrap();
        let textured = views_of(&out);
        let points: Vec<_> = views.iter().map(|v| surface_points(&s.splat, &v.camera)).collect();
        let (mut sum, mut n) = (0.0f64, 0usize);
        for a in 0..views.len() {
            for b in 0..views.len() {
                if a == b {
                    continue;
                }
                let (ca, cb) = (&views[a].camera, &views[b].camera);
                let w = ca.width as usize;
                for (i, pa) in points[a].iter().enumerate() {
                    let Some(pa) = pa.filter(|_| parts[a].data[i] == 0) else { continue };
                    let Some([u, v]) = cb.project(pa.to_array()) else { continue };
                    let (x, y) = (u.floor() as i64, v.floor() as i64);
                    if x < 0 || y < 0 || x >= cb.width as i64 || y >= cb.height as i64 {
                        continue;
                    }
                    let j = y as usize * cb.width as usize + x as usize;
                    let Some(pb) = points[b][j].filter(|_| parts[b].data[j] == 0) else { continue };
                    let footprint = cb.world_to_camera(pb.to_array())[2] / cb.fx;
                    if pa.distance(pb) > 0.5 * footprint {
                        continue; // occluded, or a different point
                    }
                    let (ia, ib) = (textured[a].image.as_ref().unwrap(), textured[b].image.as_ref().unwrap());
                    let (sa, sb) = (ia.channels as usize, ib.channels as usize);
                    sum += (0..3).map(|c| (ia.data[i * sa + c] - ib.data[j * sb + c]).abs() as f64).sum::<f64>() / 3.0;
                    n += 1;
                    let _ = w;
                }
            }
        }
        assert!(n > 200, "only {n} shared surface points");
        sum / n as f64
    }

    #[test]
    fn surface_placement_agrees_between_views_and_box_corners_do_not() {
        let surface = cross_view_disagreement("surface");
        let corner = cross_view_disagreement("box_corner");
        assert!(surface < 0.5 * corner, "surface {surface:.4} vs box corner {corner:.4}");
        assert!(surface < 0.06, "surface placement disagrees by {surface:.4}");
    }

    #[test]
    fn surface_placement_without_a_splat_is_refused() {
        let p = params(serde_json::json!({ "placement": "surface" }));
        let err = run(&p, vec![("texture", Artifact::Image(blobs_texture(48, 1)))]).unwrap_err();
        assert!(format!("{err:#}").contains("link `splat`"), "{err:#}");
    }

    #[test]
    fn manual_mode_pastes_only_source_pixels_into_the_part_feathered_and_repeatably() {
        let p = params(serde_json::json!({ "feather": 2, "seed": 3 }));
        let out = run(&p, vec![("texture", Artifact::Image(disc_texture()))]).unwrap();
        let (_, maps) = scene();
        let reach = 2 * p.feather as i64;
        let mut inside_full = 0;
        for (v, map) in views_of(&out).iter().zip(&maps) {
            let img = v.image.as_ref().unwrap();
            let wt = v.mask.as_ref().unwrap();
            for (i, px) in img.data.chunks_exact(3).enumerate() {
                assert!(!is_magenta(px), "{} pixel {i} shows the texture's outside", v.name);
                // Chebyshev distance to part 0, capped.
                let (x, y) = ((i as u32 % W) as i64, (i as u32 / W) as i64);
                let near = |r: i64| {
                    (-r..=r).any(|dy| {
                        (-r..=r).any(|dx| {
                            let (u, q) = (x + dx, y + dy);
                            u >= 0
                                && q >= 0
                                && u < W as i64
                                && q < H as i64
                                && map.data[(q * W as i64 + u) as usize] == 0
                        })
                    })
                };
                if !near(reach) {
                    assert_eq!(wt.data[i], 0.0, "{} pixel ({x}, {y}) is edited beyond the feather", v.name);
                    assert_eq!(px, &scene().0[0].image.as_ref().unwrap().data[i * 3..i * 3 + 3]);
                }
                let deep = (-reach..=reach).all(|dy| {
                    (-reach..=reach).all(|dx| {
                        let (u, q) = (x + dx, y + dy);
                        u >= 0 && q >= 0 && u < W as i64 && q < H as i64 && map.data[(q * W as i64 + u) as usize] == 0
                    })
                });
                if deep {
                    assert!((wt.data[i] - 1.0).abs() < 1e-6, "{} ({x}, {y}) weight {}", v.name, wt.data[i]);
                    inside_full += 1;
                }
            }
        }
        assert!(inside_full > 300, "{inside_full}");
        // Textures: the source with alpha = its mask; the canvas never shows the outside.
        let Artifact::ImageSet(tex) = &out.map["textures"] else { panic!() };
        assert_eq!(tex.len(), 1);
        assert_eq!(tex[0].name, "texture");
        let opaque = tex[0].image.data.chunks_exact(4).filter(|p| p[3] == 1.0).count();
        assert_eq!(opaque, disc_texture().data.chunks_exact(4).filter(|p| p[3] == 1.0).count());
        let Artifact::ImageSet(canv) = &out.map["canvases"] else { panic!() };
        assert!(canv[0].image.data.chunks_exact(3).all(|p| !is_magenta(p)));
        assert!(canv[0].image.width >= 25 && canv[0].image.height >= 21, "{}", canv[0].image.width);
        // The assignment names the part and its texture.
        let Artifact::Json(a) = &out.map["assignment"] else { panic!() };
        let a = Assignment::from_json(a, "a").unwrap();
        assert_eq!(a.entries.len(), 1);
        assert_eq!((a.entries[0].part, a.entries[0].texture.as_deref()), (0, Some("texture")));
        // Same seed, same views; another seed, other views.
        let again = run(&p, vec![("texture", Artifact::Image(disc_texture()))]).unwrap();
        assert_eq!(views_of(&again), views_of(&out));
        let other = run(
            &params(serde_json::json!({ "feather": 2, "seed": 4 })),
            vec![("texture", Artifact::Image(disc_texture()))],
        )
        .unwrap();
        assert_ne!(views_of(&other), views_of(&out));
    }

    #[test]
    fn shading_keeps_the_views_brightness_ramp() {
        // The views brighten to the right; with `value` shading the pasted part does too.
        let p = params(serde_json::json!({ "shading": "value", "shading_radius": 1, "feather": 0 }));
        let out = run(&p, vec![("texture", Artifact::Image(disc_texture()))]).unwrap();
        let v = &views_of(&out)[0];
        let img = v.image.as_ref().unwrap();
        let mean_v = |x0: u32, x1: u32| {
            let mut s = 0.0;
            let mut n = 0.0;
            for y in 8..24 {
                for x in x0..x1 {
                    let i = ((y * W + x) * 3) as usize;
                    s += crate::imaging::hsv::rgb_to_hsv([img.data[i], img.data[i + 1], img.data[i + 2]])[2];
                    n += 1.0;
                }
            }
            s / n
        };
        assert!(mean_v(26, 32) > mean_v(8, 14) + 0.05, "{} {}", mean_v(26, 32), mean_v(8, 14));
    }

    #[test]
    fn correspondence_mode_textures_textured_style_parts_and_leaves_colours() {
        // Style: left half textured (part 0), right half flat magenta (part 1).
        let blobs = blobs_texture(48, 2);
        let mut style = Image::new(64, 48, 3);
        let mut labels = LabelMap::new("style", 64, 48, 2);
        for y in 0..48usize {
            for x in 0..64usize {
                let i = y * 64 + x;
                if x < 32 {
                    style.data[i * 3..i * 3 + 3].copy_from_slice(&blobs.data[(y * 48 + x) * 3..(y * 48 + x) * 3 + 3]);
                    labels.data[i] = 0;
                } else {
                    style.data[i * 3..i * 3 + 3].copy_from_slice(&[1.0, 0.0, 1.0]);
                    labels.data[i] = 1;
                }
            }
        }
        let entry = |part, style_part| Entry {
            view: None,
            part,
            style_part,
            cost: 0.1,
            hue: 300.0,
            saturation: 1.0,
            source: None,
            texture: None,
        };
        let a = Assignment { style: "style".into(), entries: vec![entry(0, 0), entry(1, 1)], warnings: vec![] };
        let p = params(serde_json::json!({}));
        let out = run(
            &p,
            vec![
                ("style", Artifact::Image(style.clone())),
                ("style_labels", Artifact::Labels(vec![labels.clone()])),
                ("assignment", Artifact::Json(a.to_json())),
            ],
        )
        .unwrap();
        let Artifact::Json(got) = &out.map["assignment"] else { panic!() };
        let got = Assignment::from_json(got, "a").unwrap();
        let tex: Vec<Option<&str>> = got.entries.iter().map(|e| e.texture.as_deref()).collect();
        assert_eq!(tex, vec![Some("style_part_0"), None]);
        let Artifact::ImageSet(t) = &out.map["textures"] else { panic!() };
        assert_eq!(t.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), vec!["style_part_0"]);
        assert_eq!((t[0].image.width, t[0].image.height), (32, 48));
        for v in views_of(&out) {
            let img = v.image.as_ref().unwrap();
            assert!(img.data.chunks_exact(3).all(|p| !is_magenta(p)), "{}", v.name);
            assert!(v.mask.as_ref().unwrap().data.iter().any(|&w| w > 0.99));
        }
        // Half the modes linked: an error naming what is missing.
        let err = run(&p, vec![("style", Artifact::Image(style))]).unwrap_err().to_string();
        assert!(err.contains("`style_labels`"), "{err}");
    }

    /// A style named `name`: left half part 0, a texture in `channels` only (the others 0.1);
    /// right half part 1, flat grey.
    fn tinted_style(name: &str, channels: &[usize]) -> (Image, LabelMap) {
        let blobs = blobs_texture(40, 5);
        let mut style = Image::new(80, 40, 3);
        let mut labels = LabelMap::new(name, 80, 40, 2);
        for y in 0..40usize {
            for x in 0..80usize {
                let i = y * 80 + x;
                let px = &mut style.data[i * 3..i * 3 + 3];
                if x < 40 {
                    let b = &blobs.data[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3];
                    px.fill(0.1);
                    for &c in channels {
                        px[c] = 0.3 + 0.7 * b[0];
                    }
                    labels.data[i] = 0;
                } else {
                    px.fill(0.5);
                    labels.data[i] = 1;
                }
            }
        }
        (style, labels)
    }

    /// Two grey views; part 0 a box on the left, part 1 one on the right, part 2 the rest.
    fn three_parts() -> (Vec<View>, Vec<LabelMap>) {
        let (mut views, mut maps) = scene();
        for (v, map) in views.iter_mut().zip(&mut maps) {
            *map = LabelMap::new(&map.name, W, H, 3);
            for y in 0..H {
                for x in 0..W {
                    let inside = (8..32).contains(&y);
                    map.data[(y * W + x) as usize] = match x {
                        2..21 if inside => 0,
                        27..46 if inside => 1,
                        _ => 2,
                    };
                }
            }
            v.mask = None;
        }
        (views, maps)
    }

    #[test]
    fn chained_styles_each_texture_their_own_entries_from_their_own_image() {
        // Merged entries: part 0 from style a's textured part, part 1 from style b's textured
        // part (the same style part id, 0), part 2 from b's flat part. a's texture is magenta
        // (no green), b's green only: part 1 must show green and never a's blue.
        let (style_a, labels_a) = tinted_style("a", &[0, 2]);
        let (style_b, labels_b) = tinted_style("b", &[1]);
        for (st, lb) in [(&style_a, &labels_a), (&style_b, &labels_b)] {
            let e = TextureSource::from_style_part("x", st, lb, 0).unwrap().texture_energy();
            assert!(e > 1.5 * threshold() as f64, "style '{}' energy {e}", lb.name);
        }
        let entry = |part, style_part, source: &str| Entry {
            view: None,
            part,
            style_part,
            cost: 0.1,
            hue: 0.0,
            saturation: 0.0,
            source: Some(source.into()),
            texture: None,
        };
        let merged = Assignment {
            style: "a+b".into(),
            entries: vec![entry(0, 0, "a"), entry(1, 0, "b"), entry(2, 1, "b")],
            warnings: vec![],
        };
        let (views, maps) = three_parts();
        let pa = params(serde_json::json!({ "other_styles": ["b"], "feather": 1 }));
        let first = run_on(
            views.clone(),
            maps.clone(),
            &pa,
            vec![
                ("style", Artifact::Image(style_a.clone())),
                ("style_labels", Artifact::Labels(vec![labels_a.clone()])),
                ("assignment", Artifact::Json(merged.to_json())),
            ],
        )
        .unwrap();
        let pb = params(serde_json::json!({ "other_styles": ["a"], "feather": 1 }));
        let second = run_on(
            views_of(&first).clone(),
            maps.clone(),
            &pb,
            vec![
                ("style", Artifact::Image(style_b)),
                ("style_labels", Artifact::Labels(vec![labels_b])),
                ("assignment", first.map["assignment"].clone()),
                ("textures", first.map["textures"].clone()),
            ],
        )
        .unwrap();
        let Artifact::Json(got) = &second.map["assignment"] else { panic!() };
        let got = Assignment::from_json(got, "a").unwrap();
        let tex: Vec<Option<&str>> = got.entries.iter().map(|e| e.texture.as_deref()).collect();
        assert_eq!(tex, vec![Some("a_part_0"), Some("b_part_0"), None], "b's flat part stays a colour");
        let Artifact::ImageSet(t) = &second.map["textures"] else { panic!() };
        assert_eq!(t.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), vec!["a_part_0", "b_part_0"]);
        let mut seen = [0usize; 2];
        for (v, map) in views_of(&second).iter().zip(&maps) {
            let (img, wt) = (v.image.as_ref().unwrap(), v.mask.as_ref().unwrap());
            for (i, px) in img.data.chunks_exact(3).enumerate() {
                let l = map.data[i];
                if l == 2 || wt.data[i] < 0.999 {
                    continue;
                }
                // Part 0 keeps a's texture (b's reformer left it and its weight alone).
                let (mine, other) = if l == 0 { (2, 1) } else { (1, 2) };
                assert!(
                    px[mine] > 0.25 && px[other] < 0.15,
                    "{} part {l} pixel {i} is {px:?}, not style {}'s texture",
                    v.name,
                    ["a", "b"][l as usize]
                );
                seen[l as usize] += 1;
            }
        }
        assert!(seen[0] > 300 && seen[1] > 300, "{seen:?}");
        // An entry of a style no reformer holds: an error naming it.
        let err = run_on(
            views,
            maps,
            &params(serde_json::json!({})),
            vec![
                ("style", Artifact::Image(style_a)),
                ("style_labels", Artifact::Labels(vec![labels_a])),
                ("assignment", Artifact::Json(merged.to_json())),
            ],
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("style 'b' with no style linked") && err.contains("`other_styles`"), "{err}");
    }

    #[test]
    fn bad_textures_and_parts_are_refused_by_name() {
        let p = params(serde_json::json!({ "patch": 32 }));
        let small = blobs_texture(20, 1);
        let err = run(&p, vec![("texture", Artifact::Image(small))]).unwrap_err().to_string();
        assert!(
            err.contains("texture 'texture' (20x20") && err.contains("smaller than the 32x32 synthesis patch"),
            "{err}"
        );
        let mut clear = disc_texture();
        clear.data.chunks_exact_mut(4).for_each(|p| p[3] = 0.0);
        let err = run(&p, vec![("texture", Artifact::Image(clear))]).unwrap_err().to_string();
        assert!(err.contains("'texture' has no texture pixels") && err.contains("transparent"), "{err}");
        let p = params(serde_json::json!({ "part": 7 }));
        let err = run(&p, vec![("texture", Artifact::Image(disc_texture()))]).unwrap_err().to_string();
        assert!(err.contains("part 7 is in no view's part map") && err.contains("parts 0, 1"), "{err}");
        let err = run(&p, vec![]).unwrap_err().to_string();
        assert!(err.contains("nothing to texture"), "{err}");
        // The params check refuses an overlap under a pixel.
        let tiny = params(serde_json::json!({ "patch": 4, "overlap": 0.05 }));
        assert!(TextureReformer::check(&tiny).is_err());
    }
}
