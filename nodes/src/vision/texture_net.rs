//! Texture features of an image and their gradient back to the image: the feature extractor
//! the NNFM and Gram texture losses run on ([`super::nnfm`], [`super::gram`]).
//!
//! Two nets implement [`TextureNet`], both conv+ReLU stacks on the CPU kernels of
//! [`super::conv`] (hand im2col + `gemm`, chosen over a tensor crate with autograd after
//! measuring: see docs/texture.md):
//! - VGG16 relu3_1, relu3_2, relu3_3 (the NNFM layers of Artistic Radiance Fields) from a
//!   safetensors file: the HED-fine-tuned `vgg16_hed.safetensors` or a user's torchvision
//!   export, each with its own input convention ([`super::vgg::InputConvention`]);
//! - without a file, a seeded random conv bank ([`super::random_bank`]), the weight-free
//!   fallback: random-weight CNN features capture texture statistics, but they are not VGG's,
//!   and its [`TextureNet::label`] says so.
//!
//! Every net's three layers share one feature grid: cell (y, x) covers pixels
//! `stride*y .. stride*(y+1)` (floor pooling: a ragged edge is dropped).

use std::any::Any;
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, ensure};

use super::conv::{Conv3x3, Tensor};
use super::vgg::{InputAffine, Vgg16, backward_stack, forward_stack, preprocess, preprocess_backward};
use crate::artifact::Image;

/// A net's texture layers of one image, and what its backward needs.
pub struct TextureFeatures {
    /// Image size the features came from.
    pub width: usize,
    pub height: usize,
    /// The texture layers, [`TextureNet::layer_names`] order, each C x gh x gw on one grid.
    pub layers: Vec<Tensor>,
    /// Net-private state for [`TextureNet::backward`].
    saved: Box<dyn Any + Send + Sync>,
}

impl TextureFeatures {
    /// The feature grid (width, height).
    pub fn grid(&self) -> (usize, usize) {
        self.layers.first().map_or((0, 0), |t| (t.width, t.height))
    }
}

pub trait TextureNet: Send + Sync {
    /// What the features are, for reports (the fallback says it is one).
    fn label(&self) -> &str;
    /// Names of the texture layers, e.g. relu3_1, relu3_2, relu3_3.
    fn layer_names(&self) -> &[&'static str];
    /// Pixels per feature cell along each axis.
    fn stride(&self) -> usize;
    /// Features of an RGB(A) image with values 0..1 (alpha ignored; values clamped).
    fn features(&self, rgb: &Image) -> Result<TextureFeatures>;
    /// dL/d(rgb), interleaved h*w*3, given dL/d(layer) for each texture layer (same shapes
    /// as `features.layers`). Zero where the image was clamped.
    fn backward(&self, features: &TextureFeatures, d_layers: &[Tensor]) -> Result<Vec<f32>>;
}

/// A conv+ReLU stack whose outputs are some of its layers: both texture nets.
pub struct StackNet {
    label: String,
    convs: Vec<Conv3x3>,
    affine: InputAffine,
    /// Indices into `convs` of the texture layers, ascending.
    outputs: Vec<usize>,
    names: Vec<&'static str>,
    stride: usize,
}

/// What [`StackNet::backward`] needs beyond the outputs: the input image (for the clamp)
/// and the post-ReLU activations of the non-output layers.
struct StackSaved {
    image: Image,
    hidden: Vec<Option<Tensor>>,
}

impl StackNet {
    pub fn new(label: String, convs: Vec<Conv3x3>, affine: InputAffine, outputs: Vec<usize>) -> Result<StackNet> {
        ensure!(!outputs.is_empty() && outputs.windows(2).all(|w| w[0] < w[1]), "texture net: outputs ascending");
        ensure!(*outputs.last().expect("non-empty") == convs.len() - 1, "texture net: the last layer is an output");
        let pools_before = |k: usize| convs[..k].iter().filter(|c| c.pool).count();
        let stride = 1 << pools_before(outputs[0]);
        ensure!(outputs.iter().all(|&k| 1 << pools_before(k) == stride), "texture net: outputs on one grid");
        let names = outputs.iter().map(|&k| convs[k].name).collect();
        Ok(StackNet { label, convs, affine, outputs, names, stride })
    }

    /// VGG16 relu3_1..relu3_3 of a loaded file.
    pub fn vgg16(vgg: Vgg16, label: String) -> Result<StackNet> {
        let affine = vgg.input.affine();
        let mut convs = vgg.convs;
        ensure!(convs.len() >= 7, "VGG16 weights loaded only up to {}", convs.last().map_or("nothing", |c| c.name));
        convs.truncate(7);
        StackNet::new(label, convs, affine, vec![4, 5, 6])
    }
}

impl TextureNet for StackNet {
    fn label(&self) -> &str {
        &self.label
    }

    fn layer_names(&self) -> &[&'static str] {
        &self.names
    }

    fn stride(&self) -> usize {
        self.stride
    }

    fn features(&self, rgb: &Image) -> Result<TextureFeatures> {
        let (w, h) = (rgb.width as usize, rgb.height as usize);
        ensure!(
            w >= self.stride && h >= self.stride,
            "a {w}x{h} image is too small for texture features ({}: at least {s}x{s} pixels)",
            self.label,
            s = self.stride
        );
        ensure!(rgb.data.len() == w * h * rgb.channels as usize, "image data does not match its {w}x{h} size");
        let acts = forward_stack(&self.convs, &preprocess(rgb, self.affine));
        let mut layers = Vec::with_capacity(self.outputs.len());
        let mut hidden = Vec::with_capacity(acts.len());
        for (k, (_, t)) in acts.into_iter().enumerate() {
            if self.outputs.contains(&k) {
                layers.push(t);
                hidden.push(None);
            } else {
                hidden.push(Some(t));
            }
        }
        let saved = StackSaved { image: rgb.clone(), hidden };
        Ok(TextureFeatures { width: w, height: h, layers, saved: Box::new(saved) })
    }

    fn backward(&self, features: &TextureFeatures, d_layers: &[Tensor]) -> Result<Vec<f32>> {
        let saved = features.saved.downcast_ref::<StackSaved>().context("features came from another texture net")?;
        ensure!(
            d_layers.len() == self.outputs.len(),
            "texture backward: {} layer gradients for {} layers",
            d_layers.len(),
            self.outputs.len()
        );
        let mut next_output = features.layers.iter();
        let layers: Vec<&Tensor> = saved
            .hidden
            .iter()
            .map(|t| t.as_ref().or_else(|| next_output.next()).context("features do not match this net"))
            .collect::<Result<_>>()?;
        let mut grads: Vec<Option<Tensor>> = vec![None; self.convs.len()];
        for (&k, d) in self.outputs.iter().zip(d_layers) {
            grads[k] = Some(d.clone());
        }
        let d_input = backward_stack(&self.convs, &layers, &grads)?;
        Ok(preprocess_backward(&saved.image, self.affine, &d_input))
    }
}

/// The texture net for a run: VGG16 relu3_x from `vgg_path`, or with none the seeded random
/// conv bank (weight-free fallback).
pub fn texture_net(vgg_path: Option<&Path>, seed: u64) -> Result<Arc<dyn TextureNet>> {
    Ok(match vgg_path {
        Some(path) => Arc::new(vgg16_texture_net(path)?),
        None => Arc::new(super::random_bank::random_bank(seed)),
    })
}

/// VGG16 relu3_x from a safetensors file, labelled with the file and its input convention.
pub fn vgg16_texture_net(path: &Path) -> Result<StackNet> {
    let vgg = Vgg16::load_to(path, "relu3_3")?;
    let file = path.file_name().map_or_else(|| path.display().to_string(), |f| f.to_string_lossy().into_owned());
    let label = format!("VGG16 relu3_1+relu3_2+relu3_3 ({file}, {} input)", vgg.input.key());
    StackNet::vgg16(vgg, label)
}

#[cfg(test)]
pub(crate) mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::vision::nnfm::tests::pattern;
    use crate::vision::nnfm::{NnfmTarget, nnfm_loss_grad};
    use crate::vision::random_bank::{he_conv, random_bank};
    use crate::vision::vgg::{InputConvention, LAYERS};

    /// VGG16's real layer shapes to relu3_3 with seeded random weights (no file needed).
    pub(crate) fn random_vgg(input: InputConvention) -> StackNet {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let widths = [64, 64, 128, 128, 256, 256, 256];
        let mut inputs = 3;
        let convs = LAYERS[..7]
            .iter()
            .zip(widths)
            .map(|(&(name, _, pool), outputs)| {
                let c = he_conv(&mut rng, name, inputs, outputs, pool);
                inputs = outputs;
                c
            })
            .collect();
        StackNet::vgg16(Vgg16 { convs, input }, format!("random-weight VGG16 ({})", input.key())).unwrap()
    }

    /// The texture layers of `net` on `img` in f64 by direct convolution: the reference the
    /// finite differences run on (f32 rounding would swamp differences small enough to stay
    /// clear of the ReLU and max-pool kinks).
    /// `rgb`: interleaved f64 pixels of a `w` x `h` image.
    fn reference_layers(net: &StackNet, rgb: &[f64], (mut w, mut h): (usize, usize)) -> Vec<Vec<f64>> {
        let mut x = vec![0.0f64; 3 * w * h];
        for i in 0..w * h {
            for (c, &(src, scale, offset)) in net.affine.iter().enumerate() {
                x[c * w * h + i] = rgb[i * 3 + src].clamp(0.0, 1.0) * scale as f64 + offset as f64;
            }
        }
        let mut outputs = Vec::new();
        for (k, conv) in net.convs.iter().enumerate() {
            let (cin, hw) = (conv.inputs, w * h);
            let mut y = vec![0.0f64; conv.outputs * hw];
            for o in 0..conv.outputs {
                let out = &mut y[o * hw..(o + 1) * hw];
                out.iter_mut().for_each(|v| *v = conv.bias[o] as f64);
                for c in 0..cin {
                    for t in 0..9 {
                        let (dy, dx) = (t / 3, t % 3);
                        let wv = conv.weight[(o * cin + c) * 9 + t] as f64;
                        for yy in 0..h {
                            let sy = yy + dy;
                            if sy < 1 || sy > h {
                                continue;
                            }
                            for xx in 0..w {
                                let sx = xx + dx;
                                if sx >= 1 && sx <= w {
                                    out[yy * w + xx] += wv * x[c * hw + (sy - 1) * w + sx - 1];
                                }
                            }
                        }
                    }
                }
                out.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            if net.outputs.contains(&k) {
                outputs.push(y.clone());
            }
            x = y;
            if conv.pool {
                let (pw, ph) = (w / 2, h / 2);
                let mut p = vec![0.0f64; conv.outputs * pw * ph];
                for c in 0..conv.outputs {
                    for py in 0..ph {
                        for px in 0..pw {
                            let at = |a: usize, b: usize| x[c * hw + (2 * py + a) * w + 2 * px + b];
                            p[(c * ph + py) * pw + px] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                        }
                    }
                }
                (x, w, h) = (p, pw, ph);
            }
        }
        outputs
    }

    /// <dL/d(image), v> against the central difference of L along v, for random directions v.
    /// `loss` takes interleaved f64 RGB pixels (perturbed in f64: f32 pixels could not hold
    /// steps this small).
    pub(crate) fn check_gradient(loss: &dyn Fn(&[f64]) -> f64, grad: &[f32], image: &Image, eps: f64, tol: f64) {
        for probe in 0..3u32 {
            let v = pattern(image.width, image.height, 50 + probe);
            let v: Vec<f64> = v.data.iter().map(|x| *x as f64 - 0.5).collect();
            let at = |s: f64| -> Vec<f64> { image.data.iter().zip(&v).map(|(a, b)| *a as f64 + s * b).collect() };
            let numeric = (loss(&at(eps)) - loss(&at(-eps))) / (2.0 * eps);
            let analytic: f64 = grad.iter().zip(&v).map(|(g, b)| *g as f64 * b).sum();
            let err = (numeric - analytic).abs() / numeric.abs().max(analytic.abs()).max(1e-12);
            eprintln!("probe {probe}: numeric {numeric:.6e}, analytic {analytic:.6e}, relative error {err:.2e}");
            assert!(err < tol, "probe {probe}: numeric {numeric} vs analytic {analytic} (relative error {err:.3e})");
        }
    }

    fn nnfm_gradient_matches_finite_differences(net: &StackNet) {
        let target = NnfmTarget::new(net, &pattern(20, 20, 1)).unwrap();
        let image = pattern(16, 16, 2);
        // Weights covering most of the image, so some cells are left out.
        let mask: Vec<f32> = (0..256).map(|i| if i % 16 < 12 { 1.0 } else { 0.0 }).collect();
        let (loss, grad) = nnfm_loss_grad(net, &target, &image, Some(&mask)).unwrap();
        assert!(loss > 0.0 && grad.iter().any(|&g| g != 0.0), "{loss}");
        let cells = crate::vision::nnfm::selected_cells(&net.features(&image).unwrap(), 4, Some(&mask));
        assert_eq!(cells.len(), 12, "3 of 4 columns of cells");
        // The same loss in f64: mean over layers of mean over cells of 1 - max_j cos.
        let reference = |rgb: &[f64]| -> f64 {
            let layers = reference_layers(net, rgb, (16, 16));
            let mut total = 0.0;
            for (y, tl) in layers.iter().zip(&target.layers) {
                let (c, hw) = (tl.channels, 16);
                let mut sum = 0.0;
                for &cell in &cells {
                    let f: Vec<f64> = (0..c).map(|ch| y[ch * hw + cell]).collect();
                    let norm = f.iter().map(|v| v * v).sum::<f64>().sqrt();
                    let best = tl
                        .unit
                        .chunks_exact(c)
                        .map(|t| f.iter().zip(t).map(|(a, b)| a * *b as f64).sum::<f64>() / norm)
                        .fold(f64::MIN, f64::max);
                    sum += 1.0 - best;
                }
                total += sum / cells.len() as f64;
            }
            total / layers.len() as f64
        };
        let pixels: Vec<f64> = image.data.iter().map(|&v| v as f64).collect();
        assert!((reference(&pixels) - loss).abs() < 1e-4, "f64 loss {} vs {loss}", reference(&pixels));
        check_gradient(&reference, &grad, &image, 1e-6, 1e-3);
    }

    #[test]
    fn nnfm_gradient_matches_finite_differences_through_the_random_bank() {
        nnfm_gradient_matches_finite_differences(&random_bank(2));
    }

    #[test]
    fn nnfm_gradient_matches_finite_differences_through_vgg16() {
        nnfm_gradient_matches_finite_differences(&random_vgg(InputConvention::CaffeBgr));
    }

    /// The whole VGG16 stack's backward (ReLUs, pools, preprocessing) against finite
    /// differences of L = sum_l <r_l, relu3_l>, for both input conventions.
    #[test]
    fn vgg16_backward_matches_finite_differences() {
        for input in [InputConvention::CaffeBgr, InputConvention::TorchvisionRgb] {
            let net = random_vgg(input);
            let image = pattern(12, 16, 4);
            let feats = net.features(&image).unwrap();
            assert_eq!(feats.grid(), (3, 4));
            let pixels: Vec<f64> = image.data.iter().map(|&v| v as f64).collect();
            let reference = reference_layers(&net, &pixels, (12, 16));
            for (t, r) in feats.layers.iter().zip(&reference) {
                let worst =
                    t.data.iter().zip(r).map(|(a, b)| (*a as f64 - b).abs() / (1.0 + b.abs())).fold(0.0, f64::max);
                assert!(worst < 1e-3, "im2col forward vs direct f64: relative error {worst}");
            }
            let r: Vec<Tensor> = feats
                .layers
                .iter()
                .enumerate()
                .map(|(l, t)| {
                    let data = pattern(t.data.len() as u32, 1, l as u32).data[..t.data.len()]
                        .iter()
                        .map(|v| v - 0.5)
                        .collect();
                    Tensor { data, ..t.clone() }
                })
                .collect();
            let loss = |rgb: &[f64]| -> f64 {
                reference_layers(&net, rgb, (12, 16))
                    .iter()
                    .zip(&r)
                    .map(|(y, r)| y.iter().zip(&r.data).map(|(a, b)| a * *b as f64).sum::<f64>())
                    .sum()
            };
            let grad = net.backward(&feats, &r).unwrap();
            assert_eq!(grad.len(), 12 * 16 * 3);
            check_gradient(&loss, &grad, &image, 1e-5, 1e-3);
        }
    }
}
