// Index loops read like the per-channel math they implement.
#![allow(clippy::needless_range_loop)]

use crate::raster::backend::{AnyRasterizer, Backend};
use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, GaussianLabels, LabelMap, NamedImage, View};
use crate::edit::finetune::{FinetuneOptions, edited_gaussians, finetune};
use crate::edit::matching::Assignment;
use crate::edit::texture_finetune::{NnfmColor, TextureEdit, TextureOptions, finetune_textured};
use crate::imaging::color::Color;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;
use crate::splat::Gaussians;
use crate::vision::texture_net::texture_net;

/// Params of `finetune`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FinetuneParams {
    /// Optimisation steps (one view each).
    #[schemars(range(min = 1, max = 1000000))]
    #[serde(default = "default_iters")]
    pub iters: u64,
    /// Seeds the view order.
    #[serde(default)]
    pub seed: u64,
    /// SSIM weight in L_GS = (1 - lambda) L1 + lambda (1 - SSIM).
    #[schemars(range(min = 0.0, max = 1.0))]
    #[serde(default = "default_lambda")]
    pub lambda: f32,
    /// Multiplies every learning rate (INRIA defaults).
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[serde(default = "one")]
    pub lr_scale: f64,
    /// Background behind the Gaussians; RGBA views are composited over it.
    #[serde(default = "black")]
    pub background: Color,
    /// Train colour only (positions, scales, rotations, opacity fixed): the colour stage.
    #[serde(default = "yes")]
    pub freeze_geometry: bool,
    /// Update only the Gaussians of edited parts (needs `gaussian_parts`); every other
    /// Gaussian keeps its exact bytes.
    #[serde(default)]
    pub edited_only: bool,
    /// With frozen geometry, rasterise each view once and replay its blend weights.
    #[serde(default = "yes")]
    pub cache: bool,
    /// Above this many MB of cached weights, rasterise every step instead.
    #[serde(default = "default_cache_mb")]
    pub cache_limit_mb: u64,
    /// With `textures` linked: steps of the texture stage (L_NNFM + texture_gs_weight * L_GS on
    /// the reformed views) before the `iters` steps of the colour stage. 0 skips it.
    #[schemars(range(min = 0, max = 1000000))]
    #[serde(default = "default_texture_iters")]
    pub texture_iters: u64,
    /// Weight of L_GS in the texture stage (the paper: 0.5).
    #[schemars(range(min = 0.0, max = 100.0))]
    #[serde(default = "half")]
    pub texture_gs_weight: f64,
    /// Weight of L_NNFM in the texture stage. The paper's 1 pulls each pixel to whatever
    /// texture feature is nearest, against per-view pasted targets; with surface-placed
    /// targets (texture_reformer given the splat) L_GS already carries the pattern and a
    /// lighter NNFM sharpens it (demo: hue error 3.2 deg at 0.2, 7.2 deg at 1).
    #[schemars(range(min = 0.0, max = 100.0))]
    #[serde(default = "default_nnfm_weight")]
    pub nnfm_weight: f64,
    /// Texture stage: let the edited parts' geometry train and grow (INRIA clone/split/prune
    /// inside the edited parts only, no opacity reset) for finer texture detail. Needs
    /// `gaussian_parts`.
    #[serde(default)]
    pub densify_texture: bool,
    /// At most this many Gaussians added by `densify_texture`.
    #[schemars(range(min = 0, max = 10000000))]
    #[serde(default = "default_new_gaussians")]
    pub max_new_gaussians: u64,
    /// What the texture stage's NNFM sees: `luma` (brightness only, its gradient moves R, G, B
    /// alike, so the hue comes from L_GS and the reformed views) or `rgb` (ARF's colour NNFM).
    #[serde(default)]
    pub nnfm_color: NnfmColor,
    /// Retextured parts become diffuse: their view-dependent SH bands are zeroed and frozen
    /// (a texture fitted to a few views otherwise shifts colour with the viewpoint).
    #[serde(default = "yes")]
    pub texture_diffuse: bool,
    /// Retextured Gaussians (of parts with a scene-wide entry, needs `gaussian_parts`) start at
    /// their texture's mean colour instead of the old one.
    #[serde(default = "yes")]
    pub texture_start_mean: bool,
    /// Pixels of context around each textured part's box in the NNFM crop.
    #[schemars(range(min = 0, max = 256))]
    #[serde(default = "four")]
    pub crop_margin: u32,
    /// VGG16 weights (safetensors, torchvision names) for the NNFM features; without a file (or
    /// "") a seeded random multi-scale conv bank stands in (weight-free, labelled as such).
    #[serde(default)]
    pub vgg: Option<InputPath>,
    /// Seed of the random conv bank (without `vgg`).
    #[serde(default)]
    pub net_seed: u64,
    /// Rasteriser: `cpu`, `gpu`, or `auto` (a GPU when one exists that is not a software one).
    #[serde(default)]
    pub backend: Backend,
}

fn default_nnfm_weight() -> f64 {
    0.2
}

fn default_texture_iters() -> u64 {
    3000
}
fn half() -> f64 {
    0.5
}
fn default_new_gaussians() -> u64 {
    100_000
}
fn four() -> u32 {
    4
}

fn default_iters() -> u64 {
    2000
}
fn default_lambda() -> f32 {
    0.2
}
fn one() -> f64 {
    1.0
}
fn black() -> Color {
    Color([0.0; 3])
}
fn yes() -> bool {
    true
}
fn default_cache_mb() -> u64 {
    4096
}

pub struct Finetune;

/// Recolour views, then fine-tune only the edited Gaussians.
pub const EXAMPLE_GRAPH: &str = r##"(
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
    "recolored": (kind: "hsv_recolor", inputs: {
      "views": "sampled.views", "parts": "match.parts", "assignment": "match.assignment" }),
    "tuned": (kind: "finetune", params: (iters: 100, edited_only: true), inputs: {
      "splat": "scene.splat", "views": "recolored.views",
      "gaussian_parts": "match.gaussian_parts", "assignment": "match.assignment" }),
    "save": (kind: "save_splat", inputs: { "splat": "tuned.splat" }, params: (path: "out/tuned.ply")),
  },
)"##;

impl Node for Finetune {
    type Params = FinetuneParams;
    const NAME: &'static str = "finetune";
    const VERSION: u32 = 1;
    const DOC: &'static str = "The edit's fine-tune. Colour stage: fine-tune a splat on edited views with L_GS \
(0.8 L1 + 0.2 D-SSIM by default) and Adam, geometry frozen by default, so only colours move. With geometry frozen \
the per-pixel blend weights never change, so each view is rasterised once and replayed (`cache`). `edited_only` \
updates only the Gaussians of edited parts (their `gaussian_parts` label has a scene entry in `assignment`, or \
any label without one); all others keep their exact bytes. View masks (edit weights) do not weight the loss. \
With `textures` (texture_reformer) linked, also `parts` and `assignment`: first a texture stage (`texture_iters` \
steps of L_NNFM on each textured part's box against its texture + 0.5 L_GS on the reformed views, optionally \
densifying inside the edited parts), then the colour stage on the texture stage's renders with each textured \
part's hue and saturation moved onto the reformed views'; pixels outside the edit (view mask 0) are pinned to \
the original splat's renders in both. Without `textures` the result is the colour stage alone, as before.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Fine-tune the demo scene on views recoloured by correspondence.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("splat", ArtifactType::Splat, "the splat to edit"),
            Port::required("views", ArtifactType::ViewSet, "edited views (hsv_recolor)"),
            Port::optional("gaussian_parts", ArtifactType::GaussianLabels, "part per Gaussian (for edited_only)"),
            Port::optional("assignment", ArtifactType::Json, "which parts are edited (and textured, for textures)"),
            Port::optional("textures", ArtifactType::ImageSet, "texture stage: textures by name (texture_reformer)"),
            Port::optional("parts", ArtifactType::Labels, "texture stage: part map per view, named like it"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("splat", ArtifactType::Splat, "the edited splat"),
            Port::output("metrics", ArtifactType::Json, "steps, loss, train_psnr, seconds, gaussians_updated, ..."),
        ]
    }
    fn environment(p: &FinetuneParams) -> Option<String> {
        Some(p.backend.environment())
    }
    fn check(p: &FinetuneParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine); they have no upper
        // bound for lr_scale (1e999 reads as infinity) and let NaN through.
        if !p.lr_scale.is_finite() {
            return Err(("lr_scale".into(), format!("lr_scale {} must be a finite number", p.lr_scale)));
        }
        if p.lambda.is_nan() {
            return Err(("lambda".into(), "lambda must be a number, not NaN".into()));
        }
        for (name, v) in [("texture_gs_weight", p.texture_gs_weight), ("nnfm_weight", p.nnfm_weight)] {
            if !v.is_finite() {
                return Err((name.into(), format!("{name} must be a finite number")));
            }
        }
        Ok(())
    }
    fn run(p: &FinetuneParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let splat = inputs.get::<Gaussians>("splat")?;
        let views = inputs.get::<Vec<View>>("views")?;
        match inputs.opt::<Vec<NamedImage>>("textures")? {
            Some(t) if !t.is_empty() => return run_textured(p, inputs, ctx),
            Some(_) => ctx.progress.log("`textures` is empty (no part was textured): the colour stage alone"),
            None => {}
        }
        let trainable = if p.edited_only {
            let parts = inputs
                .opt::<GaussianLabels>("gaussian_parts")?
                .context("edited_only needs the `gaussian_parts` input linked")?;
            let assignment = match inputs.opt::<serde_json::Value>("assignment")? {
                Some(a) => Some(Assignment::from_json(a, "input 'assignment'")?),
                None => None,
            };
            let t = edited_gaussians(parts, assignment.as_ref());
            if !t.iter().any(|&x| x) {
                ctx.progress.log("warning: no Gaussian belongs to an edited part; the splat stays as it is");
            }
            Some(t)
        } else {
            None
        };
        let r = finetune(splat, views, trainable.as_deref(), &options(p, p.backend.rasterizer()?), ctx.progress)?;
        ctx.progress.log(&format!(
            "{} steps, train PSNR {:.2} dB, {} Gaussians updated",
            r.metrics["steps"], r.metrics["train_psnr"], r.metrics["gaussians_updated"]
        ));
        Ok(Outputs::new().with("splat", r.splat).with("metrics", r.metrics))
    }
}

/// A `vgg` param as a path: absent or "" means the random conv bank.
pub fn vgg_path(vgg: &Option<InputPath>) -> Option<&std::path::Path> {
    vgg.as_ref().map(|v| v.0.as_path()).filter(|p| !p.as_os_str().is_empty())
}

fn options(p: &FinetuneParams, raster: AnyRasterizer) -> FinetuneOptions {
    FinetuneOptions {
        iters: p.iters,
        seed: p.seed,
        lambda: p.lambda,
        lr_scale: p.lr_scale,
        background: p.background.0,
        freeze_geometry: p.freeze_geometry,
        cache: p.cache,
        cache_limit_bytes: (p.cache_limit_mb as usize).saturating_mul(1 << 20),
        raster,
    }
}

fn run_textured(p: &FinetuneParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
    let splat = inputs.get::<Gaussians>("splat")?;
    let views = inputs.get::<Vec<View>>("views")?;
    let textures = inputs.get::<Vec<NamedImage>>("textures")?;
    let parts = inputs.opt::<Vec<LabelMap>>("parts")?.context("the texture stage needs the `parts` input linked")?;
    let assignment = inputs
        .opt::<serde_json::Value>("assignment")?
        .context("the texture stage needs the `assignment` input linked (which part has which texture)")?;
    let assignment = Assignment::from_json(assignment, "input 'assignment'")?;
    let gaussian_parts = inputs.opt::<GaussianLabels>("gaussian_parts")?;
    let edited = match gaussian_parts {
        Some(g) => Some(edited_gaussians(g, Some(&assignment))),
        None if p.edited_only => anyhow::bail!("edited_only needs the `gaussian_parts` input linked"),
        None => None,
    };
    let net = texture_net(vgg_path(&p.vgg), p.net_seed)?;
    ctx.progress.log(&format!("texture features: {}", net.label()));
    let edit = TextureEdit { textures, parts, assignment: &assignment, net, gaussian_parts };
    let tex = TextureOptions {
        texture_iters: p.texture_iters,
        gs_weight: p.texture_gs_weight,
        nnfm_weight: p.nnfm_weight,
        densify: p.densify_texture,
        max_new_gaussians: p.max_new_gaussians as usize,
        crop_margin: p.crop_margin,
        nnfm_color: p.nnfm_color,
        diffuse: p.texture_diffuse,
        start_at_mean: p.texture_start_mean,
    };
    let r = finetune_textured(
        splat,
        views,
        edited.as_deref(),
        p.edited_only,
        &options(p, p.backend.rasterizer()?),
        &tex,
        &edit,
        ctx.progress,
    )?;
    ctx.progress.log(&format!(
        "texture stage {} steps ({} s), colour stage {} steps ({} s), {} -> {} Gaussians",
        r.metrics["texture_stage"]["steps"],
        r.metrics["texture_stage"]["seconds"],
        r.metrics["color_stage"]["steps"],
        r.metrics["color_stage"]["seconds"],
        r.metrics["gaussians"],
        r.metrics["gaussians_after"]
    ));
    Ok(Outputs::new().with("splat", r.splat).with("metrics", r.metrics))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::artifact::NO_LABEL;
    use crate::edit::parts_scene::PartsScene;
    use crate::node::NoProgress;
    use crate::splat::SH_C0;
    use std::sync::Arc;

    /// The parts scene with part 1 recoloured to `rgb`, and views of that as targets.
    fn edited(rgb: [f32; 3]) -> (PartsScene, Vec<View>, GaussianLabels) {
        let s = PartsScene::new(3, 40);
        let mut target = s.splat.clone();
        for (i, &l) in s.truth.labels.iter().enumerate() {
            if l == 1 {
                for c in 0..3 {
                    target.sh[i * 3 + c] = (rgb[c] - 0.5) / SH_C0 as f32;
                }
            }
        }
        let views = s.views(&target);
        let labels = s.truth.labels.iter().map(|&l| if l == 1 { 0 } else { NO_LABEL }).collect();
        (s, views, GaussianLabels { count: 1, labels })
    }

    fn run(p: serde_json::Value, s: &PartsScene, views: &[View], parts: Option<&GaussianLabels>) -> Outputs {
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(s.splat.clone())));
        inputs.insert("views", Arc::new(Artifact::ViewSet(views.to_vec())));
        if let Some(g) = parts {
            inputs.insert("gaussian_parts", Arc::new(Artifact::GaussianLabels(g.clone())));
        }
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        Finetune::run(&serde_json::from_value(p).unwrap(), &inputs, &ctx).unwrap()
    }

    #[test]
    fn edited_only_moves_the_edited_part_and_keeps_every_other_gaussians_bytes() {
        let (s, views, parts) = edited([0.2, 0.3, 0.9]);
        let out =
            run(serde_json::json!({"iters": 300, "lr_scale": 8.0, "edited_only": true}), &s, &views, Some(&parts));
        let Artifact::Splat(g) = &out.map["splat"] else { panic!() };
        let Artifact::Json(m) = &out.map["metrics"] else { panic!() };
        assert_eq!(m["rasterizer"], "cached");
        for i in 0..g.len() {
            if parts.labels[i] == NO_LABEL {
                assert_eq!(g.sh[i * 3..i * 3 + 3], s.splat.sh[i * 3..i * 3 + 3], "Gaussian {i}");
            }
        }
        assert_eq!(g.means, s.splat.means);
        assert_eq!(g.opacity_logits, s.splat.opacity_logits);
        let part1 = parts.labels.iter().filter(|&&l| l == 0).count();
        let updated = m["gaussians_updated"].as_u64().unwrap() as usize;
        assert!(updated > part1 / 2 && updated <= part1, "{updated} of {part1}");
        assert!(m["train_psnr"].as_f64().unwrap() > 28.0, "{m}");
    }

    #[test]
    fn cached_and_full_rasterisers_train_alike() {
        let (s, views, _) = edited([0.9, 0.6, 0.1]);
        let cached = run(serde_json::json!({"iters": 60, "lr_scale": 4.0}), &s, &views, None);
        let full = run(serde_json::json!({"iters": 60, "lr_scale": 4.0, "cache": false}), &s, &views, None);
        let (Artifact::Json(a), Artifact::Json(b)) = (&cached.map["metrics"], &full.map["metrics"]) else { panic!() };
        assert_eq!((a["rasterizer"].as_str(), b["rasterizer"].as_str()), (Some("cached"), Some("full")));
        let (la, lb) = (a["loss"].as_f64().unwrap(), b["loss"].as_f64().unwrap());
        assert!((la - lb).abs() < 1e-3 * lb.max(1e-3) + 1e-5, "loss {la} vs {lb}");
        let (Artifact::Splat(ga), Artifact::Splat(gb)) = (&cached.map["splat"], &full.map["splat"]) else { panic!() };
        let d = ga.sh.iter().zip(&gb.sh).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(d < 1e-2, "SH differ by {d}");
        // The whole-splat run moved Gaussians outside the edited part too (nothing masks them).
        assert!(a["gaussians_updated"].as_u64().unwrap() > 200, "{a}");
    }

    #[test]
    fn edited_only_without_parts_is_an_error() {
        let (s, views, _) = edited([0.9, 0.6, 0.1]);
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(s.splat.clone())));
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let p: FinetuneParams = serde_json::from_value(serde_json::json!({"edited_only": true})).unwrap();
        let err = Finetune::run(&p, &inputs, &ctx).unwrap_err().to_string();
        assert!(err.contains("gaussian_parts"), "{err}");
    }
}
