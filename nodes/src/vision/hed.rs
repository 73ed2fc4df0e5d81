//! HED edges (holistically-nested edge detection, Xie and Tu 2015) from
//! `vgg16_hed.safetensors`: the VGG16 stack, one 1x1 side output on each of relu1_2,
//! relu2_2, relu3_3, relu4_3 and relu5_3, each upsampled bilinearly (align_corners false)
//! to the input size, a 1x1 fuse over the five, then a sigmoid. The built-in segmenter
//! uses the result as boundary strength when merging regions.

use std::path::Path;

use anyhow::{Context, Result};

use super::vgg::{Tensor, Vgg16, read_f32};
use crate::artifact::Image;
use crate::imaging::resample::resize;

const SIDES: [(&str, usize); 5] =
    [("relu1_2", 64), ("relu2_2", 128), ("relu3_3", 256), ("relu4_3", 512), ("relu5_3", 512)];

pub struct Hed {
    pub vgg: Vgg16,
    /// dsn1..dsn5: weights [C] and bias.
    side: Vec<(Vec<f32>, f32)>,
    fuse: ([f32; 5], f32),
}

impl Hed {
    pub fn load(path: &Path) -> Result<Hed> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read HED weights {}", path.display()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e}", path.display()))?;
        let vgg = Vgg16::from_safetensors(&st, path)?;
        let mut side = Vec::with_capacity(5);
        for (k, &(_, c)) in SIDES.iter().enumerate() {
            let w = read_f32(&st, path, &format!("dsn{}.weight", k + 1), &[1, c, 1, 1])?;
            let b = read_f32(&st, path, &format!("dsn{}.bias", k + 1), &[1])?;
            side.push((w, b[0]));
        }
        let fw = read_f32(&st, path, "fuse.weight", &[1, 5, 1, 1])?;
        let fb = read_f32(&st, path, "fuse.bias", &[1])?;
        Ok(Hed { vgg, side, fuse: ([fw[0], fw[1], fw[2], fw[3], fw[4]], fb[0]) })
    }

    /// Edge probability per pixel of `img` (row-major, the image's size). The network runs
    /// on a copy whose longer side is at most `max_side` pixels; the result is upsampled.
    pub fn edges(&self, img: &Image, max_side: u32) -> Result<Vec<f32>> {
        let (w, h) = (img.width, img.height);
        let scale = (max_side as f32 / w.max(h) as f32).min(1.0);
        let (rw, rh) = (((w as f32 * scale).round() as u32).max(16), ((h as f32 * scale).round() as u32).max(16));
        let small =
            if (rw, rh) == (w, h) { img.clone() } else { resize(img, rw, rh, image::imageops::FilterType::Triangle)? };
        let acts = self.vgg.forward(&self.vgg.preprocess(&small), "relu5_3")?;
        let (rw, rh) = (rw as usize, rh as usize);
        let mut fused = vec![self.fuse.1; rw * rh];
        for (k, &(layer, _)) in SIDES.iter().enumerate() {
            let t = acts.get(layer).context("VGG16 forward lost a layer")?;
            let side = upsample_bilinear(&side_output(t, &self.side[k]), t.width, t.height, rw, rh);
            for (f, s) in fused.iter_mut().zip(&side) {
                *f += self.fuse.0[k] * s;
            }
        }
        let prob: Vec<f32> = fused.iter().map(|v| 1.0 / (1.0 + (-v).exp())).collect();
        Ok(if (rw, rh) == (w as usize, h as usize) {
            prob
        } else {
            upsample_bilinear(&prob, rw, rh, w as usize, h as usize)
        })
    }
}

/// A 1x1 convolution to one channel.
fn side_output(t: &Tensor, (w, b): &(Vec<f32>, f32)) -> Vec<f32> {
    let hw = t.width * t.height;
    let mut out = vec![*b; hw];
    for (c, &wc) in w.iter().enumerate() {
        for (o, v) in out.iter_mut().zip(t.plane(c)) {
            *o += wc * v;
        }
    }
    out
}

/// Bilinear resize of one plane with PyTorch's align_corners=false sampling.
pub fn upsample_bilinear(src: &[f32], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    let axis = |d: usize, s: usize, n: usize| -> (usize, usize, f32) {
        let x = ((d as f32 + 0.5) * s as f32 / n as f32 - 0.5).max(0.0);
        let x0 = (x.floor() as usize).min(s - 1);
        let x1 = (x0 + 1).min(s - 1);
        (x0, x1, x - x0 as f32)
    };
    let cols: Vec<(usize, usize, f32)> = (0..dw).map(|x| axis(x, sw, dw)).collect();
    let mut out = vec![0.0; dw * dh];
    for y in 0..dh {
        let (y0, y1, fy) = axis(y, sh, dh);
        for (x, &(x0, x1, fx)) in cols.iter().enumerate() {
            let top = src[y0 * sw + x0] * (1.0 - fx) + src[y0 * sw + x1] * fx;
            let bot = src[y1 * sw + x0] * (1.0 - fx) + src[y1 * sw + x1] * fx;
            out[y * dw + x] = top * (1.0 - fy) + bot * fy;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_upsample_matches_torch_sampling() {
        // torch.nn.functional.interpolate([[0, 1]], size=4, mode="linear", align_corners=False)
        // = [0, 0.25, 0.75, 1].
        let up = upsample_bilinear(&[0.0, 1.0], 2, 1, 4, 1);
        assert_eq!(up, vec![0.0, 0.25, 0.75, 1.0]);
    }
}
