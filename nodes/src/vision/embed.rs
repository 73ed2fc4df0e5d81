//! The built-in dense descriptors: what `dino_embed` gives without DINO weights.
//!
//! The matcher compares descriptors with plain squared distances, so every channel is
//! scaled so that "clearly different" is about 1 in its group's summed squared distance.
//! Channels, in order (`BASE_DIM` = 13, plus `VGG_DIM` when a VGG16 file is given):
//!
//! | ch | what | scaling |
//! |---|---|---|
//! | 0-2 | CIE Lab colour | `COLOUR_WEIGHT * Lab / 100`: a step of dE 100 weighs 0.25 |
//! | 3-6 | texture energy of L: mean gradient magnitude and local standard deviation, each over a 5x5 and a 11x11 window | `t / (t + 5)` (5 L units is mid-range) times `TEXTURE_WEIGHT` |
//! | 7-8 | the pixel's place in the silhouette's bounding box, x and y in -0.5..0.5 | `PLACE_WEIGHT` |
//! | 9-10 | with labels: the part's centroid in the silhouette's bounding box, -0.5..0.5 | `PART_PLACE_WEIGHT` |
//! | 11 | with labels: sqrt of the part's share of the silhouette area | `PART_SIZE_WEIGHT` |
//! | 12 | with labels: the part's elongation, 1 - minor/major axis (second moments) | `PART_SHAPE_WEIGHT` |
//! | 13.. | with a VGG16 file: relu3_3 and relu4_3, each L2-normalised per pixel, concatenated, projected to `VGG_DIM` by a fixed seeded random-sign matrix (the same for every image, so maps stay comparable; PCA would fit each image its own basis), L2-normalised | `VGG_WEIGHT` (two unit vectors are at most 2 apart) |
//!
//! Without labels channels 9-12 are 0 (so maps with and without labels keep one layout);
//! pixels outside the silhouette get 0 in 7-12. The silhouette is alpha >= 0.5 for images
//! with alpha, else the pixels farther than `BORDER_DE` from the median border colour
//! (the whole image when that leaves under 2% of it).
//!
//! Colour weighs little on purpose: correspondence maps parts of a scene onto parts of a
//! *different* object whose colours are the thing being transferred, so place, size and
//! shape within the object lead, texture next.

use anyhow::{Result, ensure};
use rand::{Rng, SeedableRng};

use super::lab::{LabImage, to_lab};
use super::vgg::Vgg16;
use crate::artifact::{FeatureMap, Image, LabelMap, NO_LABEL};

pub const BASE_DIM: usize = 13;
pub const VGG_DIM: usize = 16;
pub const COLOUR_WEIGHT: f32 = 0.5;
pub const TEXTURE_WEIGHT: f32 = 0.5;
pub const PLACE_WEIGHT: f32 = 1.0;
pub const PART_PLACE_WEIGHT: f32 = 1.5;
pub const PART_SIZE_WEIGHT: f32 = 1.0;
pub const PART_SHAPE_WEIGHT: f32 = 0.5;
pub const VGG_WEIGHT: f32 = 0.5;
const BORDER_DE: f32 = 12.0;
const TEXTURE_MID: f32 = 5.0;
const PROJECTION_SEED: u64 = 0x1ce9_d1e0;

/// Settings of the built-in descriptors.
#[derive(Clone, Debug, PartialEq)]
pub struct EmbedOptions {
    /// Grid cell size in pixels (the map is about width/stride x height/stride).
    pub stride: u32,
}

impl Default for EmbedOptions {
    fn default() -> Self {
        EmbedOptions { stride: 4 }
    }
}

/// Object pixels: alpha where there is alpha, else "unlike the border".
pub fn silhouette(lab: &LabImage) -> Vec<bool> {
    if let Some(fg) = &lab.foreground {
        return fg.clone();
    }
    let (w, h) = (lab.width, lab.height);
    let mut border: Vec<usize> = (0..w).flat_map(|x| [x, (h - 1) * w + x]).collect();
    border.extend((0..h).flat_map(|y| [y * w, y * w + w - 1]));
    let median = |plane: &[f32]| {
        let mut v: Vec<f32> = border.iter().map(|&i| plane[i]).collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let bg = [median(&lab.l), median(&lab.a), median(&lab.b)];
    let fg: Vec<bool> = (0..lab.len())
        .map(|i| {
            let p = lab.lab(i);
            (0..3).map(|c| (p[c] - bg[c]).powi(2)).sum::<f32>() > BORDER_DE * BORDER_DE
        })
        .collect();
    if fg.iter().filter(|&&f| f).count() * 50 < lab.len() { vec![true; lab.len()] } else { fg }
}

/// Box mean of `v` over a (2r+1)^2 window, clamped at the edges (summed-area table).
fn box_mean(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut sat = vec![0.0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0.0f64;
        for x in 0..w {
            row += v[y * w + x] as f64;
            sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let s = sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0] + sat[y0 * (w + 1) + x0];
            out[y * w + x] = (s / ((y1 - y0) * (x1 - x0)) as f64) as f32;
        }
    }
    out
}

/// Per-part geometry within the silhouette: (centroid x, y in the bbox, sqrt area share, elongation).
fn part_geometry(labels: &LabelMap, sil: &[bool], bbox: [f32; 4]) -> Vec<[f32; 4]> {
    let (w, k) = (labels.width as usize, labels.count as usize);
    let sil_area = sil.iter().filter(|&&s| s).count().max(1) as f64;
    // Sums of 1, x, y, xx, yy, xy per part.
    let mut m = vec![[0.0f64; 6]; k];
    for (i, &l) in labels.data.iter().enumerate() {
        if l == NO_LABEL {
            continue;
        }
        let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let s = &mut m[l as usize];
        for (acc, v) in s.iter_mut().zip([1.0, x, y, x * x, y * y, x * y]) {
            *acc += v;
        }
    }
    let [x0, y0, bw, bh] = bbox;
    m.iter()
        .map(|s| {
            if s[0] == 0.0 {
                return [0.0; 4];
            }
            let (cx, cy) = (s[1] / s[0], s[2] / s[0]);
            let (vxx, vyy, vxy) = (s[3] / s[0] - cx * cx, s[4] / s[0] - cy * cy, s[5] / s[0] - cx * cy);
            let tr = vxx + vyy;
            let disc = ((vxx - vyy).powi(2) + 4.0 * vxy * vxy).sqrt();
            let (major, minor) = ((tr + disc) / 2.0, ((tr - disc) / 2.0).max(0.0));
            let elong = if major > 0.0 { 1.0 - (minor / major).sqrt() } else { 0.0 };
            [
                ((cx as f32 - x0) / bw - 0.5),
                ((cy as f32 - y0) / bh - 0.5),
                (s[0] / sil_area).sqrt() as f32,
                elong as f32,
            ]
        })
        .collect()
}

/// Fixed projection of the VGG descriptor: a seeded random-sign [VGG_DIM x 768] matrix
/// (Johnson-Lindenstrauss: distances survive in expectation; signs keep it exact on every platform).
fn vgg_projection() -> Vec<f32> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(PROJECTION_SEED);
    (0..VGG_DIM * 768).map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 }).collect()
}

/// Descriptors of `img` named `name`; `labels` (same size) adds the part channels, `vgg` the deep ones.
pub fn embed(
    img: &Image,
    name: &str,
    labels: Option<&LabelMap>,
    vgg: Option<&Vgg16>,
    opts: &EmbedOptions,
) -> Result<FeatureMap> {
    ensure!(opts.stride >= 1, "stride must be at least 1");
    let lab = to_lab(img, name)?;
    let (w, h) = (lab.width, lab.height);
    if let Some(l) = labels {
        ensure!(
            (l.width, l.height) == (img.width, img.height),
            "label map '{}' is {}x{} but image '{name}' is {}x{}",
            l.name,
            l.width,
            l.height,
            img.width,
            img.height
        );
    }
    let sil = silhouette(&lab);
    // Silhouette bounding box (x0, y0, width, height) in pixels.
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
    for (i, _) in sil.iter().enumerate().filter(|(_, s)| **s) {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
    }
    let bbox = [x0 as f32, y0 as f32, (x1.saturating_sub(x0)).max(1) as f32, (y1.saturating_sub(y0)).max(1) as f32];

    // Texture: gradient magnitude of L and local standard deviation at two window sizes.
    let mut grad = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let at = |xx: usize, yy: usize| lab.l[yy * w + xx];
            let gx = at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y);
            let gy = at(x, (y + 1).min(h - 1)) - at(x, y.saturating_sub(1));
            grad[y * w + x] = 0.5 * (gx * gx + gy * gy).sqrt();
        }
    }
    let sq: Vec<f32> = lab.l.iter().map(|v| v * v).collect();
    let mut texture = Vec::with_capacity(4);
    for r in [2usize, 5] {
        texture.push(box_mean(&grad, w, h, r));
        let (m, m2) = (box_mean(&lab.l, w, h, r), box_mean(&sq, w, h, r));
        texture.push(m.iter().zip(&m2).map(|(a, b)| (b - a * a).max(0.0).sqrt()).collect());
    }
    let parts = labels.map(|l| part_geometry(l, &sil, bbox));

    let dim = BASE_DIM + if vgg.is_some() { VGG_DIM } else { 0 };
    let s = opts.stride as usize;
    let (gw, gh) = (w.div_ceil(s), h.div_ceil(s));
    let mut data = vec![0.0f32; gw * gh * dim];
    let mut px = vec![0.0f32; BASE_DIM];
    for gy in 0..gh {
        for gx in 0..gw {
            let cell = &mut data[(gy * gw + gx) * dim..][..BASE_DIM];
            let mut n = 0.0f32;
            for y in gy * s..((gy + 1) * s).min(h) {
                for x in gx * s..((gx + 1) * s).min(w) {
                    let i = y * w + x;
                    px.iter_mut().for_each(|v| *v = 0.0);
                    let c = lab.lab(i);
                    for k in 0..3 {
                        px[k] = COLOUR_WEIGHT * c[k] / 100.0;
                    }
                    for (k, t) in texture.iter().enumerate() {
                        px[3 + k] = TEXTURE_WEIGHT * t[i] / (t[i] + TEXTURE_MID);
                    }
                    if sil[i] {
                        px[7] = PLACE_WEIGHT * ((x as f32 + 0.5 - bbox[0]) / bbox[2] - 0.5);
                        px[8] = PLACE_WEIGHT * ((y as f32 + 0.5 - bbox[1]) / bbox[3] - 0.5);
                        if let (Some(p), Some(l)) = (&parts, labels) {
                            let lbl = l.data[i];
                            if lbl != NO_LABEL {
                                let g = p[lbl as usize];
                                px[9] = PART_PLACE_WEIGHT * g[0];
                                px[10] = PART_PLACE_WEIGHT * g[1];
                                px[11] = PART_SIZE_WEIGHT * g[2];
                                px[12] = PART_SHAPE_WEIGHT * g[3];
                            }
                        }
                    }
                    for (a, v) in cell.iter_mut().zip(&px) {
                        *a += v;
                    }
                    n += 1.0;
                }
            }
            cell.iter_mut().for_each(|v| *v /= n);
        }
    }
    if let Some(net) = vgg {
        add_vgg_channels(net, img, &mut data, gw, gh, dim)?;
    }
    Ok(FeatureMap { name: name.to_string(), width: gw as u32, height: gh as u32, dim: dim as u32, data })
}

/// Samples a CHW tensor plane set at grid cell centres (nearest), returns per-cell vectors.
fn sample_normalised(t: &super::vgg::Tensor, gw: usize, gh: usize) -> Vec<f32> {
    let c = t.channels;
    let mut out = vec![0.0f32; gw * gh * c];
    for gy in 0..gh {
        let sy = (((gy as f32 + 0.5) / gh as f32 * t.height as f32) as usize).min(t.height - 1);
        for gx in 0..gw {
            let sx = (((gx as f32 + 0.5) / gw as f32 * t.width as f32) as usize).min(t.width - 1);
            let v = &mut out[(gy * gw + gx) * c..][..c];
            for (k, o) in v.iter_mut().enumerate() {
                *o = t.plane(k)[sy * t.width + sx];
            }
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            if norm > 0.0 {
                v.iter_mut().for_each(|x| *x /= norm);
            }
        }
    }
    out
}

fn add_vgg_channels(net: &Vgg16, img: &Image, data: &mut [f32], gw: usize, gh: usize, dim: usize) -> Result<()> {
    ensure!(img.width >= 16 && img.height >= 16, "VGG features need an image of at least 16x16 pixels");
    let acts = net.forward(&net.preprocess(img), "relu4_3")?;
    let r3 = sample_normalised(acts.get("relu3_3").expect("ran to relu4_3"), gw, gh);
    let r4 = sample_normalised(acts.get("relu4_3").expect("ran to relu4_3"), gw, gh);
    let proj = vgg_projection();
    for cell in 0..gw * gh {
        let feat: Vec<f32> =
            r3[cell * 256..(cell + 1) * 256].iter().chain(&r4[cell * 512..(cell + 1) * 512]).copied().collect();
        let out = &mut data[cell * dim + BASE_DIM..(cell + 1) * dim];
        for (d, o) in out.iter_mut().enumerate() {
            *o = proj[d * 768..(d + 1) * 768].iter().zip(&feat).map(|(a, b)| a * b).sum();
        }
        let norm = out.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm > 0.0 {
            out.iter_mut().for_each(|x| *x *= VGG_WEIGHT / norm);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::embed_eval::{dist2, matching_accuracy, part_means};
    use crate::vision::segment_eval::synthetic_scene;

    #[test]
    fn same_part_in_two_views_is_closer_than_other_parts() {
        // Two "views": the same object at another size and aspect ratio, one with its
        // colours changed (RGB channels rotated: another object's palette).
        let (a, la) = synthetic_scene(160, 120, 5, true);
        let (mut b, lb) = synthetic_scene(110, 110, 5, true);
        let fa = embed(&a, "a", Some(&la), None, &EmbedOptions::default()).unwrap();
        let fb = embed(&b, "b", Some(&lb), None, &EmbedOptions::default()).unwrap();
        assert_eq!(matching_accuracy(&fa, &la, &fb, &lb), (5, 5));
        // Margin: every part is at least twice as far from the nearest wrong part.
        let (ma, mb) = (part_means(&fa, &la), part_means(&fb, &lb));
        for p in 0..5 {
            let own = dist2(ma[p].as_ref().unwrap(), mb[p].as_ref().unwrap());
            let other = (0..5)
                .filter(|&q| q != p)
                .map(|q| dist2(ma[p].as_ref().unwrap(), mb[q].as_ref().unwrap()))
                .fold(f32::MAX, f32::min);
            assert!(other > 2.0 * own, "part {p}: own {own}, nearest other {other}");
        }
        for px in b.data.chunks_exact_mut(4) {
            let [r, g, bl] = [px[0], px[1], px[2]];
            (px[0], px[1], px[2]) = (bl, r, g);
        }
        let fb = embed(&b, "b", Some(&lb), None, &EmbedOptions::default()).unwrap();
        assert_eq!(matching_accuracy(&fa, &la, &fb, &lb), (5, 5), "recoloured object");
    }

    #[test]
    fn layout_and_silhouette() {
        let (img, labels) = synthetic_scene(30, 21, 2, false);
        let f = embed(&img, "x", Some(&labels), None, &EmbedOptions { stride: 4 }).unwrap();
        assert_eq!((f.width, f.height, f.dim), (8, 6, BASE_DIM as u32));
        assert!(f.data.iter().all(|v| v.is_finite()));
        // No alpha, grey-ish border: the coloured shapes are the silhouette.
        let lab = to_lab(&img, "x").unwrap();
        let sil = silhouette(&lab);
        let shape_px = labels.data.iter().filter(|&&l| l != 0).count();
        let sil_px = sil.iter().filter(|&&s| s).count();
        assert!((sil_px as f64 - shape_px as f64).abs() < 0.1 * shape_px as f64, "{sil_px} vs {shape_px}");
        // Deterministic.
        assert_eq!(f, embed(&img, "x", Some(&labels), None, &EmbedOptions { stride: 4 }).unwrap());
        let mut wrong = labels.clone();
        wrong.width = 5;
        assert!(
            embed(&img, "x", Some(&wrong), None, &EmbedOptions::default()).unwrap_err().to_string().contains("truth")
        );
    }
}
