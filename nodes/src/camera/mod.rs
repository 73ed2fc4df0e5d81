//! Cameras and dataset loaders.
//!
//! [`Camera`] is the one pinhole model everything uses (OpenCV axes, world-to-camera pose).
//! Datasets open through [`open_dataset`] / [`load_dataset`]: `transforms_json` (NeRF-synthetic,
//! instant-ngp, nerfstudio) and `colmap` (+ `colmap_bin`, `colmap_txt`), with `view_image` and
//! `downscale` preparing images; `points_ply` reads point clouds; `orbit` makes cameras for
//! scenes without a dataset.

pub mod colmap;
pub mod colmap_bin;
pub mod colmap_txt;
pub mod dataset;
pub mod downscale;
pub mod orbit;
pub mod points_ply;
pub mod transforms_json;
pub mod view_image;
pub mod view_key;

pub use dataset::{Dataset, DatasetOptions, Points3D, load_dataset, load_points, open_dataset};
pub use orbit::{Bounds, OrbitSpec, orbit_cameras};

use anyhow::{Result, ensure};
use glam::DVec3;

use crate::geometry::{from_rows, quat_wxyz_to_mat3, to_rows, unit};

/// Pinhole camera. Pixel (u, v) of a camera-space point (x, y, z), z > 0 in front:
/// u = fx x / z + cx, v = fy y / z + cy, in OpenCV axes (x right, y down, z forward).
/// The pixel with index (i, j) covers [i, i+1) x [j, j+1): its centre is (i + 0.5, j + 0.5).
/// World-to-camera: p_cam = rotation * p_world + translation (rotation row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

/// How far a rotation may be from orthonormal before a loader rejects it.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

impl Camera {
    /// Camera centre in world space: -R^T t.
    pub fn center(&self) -> [f64; 3] {
        (-(from_rows(&self.rotation).transpose() * DVec3::from(self.translation))).to_array()
    }

    /// A camera with the given intrinsics and a world-to-camera pose taken from an
    /// OpenCV-axes camera-to-world matrix (rows; the last row is ignored). The 3x3 block
    /// must be a rotation (orthonormal within [`ORTHONORMAL_TOLERANCE`], determinant +1).
    pub fn from_cam_to_world(
        c2w: &[[f64; 4]; 4],
        width: u32,
        height: u32,
        [fx, fy, cx, cy]: [f64; 4],
    ) -> Result<Camera> {
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                // R_w2c = R_c2w^T.
                *v = c2w[j][i];
            }
        }
        check_rotation(&rotation)?;
        let eye = [c2w[0][3], c2w[1][3], c2w[2][3]];
        let translation = neg_rotate(&rotation, eye);
        Ok(Camera { width, height, fx, fy, cx, cy, rotation, translation })
    }

    /// Same as [`Camera::from_cam_to_world`] for an OpenGL / Blender camera-to-world
    /// matrix (camera x right, y up, looking down -z): the camera y and z axes are flipped.
    pub fn from_opengl_cam_to_world(
        c2w: &[[f64; 4]; 4],
        width: u32,
        height: u32,
        intrinsics: [f64; 4],
    ) -> Result<Camera> {
        let mut cv = *c2w;
        for row in cv.iter_mut().take(3) {
            row[1] = -row[1];
            row[2] = -row[2];
        }
        Camera::from_cam_to_world(&cv, width, height, intrinsics)
    }

    /// OpenCV-axes camera-to-world matrix (rows), the inverse of the pose.
    pub fn cam_to_world(&self) -> [[f64; 4]; 4] {
        let r = &self.rotation;
        let c = self.center();
        [
            [r[0][0], r[1][0], r[2][0], c[0]],
            [r[0][1], r[1][1], r[2][1], c[1]],
            [r[0][2], r[1][2], r[2][2], c[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image.
    /// Square pixels, principal point at the image centre, horizontal field of view
    /// `fov_x` radians. Fails when eye == target or the view direction is parallel to `up`.
    pub fn look_at(
        eye: [f64; 3],
        target: [f64; 3],
        up: [f64; 3],
        width: u32,
        height: u32,
        fov_x: f64,
    ) -> Result<Camera> {
        ensure!(width > 0 && height > 0, "camera size {width}x{height} must be positive");
        ensure!(fov_x > 0.0 && fov_x < std::f64::consts::PI, "field of view {fov_x} rad must be in (0, pi)");
        let forward = unit(DVec3::from(target) - DVec3::from(eye))
            .ok_or_else(|| anyhow::anyhow!("look_at: eye and target coincide"))?;
        let right = unit(forward.cross(DVec3::from(up)))
            .ok_or_else(|| anyhow::anyhow!("look_at: the view direction is parallel to the up vector"))?;
        // OpenCV y points down the image: z x x.
        let down = forward.cross(right);
        let rotation = [right.to_array(), down.to_array(), forward.to_array()];
        let translation = neg_rotate(&rotation, eye);
        let f = focal_for_fov(fov_x, width);
        Ok(Camera {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            rotation,
            translation,
        })
    }

    /// World point in camera space (OpenCV axes).
    pub fn world_to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        (from_rows(&self.rotation) * DVec3::from(p) + DVec3::from(self.translation)).to_array()
    }

    /// Pixel coordinates (u, v) of a world point, or None when it is not in front (z <= 0).
    /// The result may lie outside the image.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = self.world_to_camera(p);
        (z > 0.0).then(|| [self.fx * x / z + self.cx, self.fy * y / z + self.cy])
    }

    /// The camera for the image downscaled by an integer `factor` (see
    /// [`downscale::downscale_image`]): width and height are divided and rounded down (the
    /// last `size % factor` columns / rows are dropped), fx, fy, cx, cy are divided exactly.
    /// Because the dropped pixels are at the right / bottom edge, pixel (i, j) of the result
    /// is the average of source pixels [f i, f i + f) x [f j, f j + f), so continuous
    /// coordinates simply scale by 1 / f. Factor 0 is treated as 1.
    pub fn scaled(&self, factor: u32) -> Camera {
        let f = factor.max(1);
        let s = f as f64;
        Camera {
            width: self.width / f,
            height: self.height / f,
            fx: self.fx / s,
            fy: self.fy / s,
            cx: self.cx / s,
            cy: self.cy / s,
            ..self.clone()
        }
    }

    /// Horizontal field of view in radians, 2 atan(W / (2 fx)).
    pub fn fov_x(&self) -> f64 {
        2.0 * (self.width as f64 / (2.0 * self.fx)).atan()
    }

    /// Vertical field of view in radians, 2 atan(H / (2 fy)).
    pub fn fov_y(&self) -> f64 {
        2.0 * (self.height as f64 / (2.0 * self.fy)).atan()
    }

    /// Are all numbers finite, focal lengths positive and the size non-zero?
    pub fn validate(&self) -> Result<()> {
        ensure!(self.width > 0 && self.height > 0, "camera size {}x{} must be positive", self.width, self.height);
        ensure!(
            self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0,
            "focal lengths fx {} fy {} must be finite and positive",
            self.fx,
            self.fy
        );
        ensure!(
            self.cx.is_finite() && self.cy.is_finite(),
            "principal point ({}, {}) must be finite",
            self.cx,
            self.cy
        );
        ensure!(self.translation.iter().all(|v| v.is_finite()), "translation {:?} is not finite", self.translation);
        check_rotation(&self.rotation)
    }
}

/// Focal length in pixels giving field of view `fov` (radians) across `size` pixels.
pub fn focal_for_fov(fov: f64, size: u32) -> f64 {
    0.5 * size as f64 / (0.5 * fov).tan()
}

/// -R p.
fn neg_rotate(r: &[[f64; 3]; 3], p: [f64; 3]) -> [f64; 3] {
    (-(from_rows(r) * DVec3::from(p))).to_array()
}

/// Is `r` a proper rotation (finite, orthonormal within tolerance, determinant +1)?
pub fn check_rotation(r: &[[f64; 3]; 3]) -> Result<()> {
    ensure!(r.iter().flatten().all(|v| v.is_finite()), "rotation {r:?} is not finite");
    let rows = r.map(DVec3::from);
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let expected = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((rows[i].dot(rows[j]) - expected).abs());
        }
    }
    ensure!(worst <= ORTHONORMAL_TOLERANCE, "rotation is not orthonormal (off by {worst:.3e}): {r:?}");
    let det = rows[0].dot(rows[1].cross(rows[2]));
    ensure!(det > 0.0, "rotation has determinant {det:.3} (a reflection, not a rotation)");
    Ok(())
}

/// Rotation matrix (world-to-camera rows) of a quaternion (w, x, y, z), normalised first.
pub fn quat_to_rotation(q: [f64; 4]) -> Result<[[f64; 3]; 3]> {
    ensure!(q.iter().all(|v| v.is_finite()), "quaternion {q:?} is not finite");
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    ensure!(n > 1e-12, "quaternion {q:?} has zero length");
    Ok(to_rows(quat_wxyz_to_mat3(q).expect("finite and non-zero")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn look_at_projects_target_to_principal_point_and_up_to_smaller_v() {
        let cam = Camera::look_at([3.0, -2.0, 1.5], [0.5, 0.25, -0.5], [0.0, 0.0, 1.0], 64, 48, 0.9).unwrap();
        let [u, v] = cam.project([0.5, 0.25, -0.5]).unwrap();
        assert!(close(u, 32.0) && close(v, 24.0), "{u} {v}");
        let [_, v_up] = cam.project([0.5, 0.25, 0.5]).unwrap();
        assert!(v_up < 24.0);
        let c = cam.center();
        assert!(close(c[0], 3.0) && close(c[1], -2.0) && close(c[2], 1.5));
        assert!(close(cam.fov_x(), 0.9));
        cam.validate().unwrap();
        assert!(Camera::look_at([0.0; 3], [0.0; 3], [0.0, 0.0, 1.0], 4, 4, 1.0).is_err());
        assert!(Camera::look_at([0.0, 0.0, 2.0], [0.0; 3], [0.0, 0.0, 1.0], 4, 4, 1.0).is_err());
    }

    #[test]
    fn cam_to_world_round_trips() {
        let cam = Camera::look_at([1.0, 2.0, 3.0], [0.0; 3], [0.0, 1.0, 0.0], 10, 10, 1.0).unwrap();
        let back = Camera::from_cam_to_world(&cam.cam_to_world(), 10, 10, [cam.fx, cam.fy, cam.cx, cam.cy]).unwrap();
        for i in 0..3 {
            assert!(close(back.translation[i], cam.translation[i]));
            for j in 0..3 {
                assert!(close(back.rotation[i][j], cam.rotation[i][j]));
            }
        }
    }

    #[test]
    fn scaled_divides_intrinsics_and_floors_odd_sizes() {
        let cam = Camera {
            width: 801,
            height: 599,
            fx: 1000.0,
            fy: 900.0,
            cx: 400.5,
            cy: 299.5,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.0; 3],
        };
        let s = cam.scaled(4);
        assert_eq!((s.width, s.height), (200, 149));
        assert!(close(s.fx, 250.0) && close(s.fy, 225.0) && close(s.cx, 100.125) && close(s.cy, 74.875));
        assert_eq!(cam.scaled(1), cam);
    }

    #[test]
    fn reflections_and_non_rotations_are_rejected() {
        let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        assert!(check_rotation(&r).unwrap_err().to_string().contains("determinant"));
        r[2][2] = 2.0;
        assert!(check_rotation(&r).unwrap_err().to_string().contains("orthonormal"));
        r[2][2] = f64::NAN;
        assert!(check_rotation(&r).is_err());
        let q = quat_to_rotation([2.0, 0.0, 0.0, 0.0]).unwrap();
        assert_eq!(q, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        // 90 degrees about z maps x to y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let rz = quat_to_rotation([h, 0.0, 0.0, h]).unwrap();
        assert!(close(rz[1][0], 1.0) && close(rz[0][1], -1.0));
        assert!(quat_to_rotation([0.0; 4]).is_err());
    }
}
