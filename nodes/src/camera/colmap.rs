//! COLMAP sparse models (`cameras`, `images`, optional `points3D`, as `.bin` or `.txt`).
//!
//! - Layouts: `<root>/sparse/0/`, `<root>/sparse/`, or the model folder itself; images are
//!   in `<root>/images/`, root being the nearest of the model folder and its two parents
//!   that has an `images/` folder. `.bin` is preferred when both forms exist.
//! - Camera models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV; their distortion
//!   is ignored with a warning (images are used as if undistorted). Other models are errors
//!   naming the model.
//! - Image poses (qvec wxyz, tvec) are world-to-camera in OpenCV axes already. Views are
//!   sorted by image name so the order does not depend on COLMAP's image ids.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;

use super::dataset::{
    Dataset, DatasetFormat, DatasetOptions, ImageJob, Points3D, finish_camera, load_view_image, stem_of, unique_names,
};
use super::{Camera, colmap_bin, colmap_txt, quat_to_rotation};
use crate::artifact::View;

/// Every COLMAP camera model: id, name, number of parameters.
pub const MODELS: [(i32, &str, usize); 11] = [
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
];

/// The camera models this loader turns into pinhole cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    Opencv,
}

impl CameraModel {
    pub fn from_id(id: i32) -> Result<CameraModel> {
        match MODELS.iter().find(|m| m.0 == id) {
            Some(&(_, name, _)) => CameraModel::from_name(name),
            None => bail!("unknown camera model id {id}"),
        }
    }

    pub fn from_name(name: &str) -> Result<CameraModel> {
        Ok(match name {
            "SIMPLE_PINHOLE" => CameraModel::SimplePinhole,
            "PINHOLE" => CameraModel::Pinhole,
            "SIMPLE_RADIAL" => CameraModel::SimpleRadial,
            "RADIAL" => CameraModel::Radial,
            "OPENCV" => CameraModel::Opencv,
            _ if MODELS.iter().any(|m| m.1 == name) => bail!(
                "camera model {name} is not supported (use SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL or OPENCV, \
                 or undistort the images with colmap image_undistorter)"
            ),
            _ => bail!("unknown camera model {name}"),
        })
    }

    pub fn param_count(self) -> usize {
        match self {
            CameraModel::SimplePinhole => 3,
            CameraModel::Pinhole | CameraModel::SimpleRadial => 4,
            CameraModel::Radial => 5,
            CameraModel::Opencv => 8,
        }
    }

    /// fx, fy, cx, cy and whether any distortion term is non-zero.
    fn pinhole(self, p: &[f64]) -> ([f64; 4], bool) {
        let distorted = |from: usize| p[from..].iter().any(|&v| v != 0.0);
        match self {
            CameraModel::SimplePinhole => ([p[0], p[0], p[1], p[2]], false),
            CameraModel::Pinhole => ([p[0], p[1], p[2], p[3]], false),
            CameraModel::SimpleRadial | CameraModel::Radial => ([p[0], p[0], p[1], p[2]], distorted(3)),
            CameraModel::Opencv => ([p[0], p[1], p[2], p[3]], distorted(4)),
        }
    }
}

/// A camera record of `cameras.bin` / `cameras.txt`.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: i64,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
}

/// An image record of `images.bin` / `images.txt` (2D points are skipped).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: i64,
    /// World-to-camera rotation, w x y z.
    pub qvec: [f64; 4],
    pub tvec: [f64; 3],
    pub camera_id: i64,
    pub name: String,
}

/// A point record of `points3D.bin` / `points3D.txt` (its track is skipped).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColmapPoint {
    pub id: u64,
    pub xyz: [f32; 3],
    pub rgb: [u8; 3],
}

/// Where a model's files and its images are.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    pub model_dir: PathBuf,
    pub images_dir: PathBuf,
    pub binary: bool,
}

impl Layout {
    /// The COLMAP model in or under `path`, or None when there is none.
    pub fn find(path: &Path) -> Result<Option<Layout>> {
        for model_dir in [path.to_path_buf(), path.join("sparse").join("0"), path.join("sparse")] {
            let binary = model_dir.join("cameras.bin").is_file();
            if !binary && !model_dir.join("cameras.txt").is_file() {
                continue;
            }
            let images_dir = model_dir
                .ancestors()
                .take(3)
                .map(|d| d.join("images"))
                .find(|d| d.is_dir())
                .unwrap_or_else(|| path.join("images"));
            return Ok(Some(Layout { model_dir, images_dir, binary }));
        }
        Ok(None)
    }

    fn file(&self, stem: &str) -> PathBuf {
        self.model_dir.join(format!("{stem}.{}", if self.binary { "bin" } else { "txt" }))
    }

    pub fn read_cameras(&self) -> Result<Vec<ColmapCamera>> {
        let p = self.file("cameras");
        if self.binary { colmap_bin::read_cameras(&p) } else { colmap_txt::read_cameras(&p) }
    }

    pub fn read_images(&self) -> Result<Vec<ColmapImage>> {
        let p = self.file("images");
        if self.binary { colmap_bin::read_images(&p) } else { colmap_txt::read_images(&p) }
    }

    /// points3D, sorted by point id; None when the file is absent.
    pub fn read_points(&self) -> Result<Option<Points3D>> {
        let p = self.file("points3D");
        if !p.is_file() {
            return Ok(None);
        }
        let mut pts = if self.binary { colmap_bin::read_points(&p)? } else { colmap_txt::read_points(&p)? };
        pts.sort_by_key(|p| p.id);
        Ok(Some(Points3D {
            xyz: pts.iter().map(|p| p.xyz).collect(),
            rgb: pts.iter().map(|p| p.rgb.map(|c| c as f32 / 255.0)).collect(),
        }))
    }
}

pub fn load_points(layout: &Layout) -> Result<Option<Points3D>> {
    layout.read_points()
}

pub fn load(layout: &Layout, opts: &DatasetOptions) -> Result<Dataset> {
    let cameras_file = layout.file("cameras");
    let images_file = layout.file("images");
    let mut cameras = BTreeMap::new();
    for cam in layout.read_cameras()? {
        let id = cam.id;
        ensure!(cameras.insert(id, cam).is_none(), "{}: camera {id} appears twice", cameras_file.display());
    }
    let mut images = layout.read_images()?;
    ensure!(!images.is_empty(), "{} has no images", images_file.display());
    images.sort_by(|a, b| a.name.cmp(&b.name));

    let mut warnings = Vec::new();
    let mut distorted_models = Vec::new();
    let mut jobs = Vec::with_capacity(images.len());
    for (i, im) in images.iter().enumerate() {
        let what = format!("{} image {} \"{}\"", images_file.display(), im.id, im.name);
        let cam = cameras
            .get(&im.camera_id)
            .with_context(|| format!("{what}: camera {} is not in {}", im.camera_id, cameras_file.display()))?;
        let (intrinsics, distorted) = cam.model.pinhole(&cam.params);
        if distorted && !distorted_models.contains(&cam.id) {
            distorted_models.push(cam.id);
        }
        let size = (cam.width as u32, cam.height as u32);
        let rotation = quat_to_rotation(im.qvec).with_context(|| what.clone())?;
        let camera = Camera {
            width: size.0,
            height: size.1,
            fx: intrinsics[0],
            fy: intrinsics[1],
            cx: intrinsics[2],
            cy: intrinsics[3],
            rotation,
            translation: im.tvec,
        };
        let path = layout.images_dir.join(&im.name);
        if !path.is_file() && (opts.load_images || opts.skip_missing) {
            let msg = format!("{what}: image file {} not found", path.display());
            ensure!(opts.skip_missing, "{msg}; set skip_missing to leave such images out");
            warnings.push(format!("{msg}; image skipped"));
            continue;
        }
        let camera = finish_camera(camera, opts, &what)?;
        jobs.push((stem_of(&im.name, i), ImageJob { path, expected_size: Some(size) }, camera));
    }
    if !distorted_models.is_empty() {
        warnings.push(format!(
            "{}: lens distortion of camera(s) {distorted_models:?} is ignored; images are used as if undistorted",
            cameras_file.display()
        ));
    }
    let mut files: Vec<PathBuf> =
        ["cameras", "images", "points3D"].map(|f| layout.file(f)).into_iter().filter(|p| p.is_file()).collect();
    files.extend(jobs.iter().map(|(_, job, _)| job.path.clone()));
    let loaded: Vec<Result<View>> = jobs
        .into_par_iter()
        .map(|(name, job, camera)| {
            let image = if opts.load_images { load_view_image(&job, opts)?.1 } else { None };
            Ok(View { name, camera, image, mask: None })
        })
        .collect();
    let mut views = loaded.into_iter().collect::<Result<Vec<View>>>()?;
    ensure!(!views.is_empty(), "{}: no images left to load", images_file.display());
    let names = unique_names(views.iter().map(|v| v.name.clone()).collect());
    for (v, n) in views.iter_mut().zip(names) {
        v.name = n;
    }
    let points = layout.read_points()?;
    Ok(Dataset { format: DatasetFormat::Colmap, views, points, warnings, files })
}

/// Shared record checks for both file forms.
pub(crate) fn check_camera(cam: &ColmapCamera) -> Result<()> {
    ensure!(
        (1..=u32::MAX as u64).contains(&cam.width) && (1..=u32::MAX as u64).contains(&cam.height),
        "camera {} has size {}x{}",
        cam.id,
        cam.width,
        cam.height
    );
    ensure!(
        cam.params.len() == cam.model.param_count(),
        "camera {} ({:?}) has {} parameters, expected {}",
        cam.id,
        cam.model,
        cam.params.len(),
        cam.model.param_count()
    );
    ensure!(cam.params.iter().all(|v| v.is_finite()), "camera {} has non-finite parameters {:?}", cam.id, cam.params);
    Ok(())
}

pub(crate) fn check_image(im: &ColmapImage) -> Result<()> {
    ensure!(
        im.qvec.iter().chain(&im.tvec).all(|v| v.is_finite()),
        "image {} \"{}\" has a non-finite pose",
        im.id,
        im.name
    );
    ensure!(!im.name.is_empty(), "image {} has an empty name", im.id);
    Ok(())
}
