//! NeRF-synthetic / instant-ngp / nerfstudio `transforms.json` datasets.
//!
//! - Intrinsics per field, a frame's value overriding the top-level one: the focal length is
//!   `fl_x` (`fl_y` defaults to it), else `camera_angle_x` (fx = fy = 0.5 W / tan(0.5 angle));
//!   `cx`, `cy` default to W / 2, H / 2; `w`, `h` default to the image file's size (when both
//!   are given they must match it).
//! - `transform_matrix` is camera-to-world in OpenGL axes (4x4, or 3x4 without the last row);
//!   the camera y and z axes are flipped to get OpenCV axes.
//! - `file_path` is relative to the json's folder, with or without extension (then `.png`,
//!   `.jpg`, `.jpeg` are tried). A missing image is an error naming the json and the entry,
//!   unless `skip_missing` is set (then the frame is left out with a warning), or only
//!   cameras are loaded and `w`, `h` are given (then no image file is needed).
//! - Lens distortion (`k1`..`k4`, `p1`, `p2`) is ignored with a warning: images are used as if
//!   undistorted. Fisheye / equirectangular `camera_model`s are rejected.
//! - A frame's optional nerfstudio `mask_path` is read as the view's mask (first channel).
//! - The optional top-level nerfstudio `ply_file_path` is read as the dataset's points.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use serde_json::{Map, Value};

use super::Camera;
use super::dataset::{
    Dataset, DatasetFormat, DatasetOptions, ImageJob, Points3D, finish_camera, load_view_image, stem_of, unique_names,
};
use super::downscale::downscale_image;
use super::points_ply::read_points_ply;
use crate::artifact::{Image, View};

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];
const DISTORTION_KEYS: [&str; 6] = ["k1", "k2", "k3", "k4", "p1", "p2"];
const PINHOLE_MODELS: [&str; 5] = ["OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"];
/// Largest image side a json may declare (guards absurd sizes).
const MAX_SIDE: f64 = 65536.0;

/// One frame, parsed and checked, before its image is read.
struct Frame {
    stem: String,
    image: ImageJob,
    mask: Option<PathBuf>,
    c2w_gl: [[f64; 4]; 4],
    intrinsics: Intrinsics,
}

struct Intrinsics {
    fl_x: Option<f64>,
    fl_y: Option<f64>,
    angle_x: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
}

impl Intrinsics {
    /// fx, fy, cx, cy for an image of `w` x `h` pixels.
    fn resolve(&self, w: u32, h: u32) -> Result<[f64; 4]> {
        let (fx, fy) = match (self.fl_x, self.angle_x) {
            (Some(fx), _) => (fx, self.fl_y.unwrap_or(fx)),
            (None, Some(a)) => {
                ensure!(a > 0.0 && a < std::f64::consts::PI, "camera_angle_x {a} must be in (0, pi) radians");
                let f = super::focal_for_fov(a, w);
                (f, f)
            }
            (None, None) => bail!("no focal length: give fl_x or camera_angle_x"),
        };
        Ok([fx, fy, self.cx.unwrap_or(w as f64 / 2.0), self.cy.unwrap_or(h as f64 / 2.0)])
    }
}

pub fn load(json_path: &Path, opts: &DatasetOptions) -> Result<Dataset> {
    let text = std::fs::read_to_string(json_path).with_context(|| format!("cannot read {}", json_path.display()))?;
    let root: Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", json_path.display()))?;
    let (frames, mut warnings) = parse(&root, json_path, opts).with_context(|| json_path.display().to_string())?;

    let mut files = vec![json_path.to_path_buf()];
    for f in &frames {
        files.push(f.image.path.clone());
        files.extend(f.mask.clone());
    }
    let loaded: Vec<Result<View>> = frames
        .par_iter()
        .map(|f| {
            let what = format!("{} frame \"{}\"", json_path.display(), f.stem);
            let ((w, h), image) = load_view_image(&f.image, opts)?;
            let intrinsics = f.intrinsics.resolve(w, h).with_context(|| what.clone())?;
            let cam = Camera::from_opengl_cam_to_world(&f.c2w_gl, w, h, intrinsics).with_context(|| what.clone())?;
            let camera = finish_camera(cam, opts, &what)?;
            let mask = match &f.mask {
                Some(p) if opts.load_images => Some(load_mask(p, (w, h), opts.downscale)?),
                _ => None,
            };
            Ok(View { name: f.stem.clone(), camera, image, mask })
        })
        .collect();
    let mut views = loaded.into_iter().collect::<Result<Vec<View>>>()?;
    ensure!(!views.is_empty(), "{}: no frames left to load", json_path.display());
    let names = unique_names(views.iter().map(|v| v.name.clone()).collect());
    for (v, n) in views.iter_mut().zip(names) {
        v.name = n;
    }
    warnings.sort();
    let points = read_ply_points(&root, json_path)?;
    files.extend(ply_points_path(&root, json_path));
    Ok(Dataset { format: DatasetFormat::TransformsJson, views, points, warnings, files })
}

/// The points named by `ply_file_path`, without reading any image.
pub fn load_points(json_path: &Path) -> Result<Option<Points3D>> {
    let text = std::fs::read_to_string(json_path).with_context(|| format!("cannot read {}", json_path.display()))?;
    let root: Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", json_path.display()))?;
    read_ply_points(&root, json_path)
}

/// Where `ply_file_path` points (None when absent or not a string).
fn ply_points_path(root: &Value, json_path: &Path) -> Option<PathBuf> {
    let rel = root.get("ply_file_path")?.as_str()?;
    Some(json_path.parent().unwrap_or(Path::new(".")).join(rel))
}

fn read_ply_points(root: &Value, json_path: &Path) -> Result<Option<Points3D>> {
    let Some(entry) = root.get("ply_file_path").filter(|v| !v.is_null()) else { return Ok(None) };
    let rel = entry.as_str().with_context(|| format!("{}: \"ply_file_path\" is not a string", json_path.display()))?;
    let path = json_path.parent().unwrap_or(Path::new(".")).join(rel);
    ensure!(path.is_file(), "{}: ply_file_path \"{rel}\" not found ({})", json_path.display(), path.display());
    Ok(Some(read_points_ply(&path)?))
}

fn parse(root: &Value, json_path: &Path, opts: &DatasetOptions) -> Result<(Vec<Frame>, Vec<String>)> {
    let top = root.as_object().context("the top level is not a JSON object")?;
    let base = json_path.parent().unwrap_or(Path::new("."));
    let frames = top.get("frames").context("no \"frames\" array")?.as_array().context("\"frames\" is not an array")?;
    ensure!(!frames.is_empty(), "\"frames\" is empty");
    let mut warnings = Vec::new();
    if let Some(model) = top.get("camera_model") {
        let model = model.as_str().context("\"camera_model\" is not a string")?;
        ensure!(
            PINHOLE_MODELS.contains(&model),
            "camera_model {model} is not supported (only pinhole models, distortion ignored: {PINHOLE_MODELS:?})"
        );
    }
    ensure!(
        top.get("is_fisheye").and_then(Value::as_bool) != Some(true),
        "fisheye cameras (is_fisheye) are not supported; undistort the images first"
    );
    let mut distorted = false;
    let mut out = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let frame = frame.as_object().with_context(|| format!("frame {i} is not an object"))?;
        let ctx = || format!("frame {i}");
        let file_path = frame
            .get("file_path")
            .and_then(Value::as_str)
            .with_context(|| format!("frame {i} has no \"file_path\" string"))?;
        let mask = match frame.get("mask_path") {
            None | Some(Value::Null) => None,
            Some(m) => {
                let m = m.as_str().with_context(|| format!("frame {i}: \"mask_path\" is not a string"))?;
                Some(resolve_image(base, m).with_context(|| format!("frame {i}: mask \"{m}\" not found"))?)
            }
        };
        let field = |key: &str| -> Result<Option<f64>> {
            match number(frame, key).with_context(ctx)? {
                Some(v) => Ok(Some(v)),
                None => number(top, key),
            }
        };
        let intrinsics = Intrinsics {
            fl_x: positive(field("fl_x")?, "fl_x").with_context(ctx)?,
            fl_y: positive(field("fl_y")?, "fl_y").with_context(ctx)?,
            angle_x: field("camera_angle_x")?,
            cx: field("cx")?,
            cy: field("cy")?,
        };
        let expected_size = match (field("w")?, field("h")?) {
            (Some(w), Some(h)) => Some((side(w, "w").with_context(ctx)?, side(h, "h").with_context(ctx)?)),
            _ => None,
        };
        // Cameras alone (rendering new views) need no image file when w and h are given,
        // unless missing frames are to be skipped.
        let cameras_only = !opts.load_images && expected_size.is_some() && !opts.skip_missing;
        let image_path = match resolve_image(base, file_path) {
            Some(p) => p,
            None if cameras_only => base.join(file_path),
            None => {
                let msg = format!(
                    "frame {i}: image \"{file_path}\" not found (looked for {} with and without .png/.jpg/.jpeg)",
                    base.join(file_path).display()
                );
                ensure!(opts.skip_missing, "{msg}; set skip_missing to leave such frames out");
                warnings.push(format!("{}: {msg}; frame skipped", json_path.display()));
                continue;
            }
        };
        for key in DISTORTION_KEYS {
            distorted |= field(key)?.is_some_and(|v| v != 0.0);
        }
        let c2w_gl = matrix(frame.get("transform_matrix")).with_context(|| format!("frame {i}: transform_matrix"))?;
        out.push(Frame {
            stem: stem_of(file_path, i),
            image: ImageJob { path: image_path, expected_size },
            mask,
            c2w_gl,
            intrinsics,
        });
    }
    if distorted {
        warnings.push(format!(
            "{}: lens distortion (k1, k2, p1, p2 ...) is ignored; images are used as if undistorted",
            json_path.display()
        ));
    }
    Ok((out, warnings))
}

/// The image file for a `file_path`: as written, else with an image extension appended.
fn resolve_image(base: &Path, file_path: &str) -> Option<PathBuf> {
    let p = base.join(file_path);
    if p.is_file() {
        return Some(p);
    }
    IMAGE_EXTENSIONS.iter().map(|e| PathBuf::from(format!("{}.{e}", p.display()))).find(|c| c.is_file())
}

fn number(obj: &Map<String, Value>, key: &str) -> Result<Option<f64>> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => {
            let x = v.as_f64().with_context(|| format!("\"{key}\" is not a number: {v}"))?;
            ensure!(x.is_finite(), "\"{key}\" is not finite");
            Ok(Some(x))
        }
    }
}

fn positive(v: Option<f64>, key: &str) -> Result<Option<f64>> {
    if let Some(x) = v {
        ensure!(x > 0.0, "\"{key}\" {x} must be positive");
    }
    Ok(v)
}

fn side(v: f64, key: &str) -> Result<u32> {
    ensure!((1.0..=MAX_SIDE).contains(&v) && v.fract() == 0.0, "\"{key}\" {v} is not an image size in pixels");
    Ok(v as u32)
}

fn matrix(v: Option<&Value>) -> Result<[[f64; 4]; 4]> {
    let rows = v.context("missing")?.as_array().context("not an array of rows")?;
    ensure!(rows.len() == 4 || rows.len() == 3, "has {} rows, expected 4 (or 3)", rows.len());
    let mut m = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().with_context(|| format!("row {i} is not an array"))?;
        ensure!(row.len() == 4, "row {i} has {} entries, expected 4", row.len());
        for (j, x) in row.iter().enumerate() {
            let x = x.as_f64().with_context(|| format!("entry [{i}][{j}] is not a number"))?;
            ensure!(x.is_finite(), "entry [{i}][{j}] is not finite");
            m[i][j] = x;
        }
    }
    Ok(m)
}

/// A mask file as a 1-channel image (its first channel), downscaled like the image.
fn load_mask(path: &Path, size: (u32, u32), factor: u32) -> Result<Image> {
    let raw = crate::imaging::io::read_image(path)?;
    ensure!(
        (raw.width, raw.height) == size,
        "mask {} is {}x{} but its image is {}x{}",
        path.display(),
        raw.width,
        raw.height,
        size.0,
        size.1
    );
    let c = raw.channels as usize;
    let data = raw.data.chunks_exact(c).map(|p| p[0]).collect();
    let mask = Image { width: raw.width, height: raw.height, channels: 1, data };
    downscale_image(&mask, factor).with_context(|| format!("mask {}", path.display()))
}
