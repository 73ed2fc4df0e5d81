//! A branch-free f32 exp, so the per-pixel falloff loop vectorises (libm's expf is a call).

/// e^x for x in [-87, 88] (inputs outside are clamped): e^x = 2^n e^r with
/// n = round(x log2 e), |r| <= ln2 / 2, e^r by its degree-6 Taylor polynomial
/// (truncation below 1.2e-7 relative).
/// (The SIMD kernels in raster/blend_x86.rs repeat these steps lane-wise with these constants.)
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(EXP_LO, EXP_HI);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    // The integer n sits in the low mantissa bits of `shifted`: integer ops only (a float to
    // int cast would be a saturating, non-vectorised conversion).
    let n_int = (shifted.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (C6 + r * (C24 + r * (C120 + r * C720)))));
    let scale = f32::from_bits((n_int.wrapping_add(127) as u32) << 23);
    p * scale
}

pub const EXP_LO: f32 = -87.0;
pub const EXP_HI: f32 = 88.0;
pub const LOG2E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split so n * LN2_HI is exact for |n| < 2^8.
pub const LN2_HI: f32 = 0.693_145_75;
pub const LN2_LO: f32 = 1.428_606_8e-6;
/// Adding 1.5 * 2^23 rounds to an integer without a rounding instruction.
pub const ROUND: f32 = 12_582_912.0;
pub const C6: f32 = 1.0 / 6.0;
pub const C24: f32 = 1.0 / 24.0;
pub const C120: f32 = 1.0 / 120.0;
pub const C720: f32 = 1.0 / 720.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_std_exp_closely() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 88.0 {
            let want = (x as f64).exp();
            let err = ((exp_f32(x) as f64 - want) / want).abs();
            worst = worst.max(err);
            x += 0.001_37;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp_f32(0.0), 1.0);
    }
}
