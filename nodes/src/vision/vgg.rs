//! VGG16's convolution stack (torchvision `vgg16().features` layout) on the CPU, from a
//! safetensors file such as `vgg16_hed.safetensors` (see /work/shared/models/README.md),
//! forward with saved activations and backward to the input image (the NNFM texture loss
//! needs dL/d(image) through relu3_x; no weight gradients). Kernels: [`super::conv`].
//!
//! Input convention ([`InputConvention`]): the HED file wants Caffe input (BGR, 0..255, minus
//! the ImageNet BGR mean); torchvision's VGG16 wants RGB 0..1 normalised by the ImageNet mean
//! and std. A file says which in its safetensors metadata (`"input": "caffe_bgr"` or
//! `"torchvision_rgb"`); without that key, a file holding HED's side outputs (`fuse.weight`) is
//! Caffe and any other file torchvision (what docs/texture.md's one-line export writes).
//! Both are per-channel affine maps of the image, so their gradient is a per-channel scale.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

pub use super::conv::{Conv3x3, Tensor};
use super::conv::{backward_weights, conv3x3_relu, conv3x3_relu_backward, max_pool2, max_pool2_backward};
use crate::artifact::Image;
use crate::vision::lab::rgb_of;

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
/// torchvision's ImageNet normalisation (R, G, B) of 0..1 input.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How an RGB 0..1 image becomes the network input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputConvention {
    /// Caffe / HED: BGR, 0..255, minus [`BGR_MEAN`].
    CaffeBgr,
    /// torchvision: RGB, (v - [`IMAGENET_MEAN`]) / [`IMAGENET_STD`].
    TorchvisionRgb,
}

impl InputConvention {
    /// For network channel c: (source RGB channel, scale, offset): input = scale * rgb + offset.
    pub fn affine(self) -> InputAffine {
        match self {
            InputConvention::CaffeBgr => [2usize, 1, 0].map(|src| (src, 255.0, -BGR_MEAN[2 - src])),
            InputConvention::TorchvisionRgb => {
                [0usize, 1, 2].map(|c| (c, 1.0 / IMAGENET_STD[c], -IMAGENET_MEAN[c] / IMAGENET_STD[c]))
            }
        }
    }

    /// The metadata value naming this convention.
    pub fn key(self) -> &'static str {
        match self {
            InputConvention::CaffeBgr => "caffe_bgr",
            InputConvention::TorchvisionRgb => "torchvision_rgb",
        }
    }

    /// What `file` declares or implies (see the module doc).
    fn of_file(st: &safetensors::SafeTensors, metadata: Option<&str>, file: &Path) -> Result<InputConvention> {
        match metadata {
            Some("caffe_bgr") => Ok(InputConvention::CaffeBgr),
            Some("torchvision_rgb") => Ok(InputConvention::TorchvisionRgb),
            Some(other) => bail!(
                "{}: metadata \"input\" is '{other}', expected \"caffe_bgr\" or \"torchvision_rgb\"",
                file.display()
            ),
            None if st.tensor("fuse.weight").is_ok() => Ok(InputConvention::CaffeBgr),
            None => Ok(InputConvention::TorchvisionRgb),
        }
    }
}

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
    pub input: InputConvention,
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
        Vgg16::load_to(path, "relu5_3")
    }

    /// Loads the convolutions up to layer `last` (the file needs only those).
    pub fn load_to(path: &Path, last: &str) -> Result<Vgg16> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read VGG16 weights {}", path.display()))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e}", path.display()))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e}", path.display()))?;
        let declared = meta.metadata().as_ref().and_then(|m| m.get("input")).map(String::as_str);
        let input = InputConvention::of_file(&st, declared, path)?;
        Vgg16::from_safetensors_to(&st, path, input, last)
    }

    /// All 13 convolutions of an opened file, with the convention it implies.
    pub fn from_safetensors(st: &safetensors::SafeTensors, path: &Path) -> Result<Vgg16> {
        Vgg16::from_safetensors_to(st, path, InputConvention::of_file(st, None, path)?, "relu5_3")
    }

    pub fn from_safetensors_to(
        st: &safetensors::SafeTensors,
        path: &Path,
        input: InputConvention,
        last: &str,
    ) -> Result<Vgg16> {
        let stop = layer_index(last)?;
        let mut convs = Vec::with_capacity(stop + 1);
        let mut inputs = 3;
        for (k, &(name, index, pool)) in LAYERS.iter().enumerate().take(stop + 1) {
            let outputs = match k {
                0 | 1 => 64,
                2 | 3 => 128,
                4..=6 => 256,
                _ => 512,
            };
            let weight = read_f32(st, path, &format!("features.{index}.weight"), &[outputs, inputs, 3, 3])?;
            let bias = read_f32(st, path, &format!("features.{index}.bias"), &[outputs])?;
            convs.push(Conv3x3 { name, inputs, outputs, weight, bias, pool });
            inputs = outputs;
        }
        Ok(Vgg16 { convs, input })
    }

    /// The network input for `img` (RGB display values, clamped to 0..1).
    pub fn preprocess(&self, img: &Image) -> Tensor {
        preprocess(img, self.input.affine())
    }

    /// Runs the stack up to and including layer `last` (a [`LAYERS`] name), keeping every
    /// post-ReLU activation (before pooling).
    pub fn forward(&self, input: &Tensor, last: &str) -> Result<Activations> {
        let stop = layer_index(last)?;
        ensure!(
            stop < self.convs.len(),
            "these VGG16 weights were loaded only up to {}",
            LAYERS[self.convs.len() - 1].0
        );
        ensure!(input.channels == 3, "VGG16 input has {} channels, expected 3", input.channels);
        Ok(Activations { layers: forward_stack(&self.convs[..=stop], input) })
    }
}

fn layer_index(name: &str) -> Result<usize> {
    match LAYERS.iter().position(|l| l.0 == name) {
        Some(k) => Ok(k),
        None => bail!("VGG16 has no layer '{name}' (layers: {})", LAYERS.map(|l| l.0).join(", ")),
    }
}

/// Per network input channel: (source RGB channel, scale, offset), see
/// [`InputConvention::affine`].
pub type InputAffine = [(usize, f32, f32); 3];

/// The network input for `img` (RGB clamped to 0..1) under `affine`.
pub fn preprocess(img: &Image, affine: InputAffine) -> Tensor {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut t = Tensor::zeros(3, h, w);
    for i in 0..w * h {
        let rgb = rgb_of(img, i);
        for (c, &(src, scale, offset)) in affine.iter().enumerate() {
            t.data[c * w * h + i] = rgb[src].clamp(0.0, 1.0) * scale + offset;
        }
    }
    t
}

/// dL/d(rgb), interleaved h*w*3, from dL/d(network input): the affine map's scale, and no
/// gradient where the clamp to 0..1 was active.
pub fn preprocess_backward(img: &Image, affine: InputAffine, d_input: &Tensor) -> Vec<f32> {
    let hw = img.pixel_count();
    assert_eq!(d_input.data.len(), 3 * hw, "preprocess gradient shape");
    let mut d = vec![0.0f32; hw * 3];
    for i in 0..hw {
        let rgb = rgb_of(img, i);
        for (c, &(src, scale, _)) in affine.iter().enumerate() {
            if (0.0..=1.0).contains(&rgb[src]) {
                d[i * 3 + src] = scale * d_input.data[c * hw + i];
            }
        }
    }
    d
}

/// Runs conv+ReLU layers in order (a 2x2 max-pool between a layer with `pool` and the next),
/// returning every layer's post-ReLU output (before its pool).
pub fn forward_stack(convs: &[Conv3x3], input: &Tensor) -> Vec<(&'static str, Tensor)> {
    let mut layers: Vec<(&'static str, Tensor)> = Vec::with_capacity(convs.len());
    for (k, conv) in convs.iter().enumerate() {
        let y = match layers.last() {
            None => conv3x3_relu(input, conv),
            Some((_, prev)) if convs[k - 1].pool => conv3x3_relu(&max_pool2(prev), conv),
            Some((_, prev)) => conv3x3_relu(prev, conv),
        };
        layers.push((conv.name, y));
    }
    layers
}

/// dL/d(input) of [`forward_stack`] given its saved `layers` and dL/d(output) of some of
/// them (`grads[k]` for layer k; `None` = no loss term there). No weight gradients.
pub fn backward_stack(convs: &[Conv3x3], layers: &[&Tensor], grads: &[Option<Tensor>]) -> Result<Tensor> {
    ensure!(layers.len() == convs.len() && grads.len() == convs.len(), "backward: one gradient slot per layer");
    let Some(top) = grads.iter().rposition(Option::is_some) else { bail!("backward: no layer has a gradient") };
    let mut dy = grads[top].clone().expect("checked");
    for k in (0..=top).rev() {
        let (name, y) = (convs[k].name, layers[k]);
        ensure!(
            dy.same_shape(y),
            "backward: gradient of {name} is {}x{}x{}, the layer is {}x{}x{}",
            dy.channels,
            dy.height,
            dy.width,
            y.channels,
            y.height,
            y.width
        );
        let dx = conv3x3_relu_backward(y, &dy, &convs[k], &backward_weights(&convs[k]));
        if k == 0 {
            return Ok(dx);
        }
        dy = if convs[k - 1].pool { max_pool2_backward(layers[k - 1], &dx) } else { dx };
        if let Some(g) = &grads[k - 1] {
            ensure!(g.same_shape(&dy), "backward: gradient of {} has the wrong shape", convs[k - 1].name);
            dy.data.iter_mut().zip(&g.data).for_each(|(a, b)| *a += b);
        }
    }
    unreachable!("the loop returns at layer 0")
}
