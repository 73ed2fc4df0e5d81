//! f64 geometry on glam for cameras, orbits and densification: the one
//! quaternion-to-matrix and the one unit-vector rule. (The rasteriser keeps its
//! own generic f32/f64 math for finite-difference tests.)

use glam::{DMat3, DQuat, DVec3};

/// Unit vector along `a`, or None when `a` is (nearly) zero or not finite.
pub fn unit(a: DVec3) -> Option<DVec3> {
    let n = a.length();
    (n.is_finite() && n > 1e-12).then(|| a * (1.0 / n))
}

/// Rotation matrix of a (w, x, y, z) quaternion, normalised first; None when its
/// length is zero or not finite.
pub fn quat_wxyz_to_mat3(q: [f64; 4]) -> Option<DMat3> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !(n.is_finite() && n > 0.0) {
        return None;
    }
    let [w, x, y, z] = q.map(|v| v / n);
    Some(DMat3::from_quat(DQuat::from_xyzw(x, y, z, w)))
}

/// A matrix from rows, the layout [`crate::camera::Camera::rotation`] uses.
pub fn from_rows(rows: &[[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols_array_2d(rows).transpose()
}

/// A matrix's rows.
pub fn to_rows(m: DMat3) -> [[f64; 3]; 3] {
    m.transpose().to_cols_array_2d()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_matrix_matches_the_closed_form() {
        let q = [0.3, -0.5, 0.7, 0.1];
        let n = q.iter().map(|v: &f64| v * v).sum::<f64>().sqrt();
        let [w, x, y, z] = q.map(|v| v / n);
        let want = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ];
        assert_eq!(to_rows(quat_wxyz_to_mat3(q).unwrap()), want);
        assert_eq!(to_rows(from_rows(&want)), want);
        assert!(quat_wxyz_to_mat3([0.0; 4]).is_none() && quat_wxyz_to_mat3([f64::NAN, 0.0, 0.0, 1.0]).is_none());
        // Scaled by the reciprocal length, bit for bit as the camera code always did.
        assert_eq!(unit(DVec3::new(0.0, 3.0, 4.0)), Some(DVec3::new(0.0, 3.0 * (1.0 / 5.0), 4.0 * (1.0 / 5.0))));
        assert!(unit(DVec3::ZERO).is_none() && unit(DVec3::new(f64::INFINITY, 0.0, 0.0)).is_none());
    }
}
