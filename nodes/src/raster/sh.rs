//! Real spherical harmonics up to degree 3 with the 3DGS sign conventions,
//! evaluated at a unit view direction, with the basis gradient for backward.

use super::arith::{Arith, array_of};

pub use crate::splat::sh_coeffs as sh_count;

pub const SH_C0: f64 = crate::splat::SH_C0;
pub const SH_C1: f64 = 0.4886025119029199;
pub const SH_C2: [f64; 5] =
    [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396];
pub const SH_C3: [f64; 7] = [
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
];

/// Basis values b_k(n) for k < (degree + 1)^2 into `out` (length >= 16).
#[inline(always)]
pub fn basis<T: Arith>(degree: u32, n: [T; 3], out: &mut [T; 16]) {
    let [x, y, z] = n;
    out[0] = T::lit(SH_C0);
    if degree == 0 {
        return;
    }
    let c1 = T::lit(SH_C1);
    out[1] = -c1 * y;
    out[2] = c1 * z;
    out[3] = -c1 * x;
    if degree == 1 {
        return;
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let c2: [T; 5] = array_of(|k| T::lit(SH_C2[k]));
    out[4] = c2[0] * x * y;
    out[5] = c2[1] * y * z;
    out[6] = c2[2] * (T::lit(2.0) * zz - xx - yy);
    out[7] = c2[3] * x * z;
    out[8] = c2[4] * (xx - yy);
    if degree == 2 {
        return;
    }
    let c3: [T; 7] = array_of(|k| T::lit(SH_C3[k]));
    let (two, three, four) = (T::lit(2.0), T::lit(3.0), T::lit(4.0));
    out[9] = c3[0] * y * (three * xx - yy);
    out[10] = c3[1] * x * y * z;
    out[11] = c3[2] * y * (four * zz - xx - yy);
    out[12] = c3[3] * z * (two * zz - three * xx - three * yy);
    out[13] = c3[4] * x * (four * zz - xx - yy);
    out[14] = c3[5] * z * (xx - yy);
    out[15] = c3[6] * x * (xx - three * yy);
}

/// Gradients d b_k / d n (n treated as free, the caller chains through normalisation).
#[inline(always)]
pub fn basis_grad<T: Arith>(degree: u32, n: [T; 3], out: &mut [[T; 3]; 16]) {
    let [x, y, z] = n;
    let o = T::lit(0.0);
    out[0] = [o; 3];
    if degree == 0 {
        return;
    }
    let c1 = T::lit(SH_C1);
    out[1] = [o, -c1, o];
    out[2] = [o, o, c1];
    out[3] = [-c1, o, o];
    if degree == 1 {
        return;
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let c2: [T; 5] = array_of(|k| T::lit(SH_C2[k]));
    let two = T::lit(2.0);
    out[4] = [c2[0] * y, c2[0] * x, o];
    out[5] = [o, c2[1] * z, c2[1] * y];
    out[6] = [-two * c2[2] * x, -two * c2[2] * y, T::lit(4.0) * c2[2] * z];
    out[7] = [c2[3] * z, o, c2[3] * x];
    out[8] = [two * c2[4] * x, -two * c2[4] * y, o];
    if degree == 2 {
        return;
    }
    let c3: [T; 7] = array_of(|k| T::lit(SH_C3[k]));
    let (three, four, six, eight) = (T::lit(3.0), T::lit(4.0), T::lit(6.0), T::lit(8.0));
    out[9] = [c3[0] * six * x * y, c3[0] * (three * xx - three * yy), o];
    out[10] = [c3[1] * y * z, c3[1] * x * z, c3[1] * x * y];
    out[11] = [-two * c3[2] * x * y, c3[2] * (four * zz - xx - three * yy), eight * c3[2] * y * z];
    out[12] = [-six * c3[3] * x * z, -six * c3[3] * y * z, c3[3] * (six * zz - three * xx - three * yy)];
    out[13] = [c3[4] * (four * zz - three * xx - yy), -two * c3[4] * x * y, eight * c3[4] * x * z];
    out[14] = [two * c3[5] * x * z, -two * c3[5] * y * z, c3[5] * (xx - yy)];
    out[15] = [c3[6] * (three * xx - three * yy), -six * c3[6] * x * y, o];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_grad_matches_finite_differences() {
        let n = [0.3f64, -0.5, 0.7];
        let mut g = [[0.0; 3]; 16];
        basis_grad(3, n, &mut g);
        for axis in 0..3 {
            let (mut p, mut m) = (n, n);
            p[axis] += 1e-6;
            m[axis] -= 1e-6;
            let (mut bp, mut bm) = ([0.0; 16], [0.0; 16]);
            basis(3, p, &mut bp);
            basis(3, m, &mut bm);
            for k in 0..16 {
                let fd = (bp[k] - bm[k]) / 2e-6;
                assert!((fd - g[k][axis]).abs() < 1e-6, "k {k} axis {axis}: fd {fd} vs {}", g[k][axis]);
            }
        }
    }

    #[test]
    fn degree_one_signs_follow_3dgs() {
        let mut b = [0.0f64; 16];
        basis(1, [0.0, 1.0, 0.0], &mut b);
        assert!((b[1] + SH_C1).abs() < 1e-12 && b[2] == 0.0 && b[3] == 0.0);
    }
}
