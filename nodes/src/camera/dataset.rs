//! Opening a dataset folder or file: format detection, options shared by every loader,
//! and the per-view image step (decode, composite, size check, downscale).

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

use super::downscale::{DOWNSCALE_FACTORS, downscale_image};
use super::{Camera, colmap, transforms_json};
use crate::artifact::{Image, View};

/// How to load a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetOptions {
    /// Integer downscale factor (1, 2, 4 or 8): images are box-filtered, intrinsics divided
    /// (see [`Camera::scaled`]).
    pub downscale: u32,
    /// Colour behind transparent pixels (display values 0..1).
    pub background: [f32; 3],
    /// Decode the images (false: cameras only, images are not read beyond their headers).
    pub load_images: bool,
    /// Leave out views whose image file is missing (with a warning) instead of failing.
    pub skip_missing: bool,
    /// Images with an alpha channel stay RGBA (straight alpha) instead of being composited,
    /// so training can re-composite them (random backgrounds). Opaque images stay RGB.
    pub keep_alpha: bool,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        DatasetOptions {
            downscale: 1,
            background: [1.0, 1.0, 1.0],
            load_images: true,
            skip_missing: false,
            keep_alpha: false,
        }
    }
}

impl DatasetOptions {
    pub fn check(&self) -> Result<()> {
        ensure!(
            DOWNSCALE_FACTORS.contains(&self.downscale),
            "downscale {} is not one of {DOWNSCALE_FACTORS:?}",
            self.downscale
        );
        ensure!(
            self.background.iter().all(|v| (0.0..=1.0).contains(v)),
            "background {:?} has a component outside 0..1",
            self.background
        );
        Ok(())
    }
}

/// A sparse point cloud for initialising training: positions and colours (0..1).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Points3D {
    pub xyz: Vec<[f32; 3]>,
    pub rgb: Vec<[f32; 3]>,
}

/// Which loader read a dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetFormat {
    TransformsJson,
    Colmap,
}

/// A loaded dataset: views in a stable order, the sparse points when the format has them,
/// and warnings (ignored distortion, skipped frames) for the caller to show.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub format: DatasetFormat,
    pub views: Vec<View>,
    pub points: Option<Points3D>,
    pub warnings: Vec<String>,
    /// Every file the dataset is read from (camera files, images, masks, point
    /// clouds), so writers can refuse to overwrite any of them.
    pub files: Vec<PathBuf>,
}

/// Open `path`: a transforms.json file, a folder containing transforms.json, or a COLMAP
/// dataset (a folder with `sparse/0/`, `sparse/` or the model folder itself, images in
/// `images/`).
pub fn open_dataset(path: &Path, opts: &DatasetOptions) -> Result<Dataset> {
    opts.check()?;
    match detect(path)? {
        Detected::Transforms(json) => transforms_json::load(&json, opts),
        Detected::Colmap(layout) => colmap::load(&layout, opts),
    }
}

/// The views of a dataset; warnings go to stderr. Use [`open_dataset`] to handle them yourself.
pub fn load_dataset(path: &Path, opts: &DatasetOptions) -> Result<Vec<View>> {
    let ds = open_dataset(path, opts)?;
    for w in &ds.warnings {
        eprintln!("warning: {w}");
    }
    Ok(ds.views)
}

/// The sparse points of a dataset (COLMAP points3D, or the PLY a transforms.json names in
/// `ply_file_path`), without reading any image; None when the dataset has none.
pub fn load_points(path: &Path) -> Result<Option<Points3D>> {
    match detect(path)? {
        Detected::Transforms(json) => transforms_json::load_points(&json),
        Detected::Colmap(layout) => colmap::load_points(&layout),
    }
}

enum Detected {
    Transforms(PathBuf),
    Colmap(colmap::Layout),
}

fn detect(path: &Path) -> Result<Detected> {
    let meta = std::fs::metadata(path).with_context(|| format!("dataset {} not found", path.display()))?;
    if meta.is_file() {
        ensure!(
            path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")),
            "dataset {} is a file but not a .json transforms file; give a transforms.json or a dataset folder",
            path.display()
        );
        return Ok(Detected::Transforms(path.to_path_buf()));
    }
    let json = path.join("transforms.json");
    if json.is_file() {
        return Ok(Detected::Transforms(json));
    }
    if let Some(layout) = colmap::Layout::find(path)? {
        return Ok(Detected::Colmap(layout));
    }
    bail!(
        "{} is not a dataset: no transforms.json, and no COLMAP model (cameras.bin/.txt) in it, in sparse/0/ or in sparse/",
        path.display()
    )
}

/// Where a view's image is, and what size the cameras expect (None: take it from the file).
pub(crate) struct ImageJob {
    pub path: PathBuf,
    pub expected_size: Option<(u32, u32)>,
}

/// Read an image for a view: decode, composite onto the background, check its size, downscale.
/// Returns the full-resolution size (before downscaling) and the image when loaded.
pub(crate) fn load_view_image(job: &ImageJob, opts: &DatasetOptions) -> Result<((u32, u32), Option<Image>)> {
    if !opts.load_images {
        let size = match job.expected_size {
            Some(s) => s,
            None => image::ImageReader::open(&job.path)
                .and_then(|r| r.with_guessed_format())
                .with_context(|| format!("cannot open image {}", job.path.display()))?
                .into_dimensions()
                .with_context(|| format!("cannot read the size of image {}", job.path.display()))?,
        };
        return Ok((size, None));
    }
    let rgb = if opts.keep_alpha {
        super::view_image::read_straight_rgba(&job.path, opts.background)?
    } else {
        super::view_image::read_rgb(&job.path, opts.background)?
    };
    if let Some((w, h)) = job.expected_size {
        ensure!(
            (rgb.width, rgb.height) == (w, h),
            "image {} is {}x{} but its camera says {w}x{h}",
            job.path.display(),
            rgb.width,
            rgb.height
        );
    }
    let size = (rgb.width, rgb.height);
    let img = downscale_image(&rgb, opts.downscale).with_context(|| format!("image {}", job.path.display()))?;
    Ok((size, Some(img)))
}

/// Check a camera built by a loader and scale it for the options' downscale factor.
pub(crate) fn finish_camera(cam: Camera, opts: &DatasetOptions, what: &str) -> Result<Camera> {
    cam.validate().with_context(|| format!("bad camera for {what}"))?;
    let scaled = cam.scaled(opts.downscale);
    ensure!(
        scaled.width > 0 && scaled.height > 0,
        "{what}: a {}x{} camera is too small to downscale by {}",
        cam.width,
        cam.height,
        opts.downscale
    );
    Ok(scaled)
}

/// View names: the file stem; a repeated stem gets `_<index>` appended so names stay unique.
pub(crate) fn unique_names(stems: Vec<String>) -> Vec<String> {
    let mut seen = HashSet::new();
    stems
        .into_iter()
        .enumerate()
        .map(|(i, stem)| {
            let mut name = stem.clone();
            let mut k = i;
            while !seen.insert(name.clone()) {
                name = format!("{stem}_{k}");
                k += 1;
            }
            name
        })
        .collect()
}

/// File stem of a dataset-relative image path, or the index when there is none.
pub(crate) fn stem_of(path: &str, index: usize) -> String {
    Path::new(path)
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .map_or_else(|| index.to_string(), str::to_string)
}
