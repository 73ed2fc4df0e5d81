//! e^x in f32 with the bits of glibc's `expf` (the algorithm of glibc 2.28 on, checked against
//! glibc 2.36's build for CPUs with FMA), written so that the SIMD projection can inline it per
//! lane instead of calling libm per lane (a call per lane spilled the vector registers around it).
//! glibc's main path works in f64: x N / ln 2 = k + r with N = 32, e^x = 2^(k / N) 2^(r / N), the
//! first from a 32-entry table and the exponent bits, the second by a degree-3 polynomial, with the
//! same fused multiply-adds in the same order here. The constants are glibc's values; inputs off
//! the main path (|x| of 88 and above, NaN) are left to libm. The tests compare with libm's `expf`.

/// Bits of 2^(i / 32), rounded to nearest.
const POW2_BITS: [u64; 32] = [
    0x3ff0000000000000,
    0x3ff059b0d3158574,
    0x3ff0b5586cf9890f,
    0x3ff11301d0125b51,
    0x3ff172b83c7d517b,
    0x3ff1d4873168b9aa,
    0x3ff2387a6e756238,
    0x3ff29e9df51fdee1,
    0x3ff306fe0a31b715,
    0x3ff371a7373aa9cb,
    0x3ff3dea64c123422,
    0x3ff44e086061892d,
    0x3ff4bfdad5362a27,
    0x3ff5342b569d4f82,
    0x3ff5ab07dd485429,
    0x3ff6247eb03a5585,
    0x3ff6a09e667f3bcd,
    0x3ff71f75e8ec5f74,
    0x3ff7a11473eb0187,
    0x3ff82589994cce13,
    0x3ff8ace5422aa0db,
    0x3ff93737b0cdc5e5,
    0x3ff9c49182a3f090,
    0x3ffa5503b23e255d,
    0x3ffae89f995ad3ad,
    0x3ffb7f76f2fb5e47,
    0x3ffc199bdd85529c,
    0x3ffcb720dcef9069,
    0x3ffd5818dcfba487,
    0x3ffdfc97337b9b5f,
    0x3ffea4afa2a490da,
    0x3fff50765b6e4540,
];

/// `POW2_BITS[i]` less i << 47: adding k << 47 (whose low bits are i = k mod 32) then puts
/// k div 32 into the exponent.
const TABLE: [u64; 32] = {
    let mut t = [0u64; 32];
    let mut i = 0;
    while i < 32 {
        t[i] = POW2_BITS[i] - ((i as u64) << 47);
        i += 1;
    }
    t
};

/// 32 / ln 2.
const INV_LN2_N: f64 = f64::from_bits(0x40471547652b82fe);
/// 1.5 * 2^52: adding it rounds to an integer held in the low mantissa bits.
const SHIFT: f64 = f64::from_bits(0x4338000000000000);
/// 2^(r / 32) ~ (C0 r + C1) r^2 + (C2 r + 1).
const C0: f64 = f64::from_bits(0x3ebc6af84b912394);
const C1: f64 = f64::from_bits(0x3f2ebfce50fac4f3);
const C2: f64 = f64::from_bits(0x3f962e42ff0c52d6);

/// Whether glibc takes its main path for `x`: the top 12 bits of |x| at most 0x42a (|x| < 88).
#[inline(always)]
pub fn on_main_path(x: f32) -> bool {
    (x.to_bits() >> 20) & 0x7ff <= 0x42a
}

/// `expf(x)` where [`on_main_path`] (elsewhere a value to discard).
#[inline(always)]
pub fn exp_main_path(x: f32) -> f32 {
    let xd = x as f64;
    let z = INV_LN2_N.mul_add(xd, SHIFT);
    let ki = z.to_bits();
    let kd = z - SHIFT;
    let r = INV_LN2_N.mul_add(xd, -kd);
    let s = f64::from_bits(TABLE[(ki & 31) as usize].wrapping_add(ki << 47));
    let p = C0.mul_add(r, C1);
    let r2 = r * r;
    let y = C2.mul_add(r, 1.0);
    (p.mul_add(r2, y) * s) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(got: f32, want: f32) -> bool {
        got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan())
    }

    #[test]
    fn the_table_holds_the_powers_of_two() {
        for (i, &b) in POW2_BITS.iter().enumerate() {
            let want = (i as f64 / 32.0).exp2();
            let got = f64::from_bits(b);
            assert!((got - want).abs() <= f64::EPSILON * got, "2^({i}/32): {got} vs {want}");
        }
    }

    /// Every 61st f32 on glibc's main path (about 36 million inputs), and a run around every
    /// power of two, against libm's `expf`.
    #[test]
    fn the_main_path_gives_libms_bits() {
        let mut checked = 0u64;
        for sign in [0u32, 0x8000_0000] {
            let mut bits = 0u32;
            while bits <= 0x42af_ffff {
                let x = f32::from_bits(bits | sign);
                assert!(on_main_path(x));
                assert!(same(exp_main_path(x), x.exp()), "exp({x:e}) = {} vs libm {}", exp_main_path(x), x.exp());
                checked += 1;
                bits += if bits & 0x007f_fff0 == 0 { 1 } else { 61 };
            }
        }
        assert!(checked > 30_000_000);
        for x in [88.0f32, -88.0, 100.0, -104.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN] {
            assert!(!on_main_path(x), "{x} is off the main path");
        }
        assert!(on_main_path(87.99) && on_main_path(-87.99) && on_main_path(0.0) && on_main_path(-0.0));
    }

    /// Every f32 on the main path (2.24 billion), in parallel: about 30 s on two cores.
    #[test]
    #[ignore = "exhaustive: every f32 on the main path; run with --ignored"]
    fn every_main_path_input_gives_libms_bits() {
        use rayon::prelude::*;
        let mismatches: u64 = [0u32, 0x8000_0000]
            .into_par_iter()
            .flat_map(|sign| (0..=0x42au32).into_par_iter().map(move |top| (sign, top)))
            .map(|(sign, top)| {
                (0..1u32 << 20)
                    .filter(|&low| {
                        let x = f32::from_bits(sign | top << 20 | low);
                        !same(exp_main_path(x), x.exp())
                    })
                    .count() as u64
            })
            .sum();
        assert_eq!(mismatches, 0, "inputs where the inlined main path differs from libm's expf");
    }
}
