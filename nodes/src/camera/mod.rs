//! Cameras and dataset loaders.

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

impl Camera {
    /// Camera centre in world space: -R^T t.
    pub fn center(&self) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
            -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
            -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
        ]
    }
}
