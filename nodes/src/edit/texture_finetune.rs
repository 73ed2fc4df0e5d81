//! The texture edit's two-stage fine-tune (ICE-G after ARF):
//!
//! 1. Texture stage, `texture_iters` steps: L = L_NNFM + 0.5 L_GS. L_GS compares the render
//!    with the reformed view (textures pasted into the target parts) inside the edit and with
//!    the original splat's render outside it (unedited parts are pinned). L_NNFM is summed over
//!    the view's textured parts: the render cropped to the part's box, only the part's pixels
//!    weighted, against that part's texture's features (only its source pixels).
//!    Geometry is frozen (blend weights replayed) unless `densify` is on: then the edited
//!    Gaussians' geometry trains and INRIA density control clones, splits and prunes inside
//!    the edited parts only (no opacity reset: the unedited scene must keep its look).
//! 2. Colour stage, `iters` steps, geometry frozen: L_GS on the texture stage's renders with
//!    each textured part's hue and saturation statistics moved onto the reformed views'
//!    ([`crate::edit::hs_correct`] says why that and not a per-pixel copy); colour-edited parts
//!    keep the recoloured views as targets; unedited pixels the original renders.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use serde_json::json;

use crate::artifact::{GaussianLabels, Image, LabelMap, NO_LABEL, NamedImage, View};
use crate::camera::Camera;
use crate::edit::finetune::FinetuneOptions;
use crate::edit::finetune_cache::CachedColorRaster;
use crate::edit::hs_correct::{HsCorrection, HsStats};
use crate::edit::matching::{Assignment, Entry};
use crate::node::Progress;
use crate::raster::backend::AnyRasterizer;
use crate::raster::{Rasterizer, RenderSettings};
use crate::splat::{Gaussians, SH_C0};
use crate::train::adam::Group;
use crate::train::densify::DensifyConfig;
use crate::train::loss::{GsLoss, ImageLoss};
use crate::train::session::rgb_target;
use crate::train::trainer::{self, TrainConfig, TrainSummary, TrainView, ViewLoss};
use crate::vision::nnfm::{NnfmTarget, nnfm_loss_grad, texture_mean};
use crate::vision::texture_net::TextureNet;

#[derive(Clone, Debug, PartialEq)]
pub struct TextureOptions {
    pub texture_iters: u64,
    /// Weight of L_GS in the texture stage (the paper: 0.5).
    pub gs_weight: f64,
    pub nnfm_weight: f64,
    /// Density control inside the edited parts during the texture stage.
    pub densify: bool,
    /// At most this many Gaussians may be added by density control.
    pub max_new_gaussians: usize,
    /// Pixels added around each part's box before cropping (context for the features).
    pub crop_margin: u32,
    /// What NNFM sees and moves.
    pub nnfm_color: NnfmColor,
    /// Retextured Gaussians become diffuse: their view-dependent SH bands are zeroed and
    /// frozen, so a texture baked from a few views cannot turn into a sheen that changes
    /// colour with the viewpoint.
    pub diffuse: bool,
    /// Retextured Gaussians start at their texture's mean colour. Starting from the old
    /// colour (lego's black tracks given stone), L_GS on a few views reaches the targets with
    /// stacked Gaussians of extreme colours that only blend right in those views: purple and
    /// green from the held-out ones (hue error 20.8 -> 4.1 deg with this on).
    pub start_at_mean: bool,
}

/// What the texture stage's NNFM term sees of the render and the texture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum NnfmColor {
    /// Luminance only, its gradient applied equally to R, G and B: NNFM shapes the pattern's
    /// light and dark and never the hue, which L_GS takes from the reformed views. Nearest
    /// features pulled from anywhere in the texture otherwise scatter its colours as confetti.
    #[default]
    Luma,
    /// The RGB render, as ARF does.
    Rgb,
}

/// Rec. 601 luma of an RGB(A) image, as a grey RGB(A) image (alpha kept).
pub fn luma_image(img: &Image) -> Image {
    let ch = img.channels as usize;
    let mut out = img.clone();
    for px in out.data.chunks_exact_mut(ch) {
        let y = 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2];
        px[..3].fill(y);
    }
    out
}

/// A textured part of one view: its box and the part's pixel weights inside it.
#[derive(Clone, Debug)]
pub struct Crop {
    pub x0: usize,
    pub y0: usize,
    pub w: usize,
    pub h: usize,
    /// w*h weights (1 on the part's pixels).
    pub mask: Vec<f32>,
    /// Index into the textures.
    pub texture: usize,
    pub part: u32,
}

/// Which part gets which texture: the assignment's entries carrying `texture`.
pub struct TextureEdit<'a> {
    pub textures: &'a [NamedImage],
    /// One part map per view, named like it.
    pub parts: &'a [LabelMap],
    pub assignment: &'a Assignment,
    pub net: Arc<dyn TextureNet>,
    /// The scene's part per Gaussian: retextured Gaussians start at their texture's mean
    /// colour when given (and `TextureOptions::start_at_mean`).
    pub gaussian_parts: Option<&'a GaussianLabels>,
}

impl TextureEdit<'_> {
    /// The texture index of part `part` in view `view`, if it is textured.
    fn texture_of(&self, view: &str, part: u32) -> Result<Option<usize>> {
        self.texture_index(self.assignment.lookup(view, part), part)
    }

    /// The texture of part `part` of the whole scene (an entry with no view), if it is textured.
    fn scene_texture_of(&self, part: u32) -> Result<Option<usize>> {
        self.texture_index(self.assignment.entries.iter().find(|e| e.view.is_none() && e.part == part), part)
    }

    /// Where `entry`'s texture is in `textures` (None: no entry, or a colour entry).
    fn texture_index(&self, entry: Option<&Entry>, part: u32) -> Result<Option<usize>> {
        let Some(name) = entry.and_then(|e| e.texture.as_deref()) else {
            return Ok(None);
        };
        let i = self.textures.iter().position(|t| t.name == name).with_context(|| {
            let have: Vec<&str> = self.textures.iter().map(|t| t.name.as_str()).collect();
            format!(
                "the assignment gives part {part} texture '{name}', which `textures` lacks (it has {})",
                have.join(", ")
            )
        })?;
        Ok(Some(i))
    }

    pub fn part_map(&self, view: &str) -> Result<&LabelMap> {
        self.parts.iter().find(|m| m.name == view).with_context(|| {
            let few: Vec<&str> = self.parts.iter().take(5).map(|m| m.name.as_str()).collect();
            format!("no part map named '{view}' in `parts` (it has {})", few.join(", "))
        })
    }

    /// Per label of `map`, its texture (None: not textured).
    fn textured_labels(&self, view: &str, map: &LabelMap) -> Result<Vec<Option<usize>>> {
        (0..map.count).map(|l| self.texture_of(view, l)).collect()
    }

    /// The textured parts of a view, cropped to their boxes grown by `margin` pixels.
    pub fn crops(&self, view: &str, margin: u32) -> Result<Vec<Crop>> {
        let map = self.part_map(view)?;
        let tex = self.textured_labels(view, map)?;
        let (w, h) = (map.width as usize, map.height as usize);
        let mut out = Vec::new();
        for (l, t) in tex.iter().enumerate() {
            let Some(t) = *t else { continue };
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for (i, _) in map.data.iter().enumerate().filter(|(_, v)| **v == l as u32) {
                let (x, y) = (i % w, i / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
            if x0 == usize::MAX {
                continue; // not in this view
            }
            let m = margin as usize;
            let (x0, y0, x1, y1) =
                (x0.saturating_sub(m), y0.saturating_sub(m), (x1 + m).min(w - 1), (y1 + m).min(h - 1));
            let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
            let mut mask = vec![0.0f32; cw * ch];
            for y in 0..ch {
                for x in 0..cw {
                    if map.data[(y0 + y) * w + x0 + x] == l as u32 {
                        mask[y * cw + x] = 1.0;
                    }
                }
            }
            out.push(Crop { x0, y0, w: cw, h: ch, mask, texture: t, part: l as u32 });
        }
        Ok(out)
    }
}

/// The RGB pixels of `rgb` (h*w*3 of width `width`) inside `c`.
pub fn crop_rgb(rgb: &[f32], width: usize, c: &Crop) -> Image {
    let mut data = Vec::with_capacity(c.w * c.h * 3);
    for y in 0..c.h {
        let row = ((c.y0 + y) * width + c.x0) * 3;
        data.extend(rgb[row..row + c.w * 3].iter().map(|v| v.clamp(0.0, 1.0)));
    }
    Image { width: c.w as u32, height: c.h as u32, channels: 3, data }
}

/// L_NNFM over each view's crops plus `gs_weight` L_GS on the whole view.
struct TextureLoss<'a> {
    gs: GsLoss,
    gs_weight: f64,
    nnfm_weight: f64,
    crops: &'a [Vec<Crop>],
    widths: Vec<usize>,
    net: &'a dyn TextureNet,
    targets: &'a [NnfmTarget],
    color: NnfmColor,
}

impl ViewLoss for TextureLoss<'_> {
    fn eval(&self, view: usize, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        let (gs, mut grad) = self.gs.eval(rendered, target, mask)?;
        let k = self.gs_weight as f32;
        grad.iter_mut().for_each(|g| *g *= k);
        let mut loss = self.gs_weight * gs;
        let width = self.widths[view];
        for c in &self.crops[view] {
            let img = crop_rgb(rendered, width, c);
            let (l, mut g) = match self.color {
                NnfmColor::Rgb => nnfm_loss_grad(self.net, &self.targets[c.texture], &img, Some(&c.mask))?,
                NnfmColor::Luma => {
                    nnfm_loss_grad(self.net, &self.targets[c.texture], &luma_image(&img), Some(&c.mask))?
                }
            };
            if self.color == NnfmColor::Luma {
                // dL/dY = the sum over the grey input's channels, spread evenly over R, G, B.
                for px in g.chunks_exact_mut(3) {
                    px.fill((px[0] + px[1] + px[2]) / 3.0);
                }
            }
            loss += self.nnfm_weight * l;
            let kn = self.nnfm_weight as f32;
            for y in 0..c.h {
                let row = ((c.y0 + y) * width + c.x0) * 3;
                for (d, s) in grad[row..row + c.w * 3].iter_mut().zip(&g[y * c.w * 3..(y + 1) * c.w * 3]) {
                    *d += kn * s;
                }
            }
        }
        Ok((loss, grad))
    }
}

fn render_rgb(raster: &AnyRasterizer, g: &Gaussians<f32>, camera: &Camera, background: [f32; 3]) -> Vec<f32> {
    let rs = RenderSettings { background: background.map(f64::from), active_sh_degree: None };
    raster.forward(g, camera, &rs, None).0.color
}

/// Edit weight of each pixel (first channel of the view's mask; 1 everywhere without one).
fn edit_weights(view: &View, pixels: usize) -> Vec<f32> {
    match &view.mask {
        Some(m) => (0..pixels).map(|i| m.data[i * m.channels as usize].clamp(0.0, 1.0)).collect(),
        None => vec![1.0; pixels],
    }
}

/// (1 - w) * pinned + w * edited, per pixel.
fn blend(pinned: &[f32], edited: &[f32], w: &[f32]) -> Vec<f32> {
    pinned.iter().zip(edited).enumerate().map(|(i, (&p, &e))| p + w[i / 3] * (e - p)).collect()
}

fn train_config(opts: &FinetuneOptions, iters: u64, extent: f64) -> TrainConfig {
    let mut cfg = TrainConfig::new(iters, opts.seed, extent);
    cfg.adam.lr = cfg.adam.lr.scaled(opts.lr_scale);
    cfg.background = opts.background.map(f64::from);
    // A trained splat renders all its SH bands from the first step.
    cfg.sh_degree_interval = 0;
    cfg
}

fn run_stage<R: Rasterizer<f32>>(
    raster: &R,
    g: &mut Gaussians<f32>,
    views: &[TrainView],
    loss: &dyn ViewLoss,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<(TrainSummary, Option<Vec<bool>>, f64)> {
    let t = Instant::now();
    let (s, trainable) = trainer::train_views(raster, g, views, loss, cfg, progress)?;
    Ok((s, trainable, t.elapsed().as_secs_f64()))
}

fn stage_json(s: &TrainSummary, seconds: f64, how: &str) -> serde_json::Value {
    json!({
        "steps": s.steps,
        "loss": s.loss_ema,
        "train_psnr": s.train_psnr,
        "seconds": seconds,
        "ms_per_step": 1000.0 * seconds / s.steps.max(1) as f64,
        "rasterizer": how,
        "gaussians": s.gaussians,
        "cloned": s.cloned,
        "split": s.split,
        "pruned": s.pruned,
    })
}

pub struct TexturedResult {
    pub splat: Gaussians<f32>,
    pub metrics: serde_json::Value,
}

#[allow(clippy::too_many_arguments)]
/// Both stages. `edited`: the Gaussians of edited parts (trained alone when `trainable` is
/// on, and the region density control may grow).
pub fn finetune_textured(
    splat: &Gaussians<f32>,
    views: &[View],
    edited: Option<&[bool]>,
    edited_only: bool,
    opts: &FinetuneOptions,
    tex_opts: &TextureOptions,
    edit: &TextureEdit,
    progress: &dyn Progress,
) -> Result<TexturedResult> {
    ensure!(!splat.is_empty(), "the splat has no Gaussians to fine-tune");
    ensure!(!views.is_empty(), "the view set is empty");
    ensure!(!edit.textures.is_empty(), "input `textures` holds no image");
    if let Some(t) = edited {
        ensure!(t.len() == splat.len(), "{} part labels for a splat of {} Gaussians", t.len(), splat.len());
    }
    ensure!(
        !tex_opts.densify || edited.is_some(),
        "densify_texture grows only the edited parts: link `gaussian_parts`"
    );
    let started = Instant::now();
    let bg = opts.background;
    let net = edit.net.as_ref();
    let targets: Vec<NnfmTarget> = edit
        .textures
        .iter()
        .map(|t| {
            let image = match tex_opts.nnfm_color {
                NnfmColor::Luma => luma_image(&t.image),
                NnfmColor::Rgb => t.image.clone(),
            };
            NnfmTarget::new(net, &image).with_context(|| format!("texture '{}'", t.name))
        })
        .collect::<Result<_>>()?;
    let crops: Vec<Vec<Crop>> =
        views.iter().map(|v| edit.crops(&v.name, tex_opts.crop_margin)).collect::<Result<_>>()?;
    let crop_count: usize = crops.iter().map(Vec::len).sum();
    if crop_count == 0 {
        progress.log("warning: no textured part is seen in any view; the texture stage only pins the scene");
    }
    let pixels: Vec<usize> = views.iter().map(|v| v.camera.width as usize * v.camera.height as usize).collect();
    let weights: Vec<Vec<f32>> = views.iter().zip(&pixels).map(|(v, &n)| edit_weights(v, n)).collect();
    let original: Vec<Vec<f32>> = views.iter().map(|v| render_rgb(&opts.raster, splat, &v.camera, bg)).collect();
    let edited_rgb: Vec<Image> = views.iter().map(|v| rgb_target(v, bg)).collect::<Result<_>>()?;
    let texture_targets: Vec<Image> = edited_rgb
        .iter()
        .zip(&original)
        .zip(&weights)
        .map(|((e, o), w)| Image { data: blend(o, &e.data, w), ..e.clone() })
        .collect();
    let extent = trainer::scene_extent(views.iter().map(|v| &v.camera));
    let setup = started.elapsed().as_secs_f64();

    // Stage 1: texture.
    let mut g = splat.clone();
    if tex_opts.diffuse {
        make_diffuse(&mut g, edited);
    }
    if let Some(gp) = edit.gaussian_parts.filter(|_| tex_opts.start_at_mean) {
        start_at_texture_mean(&mut g, gp, edit)?;
    }
    let mut cfg = train_config(opts, tex_opts.texture_iters, extent);
    let train_only = if edited_only || tex_opts.densify { edited.map(<[bool]>::to_vec) } else { None };
    cfg.trainable = train_only.clone();
    let frozen = opts.freeze_geometry && !tex_opts.densify;
    if frozen {
        cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity];
    }
    if tex_opts.diffuse {
        cfg.adam.frozen.push(Group::ShRest);
    }
    if !frozen {
        cfg.densify = Some(DensifyConfig {
            from_step: (tex_opts.texture_iters / 10).max(50),
            until_step: u64::MAX,
            interval: 100,
            opacity_reset_interval: 0,
            max_gaussians: splat.len() + tex_opts.max_new_gaussians,
            ..Default::default()
        });
    }
    let tviews: Vec<TrainView> = views
        .iter()
        .zip(&texture_targets)
        .map(|(v, t)| TrainView { camera: &v.camera, target: t, mask: None, alpha: None })
        .collect();
    let loss = TextureLoss {
        gs: GsLoss { lambda: opts.lambda },
        gs_weight: tex_opts.gs_weight,
        nnfm_weight: tex_opts.nnfm_weight,
        crops: &crops,
        widths: views.iter().map(|v| v.camera.width as usize).collect(),
        net,
        targets: &targets,
        color: tex_opts.nnfm_color,
    };
    let cams: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
    // The blend-weight cache replays CPU weights: only with the CPU rasteriser.
    let cpu = matches!(opts.raster, AnyRasterizer::Cpu(_));
    let (tex_summary, grown, tex_s, tex_how) = if tex_opts.texture_iters == 0 {
        (TrainSummary { gaussians: g.len(), ..Default::default() }, train_only, 0.0, "none")
    } else if frozen && opts.cache && cpu {
        let c = CachedColorRaster::build(&g, &cams, opts.cache_limit_bytes)?;
        let (s, t, secs) = run_stage(&c, &mut g, &tviews, &loss, &cfg, progress)?;
        (s, t, secs, "cached")
    } else {
        let (s, t, secs) = run_stage(&opts.raster, &mut g, &tviews, &loss, &cfg, progress)?;
        (s, t, secs, if cpu { "full" } else { "gpu" })
    };

    // Stage 2: colour, on hue/saturation-corrected texture-stage renders.
    let t2 = Instant::now();
    let renders: Vec<Vec<f32>> = views.iter().map(|v| render_rgb(&opts.raster, &g, &v.camera, bg)).collect();
    let mut stats: std::collections::BTreeMap<u32, (HsStats, HsStats)> = Default::default();
    let mut labelled: Vec<Vec<bool>> = Vec::with_capacity(views.len());
    for (vi, v) in views.iter().enumerate() {
        let map = edit.part_map(&v.name)?;
        let tex = edit.textured_labels(&v.name, map)?;
        let mut in_texture = vec![false; pixels[vi]];
        for (i, &l) in map.data.iter().enumerate() {
            if l == NO_LABEL || tex[l as usize].is_none() {
                continue;
            }
            in_texture[i] = true;
            if weights[vi][i] >= 0.5 {
                let e = stats.entry(l).or_default();
                let px = |d: &[f32]| [d[i * 3], d[i * 3 + 1], d[i * 3 + 2]];
                e.0.add(px(&renders[vi]));
                e.1.add(px(&edited_rgb[vi].data));
            }
        }
        labelled.push(in_texture);
    }
    let corrections: std::collections::BTreeMap<u32, HsCorrection> =
        stats.iter().map(|(&l, (r, t))| (l, HsCorrection::between(r, t))).collect();
    let color_targets: Vec<Image> = views
        .iter()
        .enumerate()
        .map(|(vi, v)| {
            let map = edit.part_map(&v.name)?;
            let mut x = edited_rgb[vi].data.clone();
            for (i, _) in labelled[vi].iter().enumerate().filter(|(_, t)| **t) {
                let c = corrections.get(&map.data[i]).copied().unwrap_or(HsCorrection::IDENTITY);
                let r = &renders[vi][i * 3..i * 3 + 3];
                x[i * 3..i * 3 + 3].copy_from_slice(&c.apply([r[0], r[1], r[2]]));
            }
            Ok(Image { data: blend(&original[vi], &x, &weights[vi]), ..edited_rgb[vi].clone() })
        })
        .collect::<Result<_>>()?;
    let cviews: Vec<TrainView> = views
        .iter()
        .zip(&color_targets)
        .map(|(v, t)| TrainView { camera: &v.camera, target: t, mask: None, alpha: None })
        .collect();
    let mut cfg = train_config(opts, opts.iters, extent);
    cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity];
    if tex_opts.diffuse {
        cfg.adam.frozen.push(Group::ShRest);
    }
    cfg.trainable = if edited_only { grown.clone() } else { None };
    let gs = GsLoss { lambda: opts.lambda };
    let plain = PlainLoss(&gs);
    let cams: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
    let color_setup = t2.elapsed().as_secs_f64();
    let (col_summary, col_s, col_how) = if opts.cache && cpu {
        let c = CachedColorRaster::build(&g, &cams, opts.cache_limit_bytes)?;
        let (s, _, secs) = run_stage(&c, &mut g, &cviews, &plain, &cfg, progress)?;
        (s, secs, "cached")
    } else {
        let (s, _, secs) = run_stage(&opts.raster, &mut g, &cviews, &plain, &cfg, progress)?;
        (s, secs, if cpu { "full" } else { "gpu" })
    };
    let mut tex_json = stage_json(&tex_summary, tex_s, tex_how);
    tex_json["gaussians_before"] = json!(splat.len());
    tex_json["crops"] = json!(crop_count);
    tex_json["densify"] = json!(tex_opts.densify);
    tex_json["net"] = json!(net.label());
    tex_json["nnfm_color"] = json!(tex_opts.nnfm_color);
    let mut col_json = stage_json(&col_summary, col_s, col_how);
    col_json["setup_seconds"] = json!(color_setup);
    let metrics = json!({
        "steps": tex_summary.steps + col_summary.steps,
        "loss": col_summary.loss_ema,
        "train_psnr": col_summary.train_psnr,
        "seconds": started.elapsed().as_secs_f64(),
        "setup_seconds": setup,
        "gaussians": splat.len(),
        "gaussians_after": g.len(),
        "gaussians_trainable": grown.as_ref().map_or(g.len(), |t| t.iter().filter(|&&x| x).count()),
        "views": views.len(),
        "textures": edit.textures.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
        "texture_stage": tex_json,
        "color_stage": col_json,
    });
    Ok(TexturedResult { splat: g, metrics })
}

/// Zeroes SH bands 1..3 of the edited Gaussians (every Gaussian without a part list).
fn make_diffuse(g: &mut Gaussians<f32>, edited: Option<&[bool]>) {
    let k = g.coeffs_per_channel();
    for i in 0..g.len() {
        if edited.is_none_or(|e| e[i]) {
            g.sh[(i * k + 1) * 3..(i + 1) * k * 3].fill(0.0);
        }
    }
}

/// Sets each Gaussian of a scene-wide textured part (an entry with no view) to its texture's
/// mean colour (alpha >= 0.5 pixels), keeping its other SH bands.
fn start_at_texture_mean(g: &mut Gaussians<f32>, parts: &GaussianLabels, edit: &TextureEdit) -> Result<()> {
    ensure!(parts.labels.len() == g.len(), "{} part labels for a splat of {} Gaussians", parts.labels.len(), g.len());
    let means: Vec<[f32; 3]> = edit
        .textures
        .iter()
        .map(|t| texture_mean(&t.image).with_context(|| format!("texture '{}'", t.name)))
        .collect::<Result<_>>()?;
    let texture_of_label: Vec<Option<usize>> =
        (0..parts.count).map(|l| edit.scene_texture_of(l)).collect::<Result<_>>()?;
    let k = g.coeffs_per_channel();
    for (i, &l) in parts.labels.iter().enumerate() {
        if let Some(&Some(t)) = texture_of_label.get(l as usize) {
            for (dc, m) in g.sh[i * k * 3..i * k * 3 + 3].iter_mut().zip(means[t]) {
                *dc = (m - 0.5) / SH_C0 as f32;
            }
        }
    }
    Ok(())
}

/// Plain L_GS in the colour stage.
struct PlainLoss<'a>(&'a GsLoss);

impl ViewLoss for PlainLoss<'_> {
    fn eval(&self, _: usize, rendered: &[f32], target: &Image, mask: Option<&Image>) -> Result<(f64, Vec<f32>)> {
        self.0.eval(rendered, target, mask)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::demo_scene::{DemoOptions, TABLE, build};
    use crate::edit::part_render::render_parts;
    use crate::imaging::procedural::bricks;
    use crate::node::NoProgress;
    use crate::vision::nnfm::nnfm_distance;
    use crate::vision::random_bank::random_bank;

    /// The demo scene's table with bricks pasted into it (plain tiling: the reformer is
    /// another node's business), its part maps, and the assignment naming the texture.
    struct Setup {
        splat: Gaussians,
        edited: Vec<bool>,
        views: Vec<View>,
        parts: Vec<LabelMap>,
        textures: Vec<NamedImage>,
        assignment: Assignment,
    }

    fn setup() -> Setup {
        let s = build(&DemoOptions { views: 6, width: 96, height: 72, style_width: 16, style_height: 16, seed: 0 })
            .unwrap();
        let texture = bricks(32, 32, 16, 8, 3);
        let mut parts = Vec::new();
        let views: Vec<View> = s
            .views
            .iter()
            .map(|v| {
                let map = render_parts(&s.splat, &s.truth.labels, s.truth.count, &v.camera).label_map(&v.name, 0.5);
                let map = LabelMap {
                    count: 1,
                    data: map.data.iter().map(|&l| if l == TABLE { 0 } else { NO_LABEL }).collect(),
                    ..map
                };
                let mut img = rgb_target(v, [0.0; 3]).unwrap();
                let mut mask = Image::new(img.width, img.height, 1);
                let w = img.width as usize;
                for (i, _) in map.data.iter().enumerate().filter(|(_, l)| **l == 0) {
                    let t = ((i / w) % 32 * 32 + (i % w) % 32) * 3;
                    img.data[i * 3..i * 3 + 3].copy_from_slice(&texture.data[t..t + 3]);
                    mask.data[i] = 1.0;
                }
                parts.push(map);
                View { image: Some(img), mask: Some(mask), ..v.clone() }
            })
            .collect();
        let entry = Entry {
            view: None,
            part: 0,
            style_part: 0,
            cost: 0.0,
            hue: 10.0,
            saturation: 0.6,
            source: None,
            texture: Some("bricks".into()),
        };
        Setup {
            edited: s.truth.labels.iter().map(|&l| l == TABLE).collect(),
            splat: s.splat,
            views,
            parts,
            textures: vec![NamedImage { name: "bricks".into(), image: texture }],
            assignment: Assignment { style: "texture".into(), entries: vec![entry], warnings: vec![] },
        }
    }

    fn opts(iters: u64) -> FinetuneOptions {
        FinetuneOptions {
            iters,
            seed: 0,
            lambda: 0.2,
            lr_scale: 4.0,
            background: [0.0; 3],
            freeze_geometry: true,
            cache: true,
            cache_limit_bytes: usize::MAX,
            raster: AnyRasterizer::CPU,
        }
    }

    fn tex_opts(iters: u64, densify: bool) -> TextureOptions {
        TextureOptions {
            texture_iters: iters,
            gs_weight: 0.5,
            nnfm_weight: 1.0,
            densify,
            max_new_gaussians: 2000,
            crop_margin: 4,
            nnfm_color: NnfmColor::default(),
            diffuse: true,
            start_at_mean: true,
        }
    }

    /// The setup's texture edit, with the random bank.
    fn texture_edit<'a>(s: &'a Setup, gaussian_parts: Option<&'a GaussianLabels>) -> TextureEdit<'a> {
        TextureEdit {
            textures: &s.textures,
            parts: &s.parts,
            assignment: &s.assignment,
            net: Arc::new(random_bank(0)),
            gaussian_parts,
        }
    }

    /// Mean NNFM distance of the table crops of every view's render of `g`, on what `color`
    /// makes NNFM see.
    fn table_nnfm(s: &Setup, edit: &TextureEdit, g: &Gaussians, color: NnfmColor) -> f64 {
        let seen = |img: &Image| if color == NnfmColor::Luma { luma_image(img) } else { img.clone() };
        let target = NnfmTarget::new(edit.net.as_ref(), &seen(&s.textures[0].image)).unwrap();
        let mut sum = 0.0;
        for v in &s.views {
            let rgb = render_rgb(&AnyRasterizer::CPU, g, &v.camera, [0.0; 3]);
            let c = &edit.crops(&v.name, 4).unwrap()[0];
            let crop = seen(&crop_rgb(&rgb, v.camera.width as usize, c));
            sum += nnfm_distance(edit.net.as_ref(), &target, &crop, Some(&c.mask)).unwrap();
        }
        sum / s.views.len() as f64
    }

    #[test]
    fn the_staged_trainer_lowers_nnfm_and_keeps_the_rest_of_the_scene() {
        let s = setup();
        let edit = texture_edit(&s, None);
        let run = |color: NnfmColor| {
            finetune_textured(
                &s.splat,
                &s.views,
                Some(&s.edited),
                true,
                &opts(20),
                &TextureOptions { nnfm_color: color, ..tex_opts(80, false) },
                &edit,
                &NoProgress,
            )
            .unwrap()
        };
        // Each colour mode lowers the NNFM distance it optimises.
        for color in [NnfmColor::Rgb, NnfmColor::Luma] {
            let g = run(color).splat;
            let (before, after) = (table_nnfm(&s, &edit, &s.splat, color), table_nnfm(&s, &edit, &g, color));
            assert!(after < 0.95 * before, "{color:?} NNFM {before:.4} -> {after:.4}");
        }
        let r = run(NnfmColor::default());

        // Unedited Gaussians keep their bytes (edited_only), so their renders stay.
        let k = s.splat.coeffs_per_channel() * 3;
        for (i, _) in s.edited.iter().enumerate().filter(|(_, e)| !**e) {
            assert_eq!(r.splat.sh[i * k..(i + 1) * k], s.splat.sh[i * k..(i + 1) * k], "Gaussian {i}");
        }
        let m = &r.metrics;
        assert_eq!(m["texture_stage"]["steps"], 80);
        assert_eq!(m["color_stage"]["steps"], 20);
        assert_eq!(m["texture_stage"]["crops"], s.views.len());
        assert_eq!(m["gaussians_after"], s.splat.len());
        // Deterministic.
        let again = run(NnfmColor::default());
        assert_eq!(again.splat, r.splat);
    }

    #[test]
    fn retextured_gaussians_become_diffuse_and_the_rest_keep_their_bands() {
        let mut s = setup();
        // Give the scene SH degree 1 with some view-dependent colour everywhere.
        let k0 = s.splat.coeffs_per_channel();
        let mut sh = Vec::with_capacity(s.splat.len() * 12);
        for i in 0..s.splat.len() {
            sh.extend_from_slice(&s.splat.sh[i * k0 * 3..i * k0 * 3 + 3]);
            sh.extend(std::iter::repeat_n(0.1f32, 9));
        }
        s.splat.sh = sh;
        s.splat.sh_degree = 1;
        let edit = texture_edit(&s, None);
        let run = |diffuse: bool| {
            let t = TextureOptions { diffuse, ..tex_opts(10, false) };
            finetune_textured(&s.splat, &s.views, Some(&s.edited), true, &opts(5), &t, &edit, &NoProgress)
                .unwrap()
                .splat
        };
        let g = run(true);
        for (i, &e) in s.edited.iter().enumerate() {
            let rest = &g.sh[i * 12 + 3..(i + 1) * 12];
            if e {
                assert!(rest.iter().all(|&v| v == 0.0), "edited Gaussian {i} keeps bands {rest:?}");
            } else {
                assert!(rest.iter().all(|&v| v == 0.1), "unedited Gaussian {i} lost its bands");
            }
        }
        // Without `diffuse`, the edited bands train.
        let g = run(false);
        assert!(
            s.edited.iter().enumerate().any(|(i, &e)| e && g.sh[i * 12 + 3..(i + 1) * 12].iter().any(|&v| v != 0.1))
        );
    }

    #[test]
    fn retextured_gaussians_start_at_their_textures_mean_colour() {
        let s = setup();
        let labels =
            GaussianLabels { count: 1, labels: s.edited.iter().map(|&e| if e { 0 } else { NO_LABEL }).collect() };
        let edit = texture_edit(&s, Some(&labels));
        let mut g = s.splat.clone();
        start_at_texture_mean(&mut g, &labels, &edit).unwrap();
        let img = &s.textures[0].image;
        let ch = img.channels as usize;
        let n = (img.data.len() / ch) as f32;
        let mean: Vec<f32> = (0..3).map(|c| img.data.chunks_exact(ch).map(|p| p[c]).sum::<f32>() / n).collect();
        let k = g.coeffs_per_channel() * 3;
        for (i, &e) in s.edited.iter().enumerate() {
            let dc = &g.sh[i * k..i * k + 3];
            if e {
                for c in 0..3 {
                    assert!((0.5 + SH_C0 as f32 * dc[c] - mean[c]).abs() < 1e-4, "Gaussian {i}");
                }
            } else {
                assert_eq!(dc, &s.splat.sh[i * k..i * k + 3], "unedited Gaussian {i} moved");
            }
        }
    }

    #[test]
    fn densifying_grows_only_the_edited_part() {
        let s = setup();
        let edit = texture_edit(&s, None);
        let r = finetune_textured(
            &s.splat,
            &s.views,
            Some(&s.edited),
            true,
            &opts(10),
            // One density-control step, at 100 (the last 100 steps settle).
            &tex_opts(200, true),
            &edit,
            &NoProgress,
        )
        .unwrap();
        let n = s.splat.len();
        let added = r.splat.len() as i64 - n as i64;
        let tex = &r.metrics["texture_stage"];
        assert!(tex["cloned"].as_u64().unwrap() + tex["split"].as_u64().unwrap() > 0, "{tex}");
        assert!(added <= 2000, "{added}");
        // The unedited Gaussians come first in their original order and keep their bytes.
        let unedited: Vec<usize> = (0..n).filter(|&i| !s.edited[i]).collect();
        let kept: Vec<[f32; 3]> = unedited.iter().map(|&i| s.splat.means[i]).collect();
        let found = r.splat.means.iter().filter(|m| kept.contains(m)).count();
        assert!(found >= kept.len(), "{found} of {} unedited Gaussians kept", kept.len());
    }

    #[test]
    fn a_texture_the_textures_lack_is_named() {
        let s = setup();
        let mut a = s.assignment.clone();
        a.entries[0].texture = Some("wood".into());
        let edit = TextureEdit {
            textures: &s.textures,
            parts: &s.parts,
            assignment: &a,
            net: Arc::new(random_bank(0)),
            gaussian_parts: None,
        };
        let err = finetune_textured(&s.splat, &s.views, None, false, &opts(1), &tex_opts(1, false), &edit, &NoProgress)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("'wood'") && err.contains("bricks"), "{err}");
    }
}
