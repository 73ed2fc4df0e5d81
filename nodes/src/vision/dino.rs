//! DINO / DINOv2 dense features through ONNX (an export the user supplies).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

use crate::artifact::{FeatureMap, Image};

#[derive(Clone, Debug, PartialEq)]
pub struct DinoOptions {
    /// Longest image side fed to the network, rounded down to a multiple of the patch size.
    pub resolution: u32,
}

/// A loaded DINO export.
pub struct DinoModel {
    pub path: PathBuf,
}

impl DinoModel {
    pub fn load(path: &Path) -> Result<DinoModel> {
        bail!("the DINO ONNX backend is not built yet ({})", path.display())
    }

    /// Patch-grid descriptors of `image` (CLS and register tokens dropped), named `name`.
    pub fn embed(&mut self, image: &Image, name: &str, opts: &DinoOptions) -> Result<FeatureMap> {
        let _ = (image, opts);
        bail!("the DINO ONNX backend is not built yet (image '{name}')")
    }
}
