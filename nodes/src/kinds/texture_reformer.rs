use anyhow::{Context, Result, bail, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, LabelMap, NamedImage, View};
use crate::edit::matching::{Assignment, Entry};
use crate::edit::texture::backend::{Backend, synth};
use crate::edit::texture::paste::{PasteOptions, Shading, canvas_for, part_boxes, paste};
use crate::edit::texture::quilt::{QuiltOptions, candidates};
use crate::edit::texture::source::TextureSource;
use crate::imaging::hsv::mean_hue_saturation;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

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
    /// Texture pixels per view pixel (2: the texture shows at half size).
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
texture for the scene parts matched to it; other entries stay colour entries for `hsv_recolor`. Outputs: \
`views` (image = textured view, mask = edit weight 0..1), `images` (those images), `textures` (one RGBA image per source: `texture` or \
`style_part_K`, alpha = source mask), `canvases` (the synthesised canvases, same names), `assignment` (the \
entries, textured ones carrying `texture`: the name in `textures`).";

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
        ]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("views", ArtifactType::ViewSet, "sampled views to texture (RGB or RGBA images)"),
            Port::required("parts", ArtifactType::Labels, "part map per view, named like it"),
            Port::optional("texture", ArtifactType::Image, "manual mode: the texture image for part `part`"),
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
        let plan = match (manual, corr) {
            (true, [false, false, false]) => manual_plan(p, inputs.get::<Image>("texture")?, views, parts)?,
            (false, [true, true, true]) => correspondence_plan(p, inputs, views, parts)?,
            (true, _) => bail!(
                "link either `texture` (manual mode) or `style`, `style_labels` and `assignment` (correspondence mode), not both"
            ),
            (false, [false, false, false]) => bail!(
                "nothing to texture with: link `texture` (manual mode) or `style`, `style_labels` and `assignment` (correspondence mode)"
            ),
            (false, _) => bail!("correspondence mode needs all of `style`, `style_labels` and `assignment` linked"),
        };
        reform(p, plan, views, parts, ctx)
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

fn correspondence_plan(p: &TextureReformerParams, inputs: &Inputs, views: &[View], parts: &[LabelMap]) -> Result<Plan> {
    let style = inputs.get::<Image>("style")?;
    let labels = inputs.get::<Vec<LabelMap>>("style_labels")?;
    let labels = labels.first().context("`style_labels` holds no part map")?;
    ensure!(style.channels >= 3, "the style image has {} channels, needs RGB or RGBA", style.channels);
    let mut assignment = Assignment::from_json(inputs.get::<serde_json::Value>("assignment")?, "input 'assignment'")?;
    let _ = (views, parts);
    let mut style_parts: Vec<u32> = assignment.entries.iter().map(|e| e.style_part).collect();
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
        let name = format!("style_part_{k}");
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
        for e in assignment.entries.iter_mut().filter(|e| e.style_part == k) {
            e.texture = Some(name.clone());
        }
        sources.push(src);
    }
    Ok(Plan { sources, assignment })
}

fn reform(
    p: &TextureReformerParams,
    plan: Plan,
    views: &[View],
    parts: &[LabelMap],
    ctx: &RunContext,
) -> Result<Outputs> {
    let Plan { sources, assignment } = plan;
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
    // Canvas per source: large enough for its largest target part box in any view.
    let mut sizes = vec![(0usize, 0usize); sources.len()];
    for (map, tex) in &per_view {
        for (l, b) in part_boxes(map).iter().enumerate() {
            if let (Some(b), Some(k)) = (b, tex[l]) {
                let (w, h) = canvas_for(b[2] - b[0], b[3] - b[1], p.scale);
                sizes[k] = (sizes[k].0.max(w), sizes[k].1.max(h));
            }
        }
    }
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
    let out: Vec<View> = views
        .iter()
        .zip(&per_view)
        .map(|(v, (map, tex))| {
            let img = v.image.as_ref().with_context(|| format!("view '{}' has no image to texture", v.name))?;
            let (image, mask) =
                paste(img, map, |l| tex[l as usize], &canvases, &opts).with_context(|| format!("view '{}'", v.name))?;
            Ok(View { name: v.name.clone(), camera: v.camera.clone(), image: Some(image), mask: Some(mask) })
        })
        .collect::<Result<_>>()?;
    if per_view.iter().all(|(_, t)| t.iter().all(Option::is_none)) {
        ctx.progress.log("warning: no part of any view takes a texture; the views are unchanged");
    }
    let textures: Vec<NamedImage> =
        sources.iter().map(|s| NamedImage { name: s.name.clone(), image: s.to_rgba() }).collect();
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

fn blake3_seed(name: &str) -> u64 {
    let h = blake3::hash(name.as_bytes());
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}
