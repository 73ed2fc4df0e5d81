//! How well a texture edit took, on held-out cameras: for every textured part seen in a
//! held-out view (pixels the original's lifted part owns, as in [`crate::edit::metrics`]),
//! the render is cropped to the part's box grown by `margin` pixels and, with the part's
//! pixels as the mask, scored against the part's texture:
//!
//! - `texture_nnfm_before` / `texture_nnfm_after`: NNFM distance (mean over the part's feature
//!   cells of 1 - cos to the nearest texture feature, averaged over relu3_1..3) of the original
//!   and the edited splat's render; lower is closer to the texture.
//! - `texture_gram_after`: relative Gram-matrix distance of the edited render (style distance).
//!
//! Each is the mean over (view, part) pairs with at least one feature cell under the mask;
//! `texture_views` counts the pairs. Null when no pair qualifies.

use anyhow::{Context, Result, ensure};
use serde_json::{Value, json};

use crate::artifact::{GaussianLabels, NO_LABEL, NamedImage, View};
use crate::edit::metrics::MIN_ALPHA;
use crate::edit::part_render::render_parts;
use crate::edit::texture_finetune::{Crop, crop_rgb};
use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use crate::splat::Gaussians;
use crate::vision::gram::gram_distance;
use crate::vision::nnfm::{NnfmTarget, nnfm_distance};
use crate::vision::texture_net::TextureNet;

pub struct TextureScores {
    pub nnfm_before: Option<f64>,
    pub nnfm_after: Option<f64>,
    pub gram_after: Option<f64>,
    pub pairs: usize,
    pub net: String,
}

impl TextureScores {
    pub fn to_json(&self) -> Value {
        json!({
            "texture_nnfm_before": self.nnfm_before,
            "texture_nnfm_after": self.nnfm_after,
            "texture_gram_after": self.gram_after,
            "texture_views": self.pairs,
            "texture_net": self.net,
        })
    }
}

/// `textured`: (lifted part, index into `textures`) of every textured part.
#[allow(clippy::too_many_arguments)]
pub fn texture_scores(
    original: &Gaussians,
    edited: &Gaussians,
    heldout: &[View],
    gaussian_parts: &GaussianLabels,
    textured: &[(u32, usize)],
    textures: &[NamedImage],
    net: &dyn TextureNet,
    margin: u32,
) -> Result<TextureScores> {
    ensure!(gaussian_parts.labels.len() == original.len(), "gaussian_parts and original differ in length");
    let targets: Vec<NnfmTarget> = textures
        .iter()
        .map(|t| NnfmTarget::new(net, &t.image).with_context(|| format!("texture '{}'", t.name)))
        .collect::<Result<_>>()?;
    let rs = RenderSettings::default();
    let (mut before, mut after, mut gram, mut pairs) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    for view in heldout {
        if textured.is_empty() {
            break;
        }
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let owner =
            render_parts(original, &gaussian_parts.labels, gaussian_parts.count, &view.camera).dominant(MIN_ALPHA);
        let rb = CpuRasterizer.forward(original, &view.camera, &rs, None).0.color;
        let ra = CpuRasterizer.forward(edited, &view.camera, &rs, None).0.color;
        for &(part, t) in textured {
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for (i, _) in owner.iter().enumerate().filter(|(_, o)| **o == part && part != NO_LABEL) {
                let (x, y) = (i % w, i / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
            if x0 == usize::MAX {
                continue;
            }
            let m = margin as usize;
            let (x0, y0) = (x0.saturating_sub(m), y0.saturating_sub(m));
            let (x1, y1) = ((x1 + m).min(w - 1), (y1 + m).min(h - 1));
            let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
            let mask: Vec<f32> =
                (0..cw * ch).map(|j| if owner[(y0 + j / cw) * w + x0 + j % cw] == part { 1.0 } else { 0.0 }).collect();
            let crop = Crop { x0, y0, w: cw, h: ch, mask, texture: t, part };
            let (ib, ia) = (crop_rgb(&rb, w, &crop), crop_rgb(&ra, w, &crop));
            // Too small for one feature cell: not scored.
            let Ok(b) = nnfm_distance(net, &targets[t], &ib, Some(&crop.mask)) else { continue };
            before += b;
            after += nnfm_distance(net, &targets[t], &ia, Some(&crop.mask))?;
            gram += gram_distance(net, &targets[t], &ia, Some(&crop.mask))?;
            pairs += 1;
        }
    }
    let mean = |s: f64| (pairs > 0).then(|| s / pairs as f64);
    Ok(TextureScores {
        nnfm_before: mean(before),
        nnfm_after: mean(after),
        gram_after: mean(gram),
        pairs,
        net: net.label().to_string(),
    })
}
