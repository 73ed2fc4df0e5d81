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
    // Horner with fused multiply-adds (the SIMD kernels' vfmadd, one rounding per step).
    let mut p = r.mul_add(C720, C120);
    for c in [C24, C6, 0.5, 1.0, 1.0] {
        p = r.mul_add(p, c);
    }
    let scale = f32::from_bits((n_int.wrapping_add(127) as u32) << 23);
    p * scale
}

/// `v.floor()` for the tile and pixel arithmetic, without a libm call (baseline x86-64 has no
/// rounding instruction, and `floor` was a call per use). Exact for |v| < 2^63; beyond, and
/// for NaN, it gives a value every caller clamps to the same bound as `floor`'s.
#[inline(always)]
pub fn floor_f64(v: f64) -> f64 {
    let t = v as i64 as f64;
    if t > v { t - 1.0 } else { t }
}

/// `v.ceil()` as [`floor_f64`] does floor.
#[inline(always)]
pub fn ceil_f64(v: f64) -> f64 {
    let t = v as i64 as f64;
    if t < v { t + 1.0 } else { t }
}

/// 2^63, where `v as i64` saturates.
const TWO_63: f64 = 9_223_372_036_854_775_808.0;

/// [`floor_f64`] to the bit, for every input, as one rounding instruction inside the SIMD
/// kernels (SSE4.1 and up) instead of an integer round trip and a compare (AVX2 has no packed
/// f64 to i64 conversion). Outside the kernels `floor` may be a libm call.
#[inline(always)]
pub fn floor_f64_lanes(v: f64) -> f64 {
    // + 0.0 turns -0 into +0, as the integer round trip does.
    zero_where_nan(v, v.floor().clamp(-TWO_63, TWO_63) + 0.0)
}

/// [`ceil_f64`] to the bit, as [`floor_f64_lanes`] is to `floor_f64`.
#[inline(always)]
pub fn ceil_f64_lanes(v: f64) -> f64 {
    zero_where_nan(v, v.ceil().clamp(-TWO_63, TWO_63) + 0.0)
}

/// `if v.is_nan() { 0.0 } else { x }` as a compare and a bitwise and: LLVM compiled the `if` as
/// a branch per lane, which kept every loop that used it one lane at a time.
#[inline(always)]
pub fn zero_where_nan(v: f64, x: f64) -> f64 {
    f64::from_bits(x.to_bits() & ((!v.is_nan()) as u64).wrapping_neg())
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
    fn floor_and_ceil_match_std_where_callers_use_them() {
        let mut v = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999_999, -2.000_001, 1e15 + 0.5, -1e15 - 0.5, 4.5e15];
        v.extend((-2000..2000).map(|k| k as f64 * 0.37 + 0.011));
        for x in v {
            // Zeros may differ in sign only; callers cast to integers.
            assert_eq!(floor_f64(x), x.floor(), "floor({x})");
            assert_eq!(ceil_f64(x), x.ceil(), "ceil({x})");
        }
        // Out of range and NaN: values that clamp like std's.
        assert!(floor_f64(f64::INFINITY) > 9e18 && ceil_f64(f64::NEG_INFINITY) < -9e18);
        assert_eq!(floor_f64(f64::NAN), 0.0);
    }

    #[test]
    fn the_lane_floor_and_ceil_give_the_bits_of_the_integer_round_trip() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut v = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            -1e-300,
            1e-300,
            f64::MIN_POSITIVE,
            4.5e15,
            -4.5e15 - 0.5,
            TWO_63,
            -TWO_63,
            TWO_63 * 1.5,
            -TWO_63 * 1.5,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
        ];
        v.extend((0..20_000).map(|_| rng.random_range(-1.0f64..1.0) * 10f64.powi(rng.random_range(-30..25))));
        v.extend((-3000..3000).map(|k| k as f64 * 0.25));
        for x in v {
            assert_eq!(floor_f64_lanes(x).to_bits(), floor_f64(x).to_bits(), "floor({x})");
            assert_eq!(ceil_f64_lanes(x).to_bits(), ceil_f64(x).to_bits(), "ceil({x})");
        }
    }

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

    #[test]
    fn f32_hypot_fast_has_the_bits_of_libm_hypot() {
        use crate::raster::Real;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let mut values: Vec<f32> =
            vec![0.0, -0.0, 1.0, -3.0, f32::MIN_POSITIVE, 1e-45, f32::MAX, f32::INFINITY, f32::NAN];
        values.extend((0..4000).map(|_| rng.random_range(-1.0f32..1.0) * 10f32.powi(rng.random_range(-44..38))));
        for &x in &values {
            for &y in values.iter().step_by(7) {
                let (got, want) = (x.hypot_fast(y), x.hypot(y));
                assert!(
                    got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                    "hypot({x}, {y}): {got} vs {want}"
                );
            }
        }
    }
}
