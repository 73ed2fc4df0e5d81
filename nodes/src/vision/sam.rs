//! SAM automatic mask generation through ONNX (encoder + decoder files the user supplies).
//!
//! Contracts (REFERENCE.md), told apart by the encoder's input name:
//! - SAM1 (samexporter / MobileSAM encoder `input_image`, official decoder export): resize the
//!   longest side to 1024, normalise 0..255 RGB with SAM's mean/std, zero-pad to 1024x1024;
//!   prompts in the resized frame; `orig_im_size` float32 (H, W).
//! - SAM2 (encoder `image` -> `high_res_feats_0/1`, `image_embed`): resize to 1024x1024 (SAM2
//!   does not keep the aspect), ImageNet mean/std on 0..1; `orig_im_size` int32.
//!
//! Decoders with `orig_im_size` must return `masks` at the original image size. Channel 0 of a
//! 4-channel output is the single-mask answer and is skipped; the other three are the multimask
//! outputs. The official export takes one prompt per call (its batch dimension is 1), so the
//! grid is decoded one point per call, each with the padding point (0, 0) label -1.
//! samexporter's SAM2 decoder (no `orig_im_size`) takes a batch of prompts (64 per call here),
//! adds the padding point itself and returns three 256x256 logit maps over the 1024 frame,
//! upsampled bilinearly to the image here.
//!
//! Differences from segment-anything's generator, by choice: `min_mask_region_area` drops
//! masks smaller than it (SAM instead removes islands and holes below it and re-runs NMS);
//! box areas count pixels inclusively ((x1 - x0 + 1)(y1 - y0 + 1)).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail, ensure};

use ort::value::DynValue;

use super::onnx::{Dtype, OnnxModel, Port, TensorData};
use super::prep;
use crate::artifact::{Image, LabelMap};

/// SAM's automatic-mask-generator settings (REFERENCE.md gives the defaults) and the paper's
/// rule: keep the largest `parts - 1` masks, the rest of the image is part `parts - 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct SamOptions {
    pub points_per_side: u32,
    pub pred_iou_thresh: f32,
    pub stability_score_thresh: f32,
    pub stability_score_offset: f32,
    pub box_nms_thresh: f32,
    pub min_mask_region_area: u32,
    pub parts: u32,
}

impl Default for SamOptions {
    fn default() -> Self {
        SamOptions {
            points_per_side: 32,
            pred_iou_thresh: 0.88,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            box_nms_thresh: 0.7,
            min_mask_region_area: 0,
            parts: 8,
        }
    }
}

/// The side of SAM's square input frame.
pub const FRAME: u32 = 1024;
const SAM1_MEAN: [f32; 3] = [123.675, 116.28, 103.53];
const SAM1_STD: [f32; 3] = [58.395, 57.12, 57.375];
const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SamContract {
    Sam1,
    Sam2,
}

/// A loaded encoder/decoder pair.
pub struct SamModel {
    pub encoder: PathBuf,
    pub decoder: PathBuf,
    pub contract: SamContract,
    /// Prompts per decoder call: 1, or up to 64 for a decoder with a dynamic batch dimension.
    pub batch: usize,
    low_res: bool,
    enc: OnnxModel,
    dec: OnnxModel,
}

/// Prompts per call for decoders with a dynamic batch dimension (SAM's points_per_batch).
const POINTS_PER_BATCH: usize = 64;
/// Side of the low-resolution mask grid over the 1024 frame.
const LOW_RES: usize = 256;

fn f32_port(name: &str, shape: &[i64]) -> Port {
    Port::new(name, Dtype::F32, shape)
}

fn sam1_encoder_ports() -> (Vec<Port>, Vec<Port>) {
    (vec![f32_port("input_image", &[1, 3, 1024, 1024])], vec![f32_port("image_embeddings", &[1, 256, 64, 64])])
}

fn sam2_encoder_ports() -> (Vec<Port>, Vec<Port>) {
    (
        vec![f32_port("image", &[1, 3, 1024, 1024])],
        vec![
            f32_port("high_res_feats_0", &[1, 32, 256, 256]),
            f32_port("high_res_feats_1", &[1, 64, 128, 128]),
            f32_port("image_embed", &[1, 256, 64, 64]),
        ],
    )
}

fn decoder_prompt_ports() -> Vec<Port> {
    vec![
        f32_port("point_coords", &[1, -1, 2]),
        f32_port("point_labels", &[1, -1]),
        f32_port("mask_input", &[1, 1, 256, 256]),
        f32_port("has_mask_input", &[1]),
    ]
}

/// samexporter's SAM2 decoder: no `orig_im_size`, the padding point added inside, a batch of
/// prompts, three 256x256 multimask logits over the 1024 frame.
fn sam2_low_res_decoder_ports() -> (Vec<Port>, Vec<Port>) {
    let inputs = vec![
        f32_port("image_embed", &[1, 256, 64, 64]),
        f32_port("high_res_feats_0", &[1, 32, 256, 256]),
        f32_port("high_res_feats_1", &[1, 64, 128, 128]),
        f32_port("point_coords", &[-1, -1, 2]),
        f32_port("point_labels", &[-1, -1]),
        f32_port("mask_input", &[-1, 1, 256, 256]),
        f32_port("has_mask_input", &[-1]),
    ];
    (inputs, vec![f32_port("masks", &[-1, -1, 256, 256]), f32_port("iou_predictions", &[-1, -1])])
}

fn decoder_ports(contract: SamContract) -> (Vec<Port>, Vec<Port>) {
    let outputs = vec![f32_port("masks", &[1, -1, -1, -1]), f32_port("iou_predictions", &[1, -1])];
    let mut inputs = match contract {
        SamContract::Sam1 => vec![f32_port("image_embeddings", &[1, 256, 64, 64])],
        SamContract::Sam2 => vec![
            f32_port("image_embed", &[1, 256, 64, 64]),
            f32_port("high_res_feats_0", &[1, 32, 256, 256]),
            f32_port("high_res_feats_1", &[1, 64, 128, 128]),
        ],
    };
    inputs.extend(decoder_prompt_ports());
    inputs.push(match contract {
        SamContract::Sam1 => f32_port("orig_im_size", &[2]),
        SamContract::Sam2 => Port::new("orig_im_size", Dtype::I32, &[2]),
    });
    (inputs, outputs)
}

impl SamModel {
    pub fn load(encoder: &Path, decoder: &Path) -> Result<SamModel> {
        let enc = OnnxModel::open(encoder, "SAM encoder")?;
        let dec = OnnxModel::open(decoder, "SAM decoder")?;
        let contract = if enc.has_input("image") { SamContract::Sam2 } else { SamContract::Sam1 };
        let (want_in, want_out) = match contract {
            SamContract::Sam1 => sam1_encoder_ports(),
            SamContract::Sam2 => sam2_encoder_ports(),
        };
        let label = match contract {
            SamContract::Sam1 => "SAM1 (samexporter/MobileSAM; SAM2's encoder takes `image`)",
            SamContract::Sam2 => "SAM2",
        };
        enc.check("SAM encoder", label, &want_in, &want_out)?;
        let low_res = contract == SamContract::Sam2 && !dec.has_input("orig_im_size");
        let (want_in, want_out) = if low_res { sam2_low_res_decoder_ports() } else { decoder_ports(contract) };
        let label = match (contract, low_res) {
            (SamContract::Sam1, _) => "official SAM1 decoder export (to go with a SAM1 encoder)",
            (SamContract::Sam2, false) => "SAM2 decoder with orig_im_size (to go with a SAM2 encoder)",
            (SamContract::Sam2, true) => "samexporter SAM2 decoder (to go with a SAM2 encoder)",
        };
        dec.check("SAM decoder", label, &want_in, &want_out)?;
        let dynamic_batch = dec.input("point_coords").is_some_and(|p| p.shape[0] < 0);
        let batch = if low_res && dynamic_batch { POINTS_PER_BATCH } else { 1 };
        Ok(SamModel {
            encoder: encoder.to_path_buf(),
            decoder: decoder.to_path_buf(),
            contract,
            batch,
            low_res,
            enc,
            dec,
        })
    }

    /// Parts of `image` as a label map named `name`.
    pub fn segment(&mut self, image: &Image, name: &str, opts: &SamOptions) -> Result<LabelMap> {
        let masks = self.generate_masks(image, name, opts)?;
        Ok(masks_to_labels(&masks, opts.parts, image.width, image.height, name))
    }

    /// SAM's automatic masks of `image` after IoU, stability, NMS and area filtering, in NMS order.
    pub fn generate_masks(&mut self, image: &Image, name: &str, opts: &SamOptions) -> Result<Vec<Mask>> {
        check_options(opts)?;
        ensure!(image.width > 0 && image.height > 0, "image '{name}' is empty");
        ensure!(matches!(image.channels, 1..=4), "image '{name}' has {} channels", image.channels);
        let (w, h) = (image.width, image.height);
        let (sx, sy, encoded) = self.preprocess(image);
        let enc_outputs: &[&str] = match self.contract {
            SamContract::Sam1 => &["image_embeddings"],
            SamContract::Sam2 => &["image_embed", "high_res_feats_0", "high_res_feats_1"],
        };
        let frame = TensorData::F32(vec![1, 3, FRAME as i64, FRAME as i64], encoded);
        let input_name = if self.contract == SamContract::Sam1 { "input_image" } else { "image" };
        let features = self.enc.run(vec![(input_name, frame)], enc_outputs)?;

        let mut candidates = Vec::new();
        let points = prompt_points(opts.points_per_side, w, h, sx, sy);
        if self.low_res {
            let mut fixed: Vec<(&str, DynValue)> = Vec::new();
            for (&name, f) in enc_outputs.iter().zip(features) {
                let shape = f.shape.iter().map(|&d| d as i64).collect();
                fixed.push((name, TensorData::F32(shape, f.data).into_value()?));
            }
            let upsample = Upsampler::new(LOW_RES, LOW_RES, w as usize, h as usize);
            // One positive point per prompt; this export appends the padding point itself.
            for chunk in points.chunks(self.batch) {
                let b = chunk.len();
                let coords: Vec<f32> = chunk.iter().flatten().copied().collect();
                let call = [
                    ("point_coords", TensorData::F32(vec![b as i64, 1, 2], coords).into_value()?),
                    ("point_labels", TensorData::F32(vec![b as i64, 1], vec![1.0; b]).into_value()?),
                    (
                        "mask_input",
                        TensorData::F32(vec![b as i64, 1, 256, 256], vec![0.0; b * 256 * 256]).into_value()?,
                    ),
                    ("has_mask_input", TensorData::F32(vec![b as i64], vec![0.0; b]).into_value()?),
                ];
                let mut inputs: Vec<(&str, &DynValue)> = fixed.iter().map(|(n, v)| (*n, v)).collect();
                inputs.extend(call.iter().map(|(n, v)| (*n, v)));
                let out = self.dec.run_values(&inputs, &["masks", "iou_predictions"])?;
                let (masks, ious) = (&out[0], &out[1]);
                let s = &masks.shape;
                let c = s.get(1).copied().unwrap_or(0);
                if s.len() != 4 || s[0] != b || s[2] != LOW_RES || s[3] != LOW_RES || ious.data.len() != b * c {
                    bail!(
                        "SAM decoder {} returned masks {:?} and {} IoU predictions for {b} prompts; expected [{b}, C, 256, 256] and {b} x C",
                        self.decoder.display(),
                        s,
                        ious.data.len()
                    );
                }
                let plane = LOW_RES * LOW_RES;
                for i in 0..b * c {
                    let full = upsample.apply(&masks.data[i * plane..(i + 1) * plane]);
                    consider(&full, ious.data[i], w, h, opts, &mut candidates);
                }
            }
            return Ok(finish(candidates, opts));
        }

        // Everything but the prompt is the same for every call: made once.
        let mut fixed: Vec<(&str, DynValue)> = Vec::new();
        // Encoder outputs feed the decoder inputs of the same name.
        for (&name, f) in enc_outputs.iter().zip(features) {
            let shape = f.shape.iter().map(|&d| d as i64).collect();
            fixed.push((name, TensorData::F32(shape, f.data).into_value()?));
        }
        fixed.push(("mask_input", TensorData::F32(vec![1, 1, 256, 256], vec![0.0; 256 * 256]).into_value()?));
        fixed.push(("has_mask_input", TensorData::F32(vec![1], vec![0.0]).into_value()?));
        fixed.push(match self.contract {
            SamContract::Sam1 => ("orig_im_size", TensorData::F32(vec![2], vec![h as f32, w as f32]).into_value()?),
            SamContract::Sam2 => ("orig_im_size", TensorData::I32(vec![2], vec![h as i32, w as i32]).into_value()?),
        });
        // One positive point and the padding point (0, 0) with label -1 (no box prompt).
        let labels = TensorData::F32(vec![1, 2], vec![1.0, -1.0]).into_value()?;

        for point in points {
            let coords = TensorData::F32(vec![1, 2, 2], vec![point[0], point[1], 0.0, 0.0]).into_value()?;
            let mut inputs: Vec<(&str, &DynValue)> = fixed.iter().map(|(n, v)| (*n, v)).collect();
            inputs.push(("point_coords", &coords));
            inputs.push(("point_labels", &labels));
            let out = self.dec.run_values(&inputs, &["masks", "iou_predictions"])?;
            let (masks, ious) = (&out[0], &out[1]);
            let channels = check_decoder_output(&self.decoder, masks, ious, w, h)?;
            let plane = w as usize * h as usize;
            for c in channels {
                consider(&masks.data[c * plane..(c + 1) * plane], ious.data[c], w, h, opts, &mut candidates);
            }
        }
        Ok(finish(candidates, opts))
    }

    /// The encoder input and the scale from original pixels to the 1024 frame (x, y).
    fn preprocess(&self, image: &Image) -> (f32, f32, Vec<f32>) {
        let f = FRAME as usize;
        match self.contract {
            SamContract::Sam1 => {
                let (rw, rh) = resized_size(image.width, image.height, FRAME);
                let rgb = prep::rgb_resized(image, rw, rh);
                let data = prep::normalised_planar(&rgb, rw as usize, rh as usize, 255.0, SAM1_MEAN, SAM1_STD, (f, f));
                (rw as f32 / image.width as f32, rh as f32 / image.height as f32, data)
            }
            SamContract::Sam2 => {
                let rgb = prep::rgb_resized(image, FRAME, FRAME);
                let data = prep::normalised_planar(&rgb, f, f, 1.0, IMAGENET_MEAN, IMAGENET_STD, (f, f));
                (FRAME as f32 / image.width as f32, FRAME as f32 / image.height as f32, data)
            }
        }
    }
}

/// Keeps a mask candidate that passes the IoU and stability filters.
fn consider(logits: &[f32], iou: f32, w: u32, h: u32, opts: &SamOptions, out: &mut Vec<Mask>) {
    if iou <= opts.pred_iou_thresh || stability_score(logits, opts.stability_score_offset) < opts.stability_score_thresh
    {
        return;
    }
    let mask = Mask::from_logits(logits, w, h, iou);
    if mask.area > 0 {
        out.push(mask);
    }
}

/// Box NMS by predicted IoU, then the minimum area.
fn finish(candidates: Vec<Mask>, opts: &SamOptions) -> Vec<Mask> {
    let boxes: Vec<[u32; 4]> = candidates.iter().map(|m| m.bbox).collect();
    let scores: Vec<f32> = candidates.iter().map(|m| m.score).collect();
    let keep = nms(&boxes, &scores, opts.box_nms_thresh);
    let mut slots: Vec<Option<Mask>> = candidates.into_iter().map(Some).collect();
    keep.into_iter().filter_map(|i| slots[i].take()).filter(|m| m.area >= opts.min_mask_region_area as usize).collect()
}

/// Bilinear resampling of a `sw` x `sh` grid to `dw` x `dh` (align_corners false, edges
/// clamped), as torch's interpolate that SAM uses to upscale its low-resolution logits.
pub struct Upsampler {
    src: (usize, usize),
    xs: Vec<(usize, usize, f32)>,
    ys: Vec<(usize, usize, f32)>,
}

impl Upsampler {
    pub fn new(sw: usize, sh: usize, dw: usize, dh: usize) -> Upsampler {
        let taps = |s: usize, d: usize| -> Vec<(usize, usize, f32)> {
            (0..d)
                .map(|i| {
                    let pos = ((i as f64 + 0.5) * s as f64 / d as f64 - 0.5).max(0.0);
                    let i0 = (pos.floor() as usize).min(s - 1);
                    let i1 = (i0 + 1).min(s - 1);
                    (i0, i1, (pos - i0 as f64) as f32)
                })
                .collect()
        };
        Upsampler { src: (sw, sh), xs: taps(sw, dw), ys: taps(sh, dh) }
    }

    pub fn apply(&self, src: &[f32]) -> Vec<f32> {
        let sw = self.src.0;
        let mut out = Vec::with_capacity(self.xs.len() * self.ys.len());
        for &(y0, y1, fy) in &self.ys {
            let (r0, r1) = (&src[y0 * sw..(y0 + 1) * sw], &src[y1 * sw..(y1 + 1) * sw]);
            for &(x0, x1, fx) in &self.xs {
                let top = r0[x0] + (r0[x1] - r0[x0]) * fx;
                let bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
                out.push(top + (bottom - top) * fy);
            }
        }
        out
    }
}

fn check_options(opts: &SamOptions) -> Result<()> {
    ensure!(opts.points_per_side >= 1, "points_per_side must be at least 1");
    ensure!(opts.parts >= 1, "parts must be at least 1");
    ensure!(opts.stability_score_offset >= 0.0, "stability_score_offset must not be negative");
    Ok(())
}

/// Which mask channels to use; errors unless the output is masks [1,C,H,W], ious [1,C].
fn check_decoder_output(
    path: &Path,
    masks: &super::onnx::Output,
    ious: &super::onnx::Output,
    w: u32,
    h: u32,
) -> Result<std::ops::Range<usize>> {
    let s = &masks.shape;
    if s.len() != 4 || s[0] != 1 || s[2] != h as usize || s[3] != w as usize {
        bail!(
            "SAM decoder {} returned masks of shape {:?}; expected [1, C, {h}, {w}] (the image size)",
            path.display(),
            s
        );
    }
    let c = s[1];
    if c == 0 || ious.data.len() != c {
        bail!("SAM decoder {} returned {} masks but {} IoU predictions", path.display(), c, ious.data.len());
    }
    // 4 = single-mask answer + 3 multimask; 3 = multimask only; 1 = single.
    Ok(if c == 4 { 1..4 } else { 0..c })
}

/// Size after resizing the longest side to `long` (round half up), as SAM's ResizeLongestSide.
pub fn resized_size(width: u32, height: u32, long: u32) -> (u32, u32) {
    let scale = long as f64 / width.max(height) as f64;
    let side = |v: u32| ((v as f64 * scale + 0.5).floor() as u32).max(1);
    (side(width), side(height))
}

/// SAM's grid of `n * n` points in 0..1, at linspace(1/2n, 1 - 1/2n), rows of x for each y.
pub fn point_grid(n: u32) -> Vec<[f32; 2]> {
    let step = 1.0 / n as f64;
    let at = |i: u32| (step / 2.0 + i as f64 * step) as f32;
    (0..n).flat_map(|j| (0..n).map(move |i| [at(i), at(j)])).collect()
}

/// The grid as prompts in the 1024 frame: grid * (width, height) in original pixels, times the
/// frame scale (sx, sy).
pub fn prompt_points(n: u32, width: u32, height: u32, sx: f32, sy: f32) -> Vec<[f32; 2]> {
    point_grid(n).into_iter().map(|[x, y]| [x * width as f32 * sx, y * height as f32 * sy]).collect()
}

/// `#(logit > offset) / #(logit > -offset)` (mask threshold 0); 0 for an empty union.
pub fn stability_score(logits: &[f32], offset: f32) -> f32 {
    let (mut inter, mut union) = (0usize, 0usize);
    for &l in logits {
        inter += (l > offset) as usize;
        union += (l > -offset) as usize;
    }
    if union == 0 { 0.0 } else { inter as f32 / union as f32 }
}

/// A binary mask over the original image, bit-packed row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    bits: Vec<u64>,
    pub area: usize,
    /// x0, y0, x1, y1, inclusive; all zero for an empty mask.
    pub bbox: [u32; 4],
    /// The decoder's predicted IoU.
    pub score: f32,
}

impl Mask {
    pub fn from_fn(width: u32, height: u32, score: f32, inside: impl Fn(u32, u32) -> bool) -> Mask {
        let n = width as usize * height as usize;
        let mut bits = vec![0u64; n.div_ceil(64)];
        let (mut area, mut bbox) = (0usize, [u32::MAX, u32::MAX, 0, 0]);
        for y in 0..height {
            for x in 0..width {
                if inside(x, y) {
                    let i = y as usize * width as usize + x as usize;
                    bits[i / 64] |= 1 << (i % 64);
                    area += 1;
                    bbox = [bbox[0].min(x), bbox[1].min(y), bbox[2].max(x), bbox[3].max(y)];
                }
            }
        }
        if area == 0 {
            bbox = [0; 4];
        }
        Mask { width, height, bits, area, bbox, score }
    }

    /// Pixels whose logit is above 0.
    pub fn from_logits(logits: &[f32], width: u32, height: u32, score: f32) -> Mask {
        Mask::from_fn(width, height, score, |x, y| logits[y as usize * width as usize + x as usize] > 0.0)
    }

    pub fn get(&self, x: u32, y: u32) -> bool {
        let i = y as usize * self.width as usize + x as usize;
        self.bits[i / 64] >> (i % 64) & 1 == 1
    }
}

/// IoU of two inclusive pixel boxes.
pub fn box_iou(a: [u32; 4], b: [u32; 4]) -> f32 {
    let area = |r: [u32; 4]| (r[2] - r[0] + 1) as f64 * (r[3] - r[1] + 1) as f64;
    let (x0, y0, x1, y1) = (a[0].max(b[0]), a[1].max(b[1]), a[2].min(b[2]), a[3].min(b[3]));
    let inter = if x1 >= x0 && y1 >= y0 { (x1 - x0 + 1) as f64 * (y1 - y0 + 1) as f64 } else { 0.0 };
    (inter / (area(a) + area(b) - inter)) as f32
}

/// Greedy box NMS: indices kept, by descending score (ties: lower index first); a box is
/// dropped when its IoU with a kept one is above `thresh`.
pub fn nms(boxes: &[[u32; 4]], scores: &[f32], thresh: f32) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.iter().all(|&k| box_iou(boxes[k], boxes[i]) <= thresh) {
            keep.push(i);
        }
    }
    keep
}

/// The paper's rule: the largest `parts - 1` masks are parts, everything else is one more part.
/// Where masks overlap the smaller (more specific) one wins. Labels are renumbered 0..count by
/// decreasing pixel area (ties: the larger mask first, the rest last); empty parts are dropped.
pub fn masks_to_labels(masks: &[Mask], parts: u32, width: u32, height: u32, name: &str) -> LabelMap {
    let mut by_area: Vec<usize> = (0..masks.len()).collect();
    by_area.sort_by(|&a, &b| masks[b].area.cmp(&masks[a].area).then(a.cmp(&b)));
    by_area.truncate(parts.saturating_sub(1) as usize);
    let rest = by_area.len() as u32;
    let mut map = LabelMap::new(name, width, height, rest + 1);
    map.data.fill(rest);
    for (rank, &m) in by_area.iter().enumerate() {
        let mask = &masks[m];
        debug_assert_eq!((mask.width, mask.height), (width, height));
        for y in mask.bbox[1]..=mask.bbox[3].min(height.saturating_sub(1)) {
            for x in mask.bbox[0]..=mask.bbox[2].min(width.saturating_sub(1)) {
                if mask.get(x, y) {
                    map.data[y as usize * width as usize + x as usize] = rank as u32;
                }
            }
        }
    }
    let mut counts = vec![0usize; rest as usize + 1];
    for &l in &map.data {
        counts[l as usize] += 1;
    }
    let mut order: Vec<usize> = (0..counts.len()).filter(|&l| counts[l] > 0).collect();
    order.sort_by(|&a, &b| counts[b].cmp(&counts[a]).then(a.cmp(&b)));
    let mut new_id = vec![0u32; counts.len()];
    for (id, &old) in order.iter().enumerate() {
        new_id[old] = id as u32;
    }
    for l in &mut map.data {
        *l = new_id[*l as usize];
    }
    map.count = order.len() as u32;
    map
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_rounds_half_up_like_sam() {
        assert_eq!(resized_size(1000, 500, 1024), (1024, 512));
        // 3 * 1024 / 2048 = 1.5 rounds up to 2
        assert_eq!(resized_size(2048, 3, 1024), (1024, 2));
        assert_eq!(resized_size(800, 800, 1024), (1024, 1024));
    }

    #[test]
    fn grid_is_linspace_half_step_rows_of_x() {
        let g = point_grid(4);
        assert_eq!(g.len(), 16);
        assert_eq!(g[0], [0.125, 0.125]);
        assert_eq!(g[1], [0.375, 0.125]);
        assert_eq!(g[4], [0.125, 0.375]);
        assert_eq!(g[15], [0.875, 0.875]);
        assert_eq!(point_grid(1), vec![[0.5, 0.5]]);
        let p = prompt_points(2, 200, 100, 2.0, 3.0);
        assert_eq!(p, vec![[100.0, 75.0], [300.0, 75.0], [100.0, 225.0], [300.0, 225.0]]);
    }

    #[test]
    fn stability_counts_logits_above_plus_and_minus_offset() {
        let logits = [-2.0, -0.5, 0.5, 1.5, 3.0, -1.0, 1.0];
        // > 1: 1.5, 3.0 -> 2; > -1: -0.5, 0.5, 1.5, 3.0, 1.0 -> 5
        assert_eq!(stability_score(&logits, 1.0), 0.4);
        assert_eq!(stability_score(&logits, 0.0), 1.0);
        assert_eq!(stability_score(&logits, 0.75), 3.0 / 5.0);
        assert_eq!(stability_score(&[-5.0; 4], 1.0), 0.0);
    }

    #[test]
    fn nms_keeps_best_and_drops_overlaps_above_threshold() {
        let boxes = [[0, 0, 9, 9], [1, 0, 10, 9], [20, 20, 29, 29], [0, 0, 4, 9]];
        let scores = [0.9, 0.95, 0.5, 0.99];
        assert!((box_iou(boxes[0], boxes[1]) - 90.0 / 110.0).abs() < 1e-6);
        assert!((box_iou(boxes[0], boxes[3]) - 0.5).abs() < 1e-6);
        assert_eq!(box_iou(boxes[0], boxes[2]), 0.0);
        // 3 first (0.99), then 1 (IoU with 3 = 45/110 kept), 0 (IoU with 1 = 0.82 dropped), 2.
        assert_eq!(nms(&boxes, &scores, 0.7), vec![3, 1, 2]);
        assert_eq!(nms(&boxes, &scores, 0.3), vec![3, 2]);
        assert_eq!(nms(&boxes, &scores, 1.0), vec![3, 1, 0, 2]);
    }

    #[test]
    fn upsampling_matches_torch_bilinear_without_aligned_corners() {
        // 2x1 -> 4x1: positions -0.25 (clamped), 0.25, 0.75, 1.25 (clamped)
        let up = Upsampler::new(2, 1, 4, 1);
        assert_eq!(up.apply(&[0.0, 4.0]), vec![0.0, 1.0, 3.0, 4.0]);
        let same = Upsampler::new(3, 2, 3, 2);
        assert_eq!(same.apply(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        // 4 -> 2 picks the midpoints of pairs
        assert_eq!(Upsampler::new(4, 1, 2, 1).apply(&[0.0, 2.0, 4.0, 6.0]), vec![1.0, 5.0]);
    }

    #[test]
    fn mask_bits_area_and_box() {
        let m = Mask::from_fn(70, 3, 0.9, |x, y| (60..66).contains(&x) && y == 2);
        assert_eq!(m.area, 6);
        assert_eq!(m.bbox, [60, 2, 65, 2]);
        assert!(m.get(63, 2) && !m.get(63, 1) && !m.get(59, 2));
        assert_eq!(Mask::from_logits(&[-1.0, 0.0, 0.1, 2.0], 2, 2, 1.0).area, 2);
    }

    #[test]
    fn n_mask_rule_keeps_largest_and_lumps_the_rest() {
        let (w, h) = (10, 10);
        let rect = |x0: u32, x1: u32, y0: u32, y1: u32| {
            Mask::from_fn(w, h, 1.0, move |x, y| (x0..x1).contains(&x) && (y0..y1).contains(&y))
        };
        // areas: left half 50, top-right block 20, small 4 inside the left half, tiny 2
        let masks = vec![rect(8, 10, 0, 1), rect(0, 5, 0, 10), rect(1, 3, 1, 3), rect(5, 10, 0, 4), rect(9, 10, 8, 10)];
        let map = masks_to_labels(&masks, 4, w, h, "view");
        assert_eq!(map.name, "view");
        assert_eq!(map.count, 4);
        let count = |l: u32| map.data.iter().filter(|&&v| v == l).count();
        // left half minus the small square (46) > rest (30) > top-right (20) > small (4)
        assert_eq!([count(0), count(1), count(2), count(3)], [46, 30, 20, 4]);
        assert_eq!(map.data[11], 3); // the small square wins over the left half
        assert_eq!(map.data[99], 1); // the tiny mask is not among the largest 3: rest
        assert_eq!(map.data[9], 2);
        // parts = 1: everything is one part; no masks: one part
        assert_eq!(masks_to_labels(&masks, 1, w, h, "v").count, 1);
        let empty = masks_to_labels(&[], 5, w, h, "v");
        assert_eq!((empty.count, empty.data.iter().all(|&l| l == 0)), (1, true));
        // masks that cover everything: no rest part
        let full = masks_to_labels(&[rect(0, 10, 0, 10)], 3, w, h, "v");
        assert_eq!(full.count, 1);
    }
}
