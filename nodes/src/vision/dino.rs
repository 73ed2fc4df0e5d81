//! DINO / DINOv2 dense features through ONNX (an export the user supplies).
//!
//! Contract: one float32 input `pixel_values` (Hugging Face exports) or `image`, [1,3,H,W],
//! ImageNet-normalised RGB; output `last_hidden_state` [1,T,D] with T = prefix + (H/p)(W/p):
//! a CLS token and any register tokens first, then the patches row-major.
//!
//! The patch size p and the prefix length are found from the model itself:
//! - fixed H, W in the file: one run at that size gives T; p is the divisor of H and W for which
//!   T - (H/p)(W/p) is the smallest count between 1 and 17 (CLS plus up to 16 registers);
//! - dynamic H, W: runs at 112x112 and 224x112 (112 is a multiple of 8, 14 and 16) give T1, T2;
//!   T2 - T1 = (112/p)^2 gives p, and T1 - (112/p)^2 the prefix.
//!
//! Those prefix tokens are dropped; the patch grid is returned as it is (it spans the whole
//! image; consumers scale coordinates), each descriptor L2-normalised.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

use super::onnx::{Dtype, OnnxModel, Port, TensorData};
use super::prep;
use crate::artifact::{FeatureMap, Image};

#[derive(Clone, Debug, PartialEq)]
pub struct DinoOptions {
    /// Longest image side fed to the network, rounded down to a multiple of the patch size.
    /// Ignored for an export with a fixed input size (that size is used).
    pub resolution: u32,
}

impl Default for DinoOptions {
    fn default() -> Self {
        DinoOptions { resolution: 448 }
    }
}

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
const MAX_PREFIX: usize = 17;
const PROBE: u32 = 112;

/// A loaded DINO export.
pub struct DinoModel {
    pub path: PathBuf,
    /// Patch size in pixels.
    pub patch: u32,
    /// Tokens before the patches (CLS + registers), dropped.
    pub prefix: usize,
    /// Descriptor length.
    pub dim: usize,
    /// The input size (width, height) when the export fixes it.
    pub fixed_size: Option<(u32, u32)>,
    input: String,
    model: OnnxModel,
}

impl DinoModel {
    pub fn load(path: &Path) -> Result<DinoModel> {
        let mut model = OnnxModel::open(path, "DINO")?;
        let input = ["pixel_values", "image"].into_iter().find(|n| model.has_input(n)).unwrap_or("pixel_values");
        let want_in = [Port::new(input, Dtype::F32, &[1, 3, -1, -1])];
        let want_out = [Port::new("last_hidden_state", Dtype::F32, &[1, -1, -1])];
        model.check("DINO", "DINO/DINOv2 export (input `pixel_values` or `image`)", &want_in, &want_out)?;
        let shape = model.input(input).map(|p| p.shape.clone()).unwrap_or_default();
        let fixed_size = (shape[2] > 0 && shape[3] > 0).then(|| (shape[3] as u32, shape[2] as u32));
        let run = |model: &mut OnnxModel, w: u32, h: u32| -> Result<(usize, usize)> {
            let data = vec![0.0f32; 3 * w as usize * h as usize];
            let out = model
                .run(vec![(input, TensorData::F32(vec![1, 3, h as i64, w as i64], data))], &["last_hidden_state"])?;
            let s = &out[0].shape;
            ensure!(s.len() == 3 && s[0] == 1, "last_hidden_state has shape {s:?}, expected [1, tokens, dim]");
            Ok((s[1], s[2]))
        };
        let probe_err = |what: String| {
            format!("DINO model {}: could not find its patch size and token layout ({what})", path.display())
        };
        let (patch, prefix, dim) = match fixed_size {
            Some((w, h)) => {
                let (tokens, dim) = run(&mut model, w, h).with_context(|| probe_err(format!("a run at {w}x{h}")))?;
                let (patch, prefix) = patch_from_tokens(w, h, tokens).with_context(|| {
                    probe_err(format!(
                        "{tokens} tokens at {w}x{h} fit no patch size with 1..={MAX_PREFIX} extra tokens"
                    ))
                })?;
                (patch, prefix, dim)
            }
            None => {
                let sizes =
                    format!("runs at {PROBE}x{PROBE} and {}x{PROBE}; export at a fixed size instead", 2 * PROBE);
                let (t1, dim) = run(&mut model, PROBE, PROBE).with_context(|| probe_err(sizes.clone()))?;
                let (t2, _) = run(&mut model, PROBE, 2 * PROBE).with_context(|| probe_err(sizes.clone()))?;
                let (patch, prefix) = patch_from_probes(t1, t2)
                    .with_context(|| probe_err(format!("{t1} and {t2} tokens from the {sizes}")))?;
                (patch, prefix, dim)
            }
        };
        ensure!(dim > 0, "DINO model {} gives descriptors of length 0", path.display());
        Ok(DinoModel { path: path.to_path_buf(), patch, prefix, dim, fixed_size, input: input.to_string(), model })
    }

    /// The input size (width, height) used for an image of `width` x `height`.
    pub fn input_size(&self, width: u32, height: u32, opts: &DinoOptions) -> (u32, u32) {
        self.fixed_size.unwrap_or_else(|| network_size(width, height, opts.resolution, self.patch))
    }

    /// Patch-grid descriptors of `image` (CLS and register tokens dropped), named `name`.
    pub fn embed(&mut self, image: &Image, name: &str, opts: &DinoOptions) -> Result<FeatureMap> {
        ensure!(image.width > 0 && image.height > 0, "image '{name}' is empty");
        ensure!(matches!(image.channels, 1..=4), "image '{name}' has {} channels", image.channels);
        ensure!(opts.resolution >= self.patch, "resolution {} is below the patch size {}", opts.resolution, self.patch);
        let (w, h) = self.input_size(image.width, image.height, opts);
        let rgb = prep::rgb_resized(image, w, h);
        let data = prep::normalised_planar(
            &rgb,
            w as usize,
            h as usize,
            1.0,
            IMAGENET_MEAN,
            IMAGENET_STD,
            (w as usize, h as usize),
        );
        let input = TensorData::F32(vec![1, 3, h as i64, w as i64], data);
        let out = self.model.run(vec![(self.input.as_str(), input)], &["last_hidden_state"])?;
        let (gw, gh) = ((w / self.patch) as usize, (h / self.patch) as usize);
        let s = &out[0].shape;
        if s.len() != 3 || s[1] != self.prefix + gw * gh || s[2] != self.dim {
            bail!(
                "DINO model {} gave last_hidden_state {:?} at {w}x{h}; expected [1, {}, {}] ({} prefix tokens + a {gw}x{gh} patch grid)",
                self.path.display(),
                s,
                self.prefix + gw * gh,
                self.dim,
                self.prefix
            );
        }
        let mut data = out[0].data[self.prefix * self.dim..].to_vec();
        for v in data.chunks_exact_mut(self.dim) {
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            if norm > 0.0 {
                v.iter_mut().for_each(|x| *x /= norm);
            }
        }
        Ok(FeatureMap { name: name.to_string(), width: gw as u32, height: gh as u32, dim: self.dim as u32, data })
    }
}

/// Network input size: the longest side `resolution` rounded down to a multiple of `patch`, the
/// other side scaled alike and rounded to the nearest multiple (at least one patch).
pub fn network_size(width: u32, height: u32, resolution: u32, patch: u32) -> (u32, u32) {
    let long = (resolution / patch).max(1) * patch;
    let scale = long as f64 / width.max(height) as f64;
    let side = |v: u32| (((v as f64 * scale / patch as f64).round() as u32).max(1) * patch).min(long);
    if width >= height { (long, side(height)) } else { (side(width), long) }
}

/// (patch, prefix) from the token count of a fixed-size export, or None.
pub fn patch_from_tokens(width: u32, height: u32, tokens: usize) -> Option<(u32, usize)> {
    (2..=64u32)
        .filter(|&p| width.is_multiple_of(p) && height.is_multiple_of(p))
        .filter_map(|p| {
            let grid = (width / p) as usize * (height / p) as usize;
            let prefix = tokens.checked_sub(grid)?;
            (1..=MAX_PREFIX).contains(&prefix).then_some((p, prefix))
        })
        .min_by_key(|&(_, prefix)| prefix)
}

/// (patch, prefix) from the token counts at 112x112 and 224x112, or None.
pub fn patch_from_probes(t1: usize, t2: usize) -> Option<(u32, usize)> {
    let grid = t2.checked_sub(t1)?;
    let side = (grid as f64).sqrt().round() as usize;
    if side == 0 || side * side != grid || !(PROBE as usize).is_multiple_of(side) {
        return None;
    }
    let prefix = t1.checked_sub(grid)?;
    (1..=MAX_PREFIX).contains(&prefix).then_some((PROBE / side as u32, prefix))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patch_layout_from_token_counts() {
        // DINOv2 ViT-S/14 at 224: 256 patches + CLS; with 4 registers: + 5
        assert_eq!(patch_from_tokens(224, 224, 257), Some((14, 1)));
        assert_eq!(patch_from_tokens(224, 224, 261), Some((14, 5)));
        // DINO ViT-S/8 at 224: 784 + 1
        assert_eq!(patch_from_tokens(224, 224, 785), Some((8, 1)));
        assert_eq!(patch_from_tokens(224, 224, 1000), None);
        // probes: patch 14 -> 8x8 then 16x8 patches
        assert_eq!(patch_from_probes(64 + 5, 128 + 5), Some((14, 5)));
        assert_eq!(patch_from_probes(196 + 1, 392 + 1), Some((8, 1)));
        assert_eq!(patch_from_probes(100, 100), None);
        assert_eq!(patch_from_probes(10, 30), None);
    }

    #[test]
    fn network_size_keeps_aspect_on_patch_multiples() {
        assert_eq!(network_size(800, 800, 448, 14), (448, 448));
        assert_eq!(network_size(800, 400, 448, 14), (448, 224));
        assert_eq!(network_size(300, 900, 450, 14), (154, 448));
        assert_eq!(network_size(1000, 10, 64, 8), (64, 8));
    }
}
