//! SAM automatic mask generation through ONNX (encoder + decoder files the user supplies).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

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

/// A loaded encoder/decoder pair.
pub struct SamModel {
    pub encoder: PathBuf,
    pub decoder: PathBuf,
}

impl SamModel {
    pub fn load(encoder: &Path, decoder: &Path) -> Result<SamModel> {
        bail!("the SAM ONNX backend is not built yet ({}, {})", encoder.display(), decoder.display())
    }

    /// Parts of `image` as a label map named `name`.
    pub fn segment(&mut self, image: &Image, name: &str, opts: &SamOptions) -> Result<LabelMap> {
        let _ = (image, opts);
        bail!("the SAM ONNX backend is not built yet (image '{name}')")
    }
}
