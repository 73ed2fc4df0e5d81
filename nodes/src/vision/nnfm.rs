//! The NNFM texture loss (nearest-neighbour feature matching, Zhang et al., "ARF: Artistic
//! Radiance Fields", 2022): each feature of the render is matched to its nearest texture
//! feature by cosine similarity, and the loss is mean(1 - cos) over the matched pairs,
//! averaged over the net's three layers (VGG16 relu3_1, relu3_2, relu3_3). The choice of
//! neighbour is not differentiated: d(1 - cos(f, t))/df = -(t/|t| - cos f/|f|) / |f|.
//!
//! Masks: a texture's pixels with alpha < 0.5 are not texture; a render's mask gives per-pixel
//! weights. Either is averaged over each feature cell and cells under 0.5 are left out. Before
//! the texture's forward pass its non-texture pixels are filled with the mean texture colour,
//! so features near the edge of the texture see less of whatever colour lies outside it.

use anyhow::{Result, bail, ensure};

use super::conv::Tensor;
use super::gram::gram_matrix;
use super::nn_search::nearest_gemm;
use super::texture_net::{TextureFeatures, TextureNet};
use crate::artifact::Image;
use crate::vision::lab::{alpha_of, rgb_of};

/// A texture's features, computed once: per layer its unit feature rows and Gram matrix.
pub struct NnfmTarget {
    net_label: String,
    pub(crate) layers: Vec<TargetLayer>,
    /// Texture feature cells used (per layer).
    pub cells: usize,
}

pub(crate) struct TargetLayer {
    pub(crate) channels: usize,
    /// cells x channels, each row of unit length (or zero).
    pub(crate) unit: Vec<f32>,
    /// channels x channels, see [`gram_matrix`].
    pub(crate) gram: Vec<f32>,
}

impl NnfmTarget {
    /// The features of `texture` (RGB, or RGBA where alpha < 0.5 is not texture).
    pub fn new(net: &dyn TextureNet, texture: &Image) -> Result<NnfmTarget> {
        let (w, h) = (texture.width, texture.height);
        let inside = texture_pixels(texture);
        let filled = fill_outside(texture, &inside)?;
        let feats = net.features(&filled)?;
        let cells = selected_cells(&feats, net.stride(), Some(&inside));
        if cells.is_empty() {
            bail!(
                "the {w}x{h} texture has no texture area: every {s}x{s} cell is mostly transparent (alpha < 0.5)",
                s = net.stride()
            );
        }
        let layers = feats
            .layers
            .iter()
            .map(|t| {
                let rows = gather_rows(t, &cells);
                let gram = gram_matrix(&rows, t.channels);
                let (unit, _) = normalise_rows(&rows, t.channels);
                TargetLayer { channels: t.channels, unit, gram }
            })
            .collect();
        Ok(NnfmTarget { net_label: net.label().to_string(), layers, cells: cells.len() })
    }

    /// Errors unless `net` is the net this target was made with.
    pub(crate) fn check_net(&self, net: &dyn TextureNet) -> Result<()> {
        ensure!(
            net.label() == self.net_label && net.layer_names().len() == self.layers.len(),
            "the texture target was made with '{}', not '{}'",
            self.net_label,
            net.label()
        );
        Ok(())
    }
}

/// NNFM loss of `image` (RGB 0..1) against `target`, and its gradient dL/d(image) (h*w*3
/// interleaved). `mask`: per-pixel weights (h*w). With no feature cell under the mask the
/// loss is 0 with a zero gradient (a part too small to see at the feature scale).
pub fn nnfm_loss_grad(
    net: &dyn TextureNet,
    target: &NnfmTarget,
    image: &Image,
    mask: Option<&[f32]>,
) -> Result<(f64, Vec<f32>)> {
    let (feats, cells) = render_features(net, target, image, mask)?;
    if cells.is_empty() {
        return Ok((0.0, vec![0.0; image.pixel_count() * 3]));
    }
    let layer_count = feats.layers.len();
    let scale = 1.0 / (cells.len() * layer_count) as f32;
    let mut loss = 0.0f64;
    let mut d_layers = Vec::with_capacity(layer_count);
    for (t, tl) in feats.layers.iter().zip(&target.layers) {
        let c = t.channels;
        let (unit, norms) = normalise_rows(&gather_rows(t, &cells), c);
        let nearest = nearest_gemm(&unit, &tl.unit, c);
        let mut d = Tensor::zeros(c, t.height, t.width);
        let hw = t.height * t.width;
        let mut layer_loss = 0.0f64;
        for (r, (&cell, &(j, cos))) in cells.iter().zip(&nearest).enumerate() {
            layer_loss += 1.0 - cos as f64;
            if norms[r] == 0.0 {
                continue; // all units off: no direction to move
            }
            let (u, nn) = (&unit[r * c..(r + 1) * c], &tl.unit[j * c..(j + 1) * c]);
            let k = scale / norms[r];
            for ch in 0..c {
                d.data[ch * hw + cell] = -(nn[ch] - cos * u[ch]) * k;
            }
        }
        loss += layer_loss / cells.len() as f64;
        d_layers.push(d);
    }
    let grad = net.backward(&feats, &d_layers)?;
    Ok((loss / layer_count as f64, grad))
}

/// NNFM distance (the loss without its gradient), for metrics. An error when no feature cell
/// is under the mask.
pub fn nnfm_distance(net: &dyn TextureNet, target: &NnfmTarget, image: &Image, mask: Option<&[f32]>) -> Result<f64> {
    let (feats, cells) = render_features(net, target, image, mask)?;
    ensure_cells(&cells, image)?;
    let mut total = 0.0f64;
    for (t, tl) in feats.layers.iter().zip(&target.layers) {
        let (unit, _) = normalise_rows(&gather_rows(t, &cells), t.channels);
        let sum: f64 = nearest_gemm(&unit, &tl.unit, t.channels).iter().map(|&(_, cos)| 1.0 - cos as f64).sum();
        total += sum / cells.len() as f64;
    }
    Ok(total / feats.layers.len() as f64)
}

pub(crate) fn ensure_cells(cells: &[usize], image: &Image) -> Result<()> {
    ensure!(
        !cells.is_empty(),
        "no feature cell of the {}x{} image is under the mask (pooled weight >= 0.5)",
        image.width,
        image.height
    );
    Ok(())
}

/// The render's features and its cells under `mask`, after checking inputs.
pub(crate) fn render_features(
    net: &dyn TextureNet,
    target: &NnfmTarget,
    image: &Image,
    mask: Option<&[f32]>,
) -> Result<(TextureFeatures, Vec<usize>)> {
    target.check_net(net)?;
    if let Some(m) = mask {
        ensure!(
            m.len() == image.pixel_count(),
            "the mask has {} weights for a {}x{} image",
            m.len(),
            image.width,
            image.height
        );
    }
    let feats = net.features(image)?;
    let cells = selected_cells(&feats, net.stride(), mask);
    Ok((feats, cells))
}

/// Feature cells (row-major grid indices) whose mean pixel weight is >= 0.5; all with no
/// weights.
pub fn selected_cells(feats: &TextureFeatures, stride: usize, weights: Option<&[f32]>) -> Vec<usize> {
    let (gw, gh) = feats.grid();
    let Some(weights) = weights else { return (0..gw * gh).collect() };
    let per_cell = (stride * stride) as f32;
    (0..gw * gh)
        .filter(|&cell| {
            let (cx, cy) = (cell % gw, cell / gw);
            let mut sum = 0.0f32;
            for y in cy * stride..(cy + 1) * stride {
                sum += weights[y * feats.width + cx * stride..][..stride].iter().sum::<f32>();
            }
            sum / per_cell >= 0.5
        })
        .collect()
}

/// The feature vectors of `cells` as rows (cells x channels).
pub(crate) fn gather_rows(t: &Tensor, cells: &[usize]) -> Vec<f32> {
    let hw = t.height * t.width;
    let mut rows = vec![0.0f32; cells.len() * t.channels];
    for (r, &cell) in cells.iter().enumerate() {
        for ch in 0..t.channels {
            rows[r * t.channels + ch] = t.data[ch * hw + cell];
        }
    }
    rows
}

/// Rows scaled to unit length (zero rows stay zero), and the original lengths.
fn normalise_rows(rows: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let mut unit = rows.to_vec();
    let mut norms = Vec::with_capacity(rows.len() / c);
    for row in unit.chunks_exact_mut(c) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > 0.0 {
            row.iter_mut().for_each(|v| *v /= norm);
        }
        norms.push(norm);
    }
    (unit, norms)
}

/// 1 on a texture's pixels (alpha >= 0.5, or no alpha), 0 elsewhere.
fn texture_pixels(texture: &Image) -> Vec<f32> {
    (0..texture.pixel_count()).map(|i| if alpha_of(texture, i).is_none_or(|a| a >= 0.5) { 1.0 } else { 0.0 }).collect()
}

/// The mean RGB of a texture's pixels (alpha >= 0.5); an error when there are none.
pub fn texture_mean(texture: &Image) -> Result<[f32; 3]> {
    mean_inside(texture, &texture_pixels(texture))
}

fn mean_inside(img: &Image, inside: &[f32]) -> Result<[f32; 3]> {
    let mut mean = [0.0f64; 3];
    let mut count = 0usize;
    for i in (0..img.pixel_count()).filter(|&i| inside[i] > 0.0) {
        let rgb = rgb_of(img, i);
        (0..3).for_each(|c| mean[c] += rgb[c] as f64);
        count += 1;
    }
    if count == 0 {
        bail!("the {}x{} texture is fully transparent (no pixel has alpha >= 0.5)", img.width, img.height);
    }
    Ok(mean.map(|s| (s / count as f64) as f32))
}

/// An RGB copy of `img` whose pixels outside `inside` (weight 0) take the mean colour of the
/// pixels inside.
fn fill_outside(img: &Image, inside: &[f32]) -> Result<Image> {
    let mean = mean_inside(img, inside)?;
    let mut out = Image::new(img.width, img.height, 3);
    for (i, &w) in inside.iter().enumerate() {
        let rgb = if w > 0.0 { rgb_of(img, i) } else { mean };
        out.data[i * 3..i * 3 + 3].copy_from_slice(&rgb);
    }
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::vision::random_bank::random_bank;

    pub(crate) fn pattern(w: u32, h: u32, seed: u32) -> Image {
        let mut img = Image::new(w, h, 3);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize * 3;
                let v = |k: u32| {
                    let s = ((x * 7 + y * 13 + k * 31 + seed * 101).wrapping_mul(2_654_435_761) >> 8) % 1000;
                    0.1 + 0.8 * s as f32 / 1000.0
                };
                img.data[i..i + 3].copy_from_slice(&[v(0), v(1), v(2)]);
            }
        }
        img
    }

    #[test]
    fn a_render_equal_to_the_texture_has_zero_distance() {
        let net = random_bank(3);
        let tex = pattern(24, 20, 1);
        let target = NnfmTarget::new(&net, &tex).unwrap();
        assert_eq!(target.cells, 6 * 5);
        let d = nnfm_distance(&net, &target, &tex, None).unwrap();
        assert!(d.abs() < 1e-5, "{d}");
        let other = nnfm_distance(&net, &target, &pattern(24, 20, 9), None).unwrap();
        assert!(other > 0.01, "{other}");
        let (loss, grad) = nnfm_loss_grad(&net, &target, &pattern(24, 20, 9), None).unwrap();
        assert!((loss - other).abs() < 1e-9 && grad.len() == 24 * 20 * 3);
    }

    #[test]
    fn bad_textures_and_masks_are_errors() {
        let net = random_bank(3);
        let mut clear = Image::new(16, 16, 4);
        clear.data.iter_mut().enumerate().for_each(|(i, v)| *v = if i % 4 == 3 { 0.2 } else { 0.5 });
        let e = NnfmTarget::new(&net, &clear).err().unwrap().to_string();
        assert!(e.contains("fully transparent"), "{e}");
        let e = NnfmTarget::new(&net, &pattern(3, 8, 0)).err().unwrap().to_string();
        assert!(e.contains("3x8") && e.contains("too small"), "{e}");
        let target = NnfmTarget::new(&net, &pattern(16, 16, 0)).unwrap();
        let img = pattern(16, 16, 2);
        let e = nnfm_distance(&net, &target, &img, Some(&[1.0; 10])).unwrap_err().to_string();
        assert!(e.contains("10 weights") && e.contains("16x16"), "{e}");
        let e = nnfm_distance(&net, &target, &img, Some(&[0.0; 256])).unwrap_err().to_string();
        assert!(e.contains("no feature cell"), "{e}");
        let (loss, grad) = nnfm_loss_grad(&net, &target, &img, Some(&[0.0; 256])).unwrap();
        assert!(loss == 0.0 && grad.iter().all(|&g| g == 0.0));
        let e = nnfm_distance(&random_bank(4), &target, &img, None).unwrap_err().to_string();
        assert!(e.contains("seed 3") && e.contains("seed 4"), "{e}");
    }
}
