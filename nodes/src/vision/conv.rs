//! 3x3 same-padded convolutions and 2x2 max-pools on CHW f32 tensors, forward and backward
//! to the input: the kernels under VGG16 ([`super::vgg`]) and the random texture bank.
//!
//! A convolution is im2col + one matrix product per block of output rows, through the `gemm`
//! crate (packed SIMD kernels). Blocks are independent rayon tasks with single-threaded GEMMs
//! and their size depends only on the image size, so each output value is summed in the same
//! order whatever the thread count: bit-identical results.
//!
//! The gradient to a convolution's input is itself a same-padded 3x3 convolution of the output
//! gradient, with the kernel flipped in space and its in/out axes swapped
//! ([`backward_weights`]), so backward runs on the same im2col/GEMM kernel as forward (a
//! col2im scatter would need either atomics or a serial pass to stay deterministic).

use rayon::prelude::*;

use super::matmul::{Strided, matmul};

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
    pub fn same_shape(&self, other: &Tensor) -> bool {
        (self.channels, self.height, self.width) == (other.channels, other.height, other.width)
    }
}

/// One 3x3 same-padded convolution followed by ReLU: weights [out, in*9] row-major (OIHW
/// flattened); `pool` marks a 2x2 max-pool after the ReLU.
pub struct Conv3x3 {
    pub name: &'static str,
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub pool: bool,
}

/// About this many output pixels per GEMM block (the im2col buffer is in*9 x this).
const BLOCK_PIXELS: usize = 2048;
/// At least this many blocks where the image has the rows, so both cores of a small image
/// are busy (a function of the image size only, to keep results bit-identical).
const MIN_BLOCKS: usize = 4;

/// Row ranges of the GEMM blocks for an image of `h` rows of `w` pixels.
fn row_blocks(h: usize, w: usize) -> Vec<(usize, usize)> {
    let rows = (BLOCK_PIXELS / w.max(1)).clamp(1, h.div_ceil(MIN_BLOCKS).max(1));
    (0..h).step_by(rows).map(|y0| (y0, (y0 + rows).min(h))).collect()
}

/// Same-padded 3x3 convolution of `x` with `weight` ([cout, cin*9]), plus `bias`, then ReLU
/// when `relu`.
pub fn conv3x3(x: &Tensor, weight: &[f32], cout: usize, bias: Option<&[f32]>, relu: bool) -> Tensor {
    let (h, w, cin) = (x.height, x.width, x.channels);
    let k = cin * 9;
    assert_eq!(weight.len(), cout * k, "conv3x3: weight is not [{cout}, {cin}*9]");
    let mut y = Tensor::zeros(cout, h, w);
    if h == 0 || w == 0 {
        return y;
    }
    let blocks = row_blocks(h, w);
    // Each block computes its [cout, rows*w] slab; slabs are then scattered into CHW.
    let slabs: Vec<Vec<f32>> = blocks
        .par_iter()
        .map(|&(y0, y1)| {
            let n = (y1 - y0) * w;
            let col = im2col(x, y0, y1);
            let mut out = vec![0.0f32; cout * n];
            matmul(&mut out, Strided::row_major(weight, cout, k), Strided::row_major(&col, k, n), 1.0);
            out
        })
        .collect();
    for (&(y0, y1), slab) in blocks.iter().zip(&slabs) {
        let n = (y1 - y0) * w;
        for o in 0..cout {
            let dst = &mut y.data[o * h * w + y0 * w..o * h * w + y1 * w];
            let b = bias.map_or(0.0, |b| b[o]);
            for (d, s) in dst.iter_mut().zip(&slab[o * n..(o + 1) * n]) {
                *d = if relu { (s + b).max(0.0) } else { s + b };
            }
        }
    }
    y
}

/// The [cin*9, rows*w] im2col matrix of output rows `y0..y1` (zero padding).
fn im2col(x: &Tensor, y0: usize, y1: usize) -> Vec<f32> {
    let (h, w) = (x.height, x.width);
    let n = (y1 - y0) * w;
    let mut col = vec![0.0f32; x.channels * 9 * n];
    for c in 0..x.channels {
        let plane = x.plane(c);
        for ky in 0..3 {
            for kx in 0..3 {
                let row = &mut col[((c * 9) + ky * 3 + kx) * n..][..n];
                for (yy, y) in (y0..y1).enumerate() {
                    let sy = y as isize + ky as isize - 1;
                    if sy < 0 || sy >= h as isize {
                        continue;
                    }
                    let dst = &mut row[yy * w..(yy + 1) * w];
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
    col
}

/// Same-padded 3x3 convolution followed by ReLU.
pub fn conv3x3_relu(x: &Tensor, conv: &Conv3x3) -> Tensor {
    assert_eq!(x.channels, conv.inputs, "{}: input channels", conv.name);
    conv3x3(x, &conv.weight, conv.outputs, Some(&conv.bias), true)
}

/// The kernel whose same-padded convolution maps dL/d(output) to dL/d(input):
/// W'[c, o, ky, kx] = W[o, c, 2-ky, 2-kx], as [cin, cout*9].
pub fn backward_weights(conv: &Conv3x3) -> Vec<f32> {
    let (cin, cout) = (conv.inputs, conv.outputs);
    let mut flipped = vec![0.0f32; cin * cout * 9];
    for o in 0..cout {
        for c in 0..cin {
            for t in 0..9 {
                flipped[(c * cout + o) * 9 + 8 - t] = conv.weight[(o * cin + c) * 9 + t];
            }
        }
    }
    flipped
}

/// dL/d(input) of conv+ReLU given its post-ReLU output `y` and dL/dy (`flipped` from
/// [`backward_weights`]). The ReLU passes gradient where its output is positive.
pub fn conv3x3_relu_backward(y: &Tensor, dy: &Tensor, conv: &Conv3x3, flipped: &[f32]) -> Tensor {
    assert!(y.same_shape(dy) && y.channels == conv.outputs, "{}: gradient shape", conv.name);
    let mut dz = dy.clone();
    for (g, &v) in dz.data.iter_mut().zip(&y.data) {
        if v <= 0.0 {
            *g = 0.0;
        }
    }
    conv3x3(&dz, flipped, conv.inputs, None, false)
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
                dst[yy * w + xx] = src[argmax2x2(src, x.width, yy, xx)];
            }
        }
    }
    y
}

/// Index in `src` (rows of `w`) of the largest of the 2x2 window at pooled cell (yy, xx);
/// the first in reading order on ties, as the forward's value.
#[inline]
fn argmax2x2(src: &[f32], w: usize, yy: usize, xx: usize) -> usize {
    let i = 2 * yy * w + 2 * xx;
    let mut best = i;
    for j in [i + 1, i + w, i + w + 1] {
        if src[j] > src[best] {
            best = j;
        }
    }
    best
}

/// dL/dx of [`max_pool2`] at `x` given dL/d(pooled): each pooled gradient goes to its
/// window's maximum; cells dropped by the floor get none.
pub fn max_pool2_backward(x: &Tensor, dy: &Tensor) -> Tensor {
    let (h, w) = (x.height / 2, x.width / 2);
    assert!(dy.channels == x.channels && dy.height == h && dy.width == w, "max-pool gradient shape");
    let mut dx = Tensor::zeros(x.channels, x.height, x.width);
    let hw = x.height * x.width;
    dx.data.par_chunks_mut(hw).enumerate().for_each(|(c, dst)| {
        let src = x.plane(c);
        let g = dy.plane(c);
        for yy in 0..h {
            for xx in 0..w {
                dst[argmax2x2(src, x.width, yy, xx)] += g[yy * w + xx];
            }
        }
    });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn val(i: usize) -> f32 {
        ((i * 2_654_435_761) % 1000) as f32 / 500.0 - 1.0
    }

    fn test_conv(cin: usize, cout: usize) -> Conv3x3 {
        Conv3x3 {
            name: "t",
            inputs: cin,
            outputs: cout,
            weight: (0..cout * cin * 9).map(|i| val(i + 17)).collect(),
            bias: (0..cout).map(|i| val(i + 3) * 0.1).collect(),
            pool: false,
        }
    }

    /// Direct (naive) convolution + ReLU in f64, CHW, for checking the im2col path.
    fn naive(x: &[f64], (h, w): (usize, usize), conv: &Conv3x3) -> Vec<f64> {
        let mut y = vec![0.0; conv.outputs * h * w];
        for o in 0..conv.outputs {
            for yy in 0..h {
                for xx in 0..w {
                    let mut s = conv.bias[o] as f64;
                    for c in 0..conv.inputs {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (sy, sx) = (yy as isize + ky - 1, xx as isize + kx - 1);
                                if sy < 0 || sx < 0 || sy >= h as isize || sx >= w as isize {
                                    continue;
                                }
                                let wv = conv.weight[((o * conv.inputs + c) * 3 + ky as usize) * 3 + kx as usize];
                                s += wv as f64 * x[(c * h + sy as usize) * w + sx as usize];
                            }
                        }
                    }
                    y[(o * h + yy) * w + xx] = s.max(0.0);
                }
            }
        }
        y
    }

    #[test]
    fn im2col_gemm_matches_direct_convolution() {
        let (cin, cout, h, w) = (5, 7, 9, 11);
        let x = Tensor { channels: cin, height: h, width: w, data: (0..cin * h * w).map(val).collect() };
        let conv = test_conv(cin, cout);
        let fast = conv3x3_relu(&x, &conv);
        let slow = naive(&x.data.iter().map(|&v| v as f64).collect::<Vec<_>>(), (h, w), &conv);
        for (a, b) in fast.data.iter().zip(&slow) {
            assert!((*a as f64 - b).abs() < 1e-4, "{a} vs {b}");
        }
        let p = max_pool2(&fast);
        assert_eq!((p.height, p.width), (4, 5));
        assert_eq!(p.data[0], fast.data[0].max(fast.data[1]).max(fast.data[w]).max(fast.data[w + 1]));
    }

    /// <dL/dx, v> against (L(x + e v) - L(x - e v)) / 2e in f64, for L = <r, layer(x)>.
    #[test]
    fn conv_and_pool_backward_match_finite_differences() {
        let (cin, cout, h, w) = (3, 4, 7, 6);
        let x = Tensor { channels: cin, height: h, width: w, data: (0..cin * h * w).map(|i| val(i + 5)).collect() };
        let conv = test_conv(cin, cout);
        // L = <r, maxpool(relu(conv(x)))> in f64.
        let loss = |x: &[f64]| -> f64 {
            let y = naive(x, (h, w), &conv);
            let (ph, pw) = (h / 2, w / 2);
            let mut total = 0.0;
            for o in 0..cout {
                for py in 0..ph {
                    for px in 0..pw {
                        let at = |dy: usize, dx: usize| y[(o * h + 2 * py + dy) * w + 2 * px + dx];
                        let m = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                        total += m * val((o * ph + py) * pw + px + 99) as f64;
                    }
                }
            }
            total
        };
        let y = conv3x3_relu(&x, &conv);
        let p = max_pool2(&y);
        let dp = Tensor { data: (0..p.data.len()).map(|i| val(i + 99)).collect(), ..p };
        let dx = conv3x3_relu_backward(&y, &max_pool2_backward(&y, &dp), &conv, &backward_weights(&conv));
        assert!(dx.same_shape(&x));
        for probe in 0..4 {
            let v: Vec<f32> = (0..x.data.len()).map(|i| val(i * 7 + probe * 131)).collect();
            let eps = 1e-4;
            let shifted =
                |s: f64| -> Vec<f64> { x.data.iter().zip(&v).map(|(a, b)| *a as f64 + s * *b as f64).collect() };
            let numeric = (loss(&shifted(eps)) - loss(&shifted(-eps))) / (2.0 * eps);
            let analytic: f64 = dx.data.iter().zip(&v).map(|(g, b)| *g as f64 * *b as f64).sum();
            let tol = 1e-4 * (1.0 + analytic.abs());
            assert!((numeric - analytic).abs() < tol, "probe {probe}: numeric {numeric} vs analytic {analytic}");
        }
    }
}
