//! VGG16's convolution stack (torchvision `vgg16().features` layout) on the CPU, from a
//! safetensors file such as `vgg16_hed.safetensors` (see /work/shared/models/README.md).
//!
//! A 3x3 convolution is im2col + one matrix product per block of output rows, through the
//! `gemm` crate (packed SIMD kernels, the fastest portable f32 GEMM we have; a direct
//! convolution would redo the packing per tap). Blocks are independent rayon tasks with
//! single-threaded GEMMs, so each output value is summed in the same order whatever the
//! thread count: bit-identical results.
//!
//! Built for a backward pass to come (the NNFM loss needs dL/d(image) through relu3_x):
//! [`Vgg16::forward`] keeps every layer's post-ReLU activation in [`Activations`] (the
//! ReLU mask and max-pool argmax can be read back from them), weights are kept as
//! [out, in*9] matrices whose transpose gives the input gradient by the same im2col/GEMM
//! route (col2im of W^T * dY), and the preprocessing is a plain affine map of the image.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;

use crate::artifact::Image;
use crate::vision::lab::rgb_of;

/// A CHW f32 tensor of one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl Tensor {
    pub fn zeros(channels: usize, height: usize, width: usize) -> Tensor {
        Tensor { channels, height, width, data: vec![0.0; channels * height * width] }
    }
    pub fn plane(&self, c: usize) -> &[f32] {
        let hw = self.height * self.width;
        &self.data[c * hw..(c + 1) * hw]
    }
}

/// One 3x3 same-padded convolution: weights [out, in*9] row-major (OIHW flattened).
pub struct Conv3x3 {
    pub name: &'static str,
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// Layer names after ReLU, in order, with their torchvision `features` index; `pool` marks
/// a 2x2 max-pool after the layer.
pub const LAYERS: [(&str, usize, bool); 13] = [
    ("relu1_1", 0, false),
    ("relu1_2", 2, true),
    ("relu2_1", 5, false),
    ("relu2_2", 7, true),
    ("relu3_1", 10, false),
    ("relu3_2", 12, false),
    ("relu3_3", 14, true),
    ("relu4_1", 17, false),
    ("relu4_2", 19, false),
    ("relu4_3", 21, true),
    ("relu5_1", 24, false),
    ("relu5_2", 26, false),
    ("relu5_3", 28, false),
];

/// Caffe-style input of the HED weights: BGR, 0..255, minus these means (B, G, R).
pub const BGR_MEAN: [f32; 3] = [104.006_99, 116.668_77, 122.678_92];

/// Post-ReLU activations of the layers run, in [`LAYERS`] order.
pub struct Activations {
    pub layers: Vec<(&'static str, Tensor)>,
}

impl Activations {
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.layers.iter().find(|(n, _)| *n == name).map(|(_, t)| t)
    }
}

pub struct Vgg16 {
    pub convs: Vec<Conv3x3>,
}

/// Reads a named f32 tensor of the expected shape from a safetensors file.
pub fn read_f32(st: &safetensors::SafeTensors, file: &Path, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = st.tensor(name).map_err(|e| anyhow::anyhow!("{}: no tensor '{name}' ({e})", file.display()))?;
    ensure!(
        t.dtype() == safetensors::Dtype::F32,
        "{}: tensor '{name}' is {:?}, expected F32",
        file.display(),
        t.dtype()
    );
    ensure!(t.shape() == shape, "{}: tensor '{name}' has shape {:?}, expected {shape:?}", file.display(), t.shape());
    Ok(t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

impl Vgg16 {
    /// Loads the 13 convolutions (`features.{i}.weight` OIHW, `features.{i}.bias`).
    pub fn load(path: &Path) -> Result<Vgg16> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read VGG16 weights {}", path.display()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e}", path.display()))?;
        Vgg16::from_safetensors(&st, path)
    }

    pub fn from_safetensors(st: &safetensors::SafeTensors, path: &Path) -> Result<Vgg16> {
        let mut convs = Vec::with_capacity(LAYERS.len());
        let mut inputs = 3;
        for (k, &(name, index, _)) in LAYERS.iter().enumerate() {
            let outputs = match k {
                0 | 1 => 64,
                2 | 3 => 128,
                4..=6 => 256,
                _ => 512,
            };
            let weight = read_f32(st, path, &format!("features.{index}.weight"), &[outputs, inputs, 3, 3])?;
            let bias = read_f32(st, path, &format!("features.{index}.bias"), &[outputs])?;
            convs.push(Conv3x3 { name, inputs, outputs, weight, bias });
            inputs = outputs;
        }
        Ok(Vgg16 { convs })
    }

    /// The network input for `img` (RGB display values 0..1): Caffe BGR 0..255 minus mean.
    pub fn preprocess(img: &Image) -> Tensor {
        let (w, h) = (img.width as usize, img.height as usize);
        let mut t = Tensor::zeros(3, h, w);
        for i in 0..w * h {
            let rgb = rgb_of(img, i);
            for (c, &src) in [2usize, 1, 0].iter().enumerate() {
                t.data[c * w * h + i] = rgb[src].clamp(0.0, 1.0) * 255.0 - BGR_MEAN[c];
            }
        }
        t
    }

    /// Runs the stack up to and including layer `last` (a [`LAYERS`] name), keeping every
    /// post-ReLU activation (before pooling).
    pub fn forward(&self, input: &Tensor, last: &str) -> Result<Activations> {
        let Some(stop) = LAYERS.iter().position(|l| l.0 == last) else {
            bail!("VGG16 has no layer '{last}' (layers: {})", LAYERS.map(|l| l.0).join(", "))
        };
        ensure!(input.channels == 3, "VGG16 input has {} channels, expected 3", input.channels);
        let mut layers = Vec::with_capacity(stop + 1);
        let mut x = input.clone();
        for (k, conv) in self.convs.iter().enumerate().take(stop + 1) {
            let y = conv3x3_relu(&x, conv);
            x = if LAYERS[k].2 && k < stop { max_pool2(&y) } else { y.clone() };
            layers.push((conv.name, y));
        }
        Ok(Activations { layers })
    }
}

/// Output rows per GEMM block: about this many output pixels each.
const BLOCK_PIXELS: usize = 2048;

/// Same-padded 3x3 convolution followed by ReLU.
pub fn conv3x3_relu(x: &Tensor, conv: &Conv3x3) -> Tensor {
    assert_eq!(x.channels, conv.inputs, "{}: input channels", conv.name);
    let (h, w, cin, cout) = (x.height, x.width, x.channels, conv.outputs);
    let k = cin * 9;
    let rows_per_block = (BLOCK_PIXELS / w.max(1)).max(1);
    let blocks: Vec<(usize, usize)> =
        (0..h).step_by(rows_per_block).map(|y0| (y0, (y0 + rows_per_block).min(h))).collect();
    // Each block computes its [cout, rows*w] slab; slabs are then scattered into CHW.
    let slabs: Vec<Vec<f32>> = blocks
        .par_iter()
        .map(|&(y0, y1)| {
            let n = (y1 - y0) * w;
            let mut col = vec![0.0f32; k * n];
            for c in 0..cin {
                let plane = x.plane(c);
                for ky in 0..3 {
                    for kx in 0..3 {
                        let row = &mut col[((c * 9) + ky * 3 + kx) * n..][..n];
                        for (yy, y) in (y0..y1).enumerate() {
                            let sy = y as isize + ky as isize - 1;
                            let dst = &mut row[yy * w..(yy + 1) * w];
                            if sy < 0 || sy >= h as isize {
                                continue;
                            }
                            let src = &plane[sy as usize * w..(sy as usize + 1) * w];
                            match kx {
                                0 => dst[1..].copy_from_slice(&src[..w - 1]),
                                1 => dst.copy_from_slice(src),
                                _ => dst[..w - 1].copy_from_slice(&src[1..]),
                            }
                        }
                    }
                }
            }
            let mut out = vec![0.0f32; cout * n];
            // SAFETY: out is cout x n, weight cout x k, col k x n, all row-major and in bounds.
            unsafe {
                gemm::gemm(
                    cout,
                    n,
                    k,
                    out.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    conv.weight.as_ptr(),
                    1,
                    k as isize,
                    col.as_ptr(),
                    1,
                    n as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
            out
        })
        .collect();
    let mut y = Tensor::zeros(cout, h, w);
    for (&(y0, y1), slab) in blocks.iter().zip(&slabs) {
        let n = (y1 - y0) * w;
        for o in 0..cout {
            let dst = &mut y.data[o * h * w + y0 * w..o * h * w + y1 * w];
            let b = conv.bias[o];
            for (d, s) in dst.iter_mut().zip(&slab[o * n..(o + 1) * n]) {
                *d = (s + b).max(0.0);
            }
        }
    }
    y
}

/// 2x2 max-pool, stride 2, floor (torchvision's default: an odd last row/column is dropped).
pub fn max_pool2(x: &Tensor) -> Tensor {
    let (h, w) = (x.height / 2, x.width / 2);
    let mut y = Tensor::zeros(x.channels, h, w);
    for c in 0..x.channels {
        let src = x.plane(c);
        let dst = &mut y.data[c * h * w..(c + 1) * h * w];
        for yy in 0..h {
            for xx in 0..w {
                let i = 2 * yy * x.width + 2 * xx;
                dst[yy * w + xx] = src[i].max(src[i + 1]).max(src[i + x.width]).max(src[i + x.width + 1]);
            }
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct (naive) convolution for checking the im2col path.
    fn naive(x: &Tensor, conv: &Conv3x3) -> Tensor {
        let mut y = Tensor::zeros(conv.outputs, x.height, x.width);
        for o in 0..conv.outputs {
            for yy in 0..x.height {
                for xx in 0..x.width {
                    let mut s = conv.bias[o] as f64;
                    for c in 0..conv.inputs {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (sy, sx) = (yy as isize + ky - 1, xx as isize + kx - 1);
                                if sy < 0 || sx < 0 || sy >= x.height as isize || sx >= x.width as isize {
                                    continue;
                                }
                                let wv = conv.weight[((o * conv.inputs + c) * 3 + ky as usize) * 3 + kx as usize];
                                s += wv as f64 * x.plane(c)[sy as usize * x.width + sx as usize] as f64;
                            }
                        }
                    }
                    y.data[(o * x.height + yy) * x.width + xx] = s.max(0.0) as f32;
                }
            }
        }
        y
    }

    #[test]
    fn im2col_gemm_matches_direct_convolution() {
        let (cin, cout, h, w) = (5, 7, 9, 11);
        let val = |i: usize| ((i * 2_654_435_761) % 1000) as f32 / 500.0 - 1.0;
        let x = Tensor { channels: cin, height: h, width: w, data: (0..cin * h * w).map(val).collect() };
        let conv = Conv3x3 {
            name: "t",
            inputs: cin,
            outputs: cout,
            weight: (0..cout * cin * 9).map(|i| val(i + 17)).collect(),
            bias: (0..cout).map(|i| val(i + 3) * 0.1).collect(),
        };
        let fast = conv3x3_relu(&x, &conv);
        let slow = naive(&x, &conv);
        for (a, b) in fast.data.iter().zip(&slow.data) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
        let p = max_pool2(&fast);
        assert_eq!((p.height, p.width), (4, 5));
        assert_eq!(p.data[0], fast.data[0].max(fast.data[1]).max(fast.data[w]).max(fast.data[w + 1]));
    }
}
