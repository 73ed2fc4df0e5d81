//! N f32 lanes as a plain array, for code that runs one computation on N Gaussians at once
//! (project_lanes.rs). Each operation is a per-lane loop that LLVM turns into vector
//! instructions inside the `#[target_feature]` functions that call it, so one source serves
//! AVX-512 (16 lanes) and AVX2 (8). Per lane it is exactly the scalar operation: IEEE add, sub,
//! mul, div and sqrt, and no fused multiply-add (Rust never contracts), so the lanes give the
//! scalar code's bits. The one hand-written part is `load_runs`' 8x8 transpose (AVX2, twice
//! side by side for 16 lanes), which only moves values.

// Lane-index loops over fixed-size arrays are the form LLVM turns into one vector instruction.
#![allow(clippy::needless_range_loop)]

use std::mem::MaybeUninit;
use std::ops::{Add, Div, Mul, Neg, Sub};

use super::arith::{array_of, assume_written};
use super::expf_lanes::{exp_main_path, on_main_path};

/// `repr(transparent)`: `load_runs`' transpose writes lane k at float k of an entry.
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub struct Lanes<const N: usize>(pub [f32; N]);

/// A per-lane condition.
pub type Mask<const N: usize> = [bool; N];

impl<const N: usize> Lanes<N> {
    #[inline(always)]
    pub fn splat(x: f32) -> Self {
        Lanes([x; N])
    }

    /// Lane l is `f(l)`.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> f32) -> Self {
        // Not `array::from_fn`: LLVM may leave it out of line, compiled for the baseline CPU.
        let mut out = [0.0; N];
        for l in 0..N {
            out[l] = f(l);
        }
        Lanes(out)
    }

    /// `f` applied lane by lane (for libm calls that must stay the scalar code's).
    #[inline(always)]
    pub fn map(self, f: impl Fn(f32) -> f32) -> Self {
        let mut out = [0.0; N];
        for l in 0..N {
            out[l] = f(self.0[l]);
        }
        Lanes(out)
    }

    #[inline(always)]
    fn zip(self, b: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut out = [0.0; N];
        for l in 0..N {
            out[l] = f(self.0[l], b.0[l]);
        }
        Lanes(out)
    }

    #[inline(always)]
    fn test(self, b: Self, f: impl Fn(f32, f32) -> bool) -> Mask<N> {
        let mut out = [false; N];
        for l in 0..N {
            out[l] = f(self.0[l], b.0[l]);
        }
        out
    }

    /// libm's `expf` per lane: glibc's main path inlined (expf_lanes.rs), libm itself for the
    /// lanes off it.
    #[inline(always)]
    pub fn exp(self) -> Self {
        let mut out = [0.0; N];
        let mut all_main = true;
        for l in 0..N {
            out[l] = exp_main_path(self.0[l]);
            all_main &= on_main_path(self.0[l]);
        }
        if !all_main {
            for l in 0..N {
                if !on_main_path(self.0[l]) {
                    out[l] = self.0[l].exp();
                }
            }
        }
        Lanes(out)
    }

    #[inline(always)]
    pub fn sqrt(self) -> Self {
        let mut out = [0.0; N];
        for l in 0..N {
            out[l] = self.0[l].sqrt();
        }
        Lanes(out)
    }

    /// f32::max per lane (the other value where one is NaN).
    #[inline(always)]
    pub fn max(self, b: Self) -> Self {
        self.zip(b, f32::max)
    }

    #[inline(always)]
    pub fn lt(self, b: Self) -> Mask<N> {
        self.test(b, |x, y| x < y)
    }

    #[inline(always)]
    pub fn gt(self, b: Self) -> Mask<N> {
        self.test(b, |x, y| x > y)
    }

    #[inline(always)]
    pub fn ge(self, b: Self) -> Mask<N> {
        self.test(b, |x, y| x >= y)
    }

    /// `yes` where `m`, else `no`.
    #[inline(always)]
    pub fn select(m: Mask<N>, yes: Self, no: Self) -> Self {
        let mut out = [0.0; N];
        for l in 0..N {
            out[l] = if m[l] { yes.0[l] } else { no.0[l] };
        }
        Lanes(out)
    }

    /// Fills `out[m]` with, lane by lane, value m of that lane's run, `src[at[l] * stride + m]`,
    /// and returns it. On AVX2 each lane's run is read 8 values at a time and transposed into
    /// lanes, not gathered value by value (the SH rows, 48 values per Gaussian with one insert
    /// each, were most of the projection's instructions). `out` starts uninitialised, so that
    /// no pass zeroes what the loads overwrite.
    #[inline(always)]
    pub fn load_runs<'a>(at: [usize; N], src: &[f32], stride: usize, out: &'a mut [MaybeUninit<Self>]) -> &'a [Self] {
        let len = out.len();
        assert!(len <= stride, "a run of {len} values in rows of {stride}");
        // One bounds check per lane; the loads below stay inside these runs.
        let runs: [&[f32]; N] = array_of(|l| &src[at[l] * stride..][..len]);
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if (N == 8 || N == 16) && std::arch::is_x86_feature_detected!("avx2") {
            while done + 8 <= len {
                // Lanes 8..16 are a second 8x8 block: gathered, as they were, they took most of
                // a lego step's projection on Zen 5.
                for first in (0..N).step_by(8) {
                    // SAFETY: the CPU has AVX2, first + 8 <= N, and every run holds values
                    // done..done + 8.
                    unsafe { transpose_8x8(&runs, first, done, &mut out[done..done + 8]) };
                }
                done += 8;
            }
        }
        for m in done..len {
            out[m].write(Lanes::from_fn(|l| runs[l][m]));
        }
        // SAFETY: every entry was written above (the N / 8 transposes together write every lane of theirs).
        unsafe { assume_written(out) }
    }
}

/// `out[j]` lane first + l = `runs[first + l][col + j]` for j, l < 8: an 8x8 transpose. Rows l
/// and l + 4 share a register (one half each, loaded straight into place), so two in-lane 4x4
/// transposes finish it.
///
/// # Safety
/// The CPU must have AVX; first + 8 <= N, out must hold 8 entries and every run col + 8
/// values. Writes lanes first..first + 8 of all 8 entries of `out`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn transpose_8x8<const N: usize>(
    runs: &[&[f32]; N],
    first: usize,
    col: usize,
    out: &mut [MaybeUninit<Lanes<N>>],
) {
    use std::arch::x86_64::*;
    debug_assert!(first + 8 <= N && out.len() == 8 && runs.iter().all(|r| r.len() >= col + 8));
    // No closures: one would be compiled without the caller's target features.
    macro_rules! half {
        // [run l values h*4..h*4+4 | run l+4 values h*4..h*4+4].
        ($h:expr, $l:expr) => {
            _mm256_insertf128_ps::<1>(
                _mm256_castps128_ps256(_mm_loadu_ps(runs[first + $l].as_ptr().add(col + $h * 4))),
                _mm_loadu_ps(runs[first + $l + 4].as_ptr().add(col + $h * 4)),
            )
        };
    }
    unsafe {
        for h in 0..2 {
            let (a, b, c, d) = (half!(h, 0), half!(h, 1), half!(h, 2), half!(h, 3));
            // Per 128-bit half, the 4x4 transpose of rows a, b, c, d.
            let (ab_lo, ab_hi) = (_mm256_unpacklo_ps(a, b), _mm256_unpackhi_ps(a, b));
            let (cd_lo, cd_hi) = (_mm256_unpacklo_ps(c, d), _mm256_unpackhi_ps(c, d));
            let cols = [
                _mm256_shuffle_ps::<0x44>(ab_lo, cd_lo),
                _mm256_shuffle_ps::<0xEE>(ab_lo, cd_lo),
                _mm256_shuffle_ps::<0x44>(ab_hi, cd_hi),
                _mm256_shuffle_ps::<0xEE>(ab_hi, cd_hi),
            ];
            for j in 0..4 {
                _mm256_storeu_ps(out[h * 4 + j].as_mut_ptr().cast::<f32>().add(first), cols[j]);
            }
        }
    }
}

macro_rules! lane_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl<const N: usize> $trait for Lanes<N> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, b: Self) -> Self {
                self.zip(b, |x, y| x $op y)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl<const N: usize> Neg for Lanes<N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|x| -x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_are_the_scalar_operations() {
        let a = Lanes::<8>::from_fn(|l| l as f32 * 0.37 - 1.1);
        let b = Lanes::<8>::from_fn(|l| 2.3 - l as f32 * 0.61);
        for l in 0..8 {
            let (x, y) = (a.0[l], b.0[l]);
            assert_eq!((a + b).0[l].to_bits(), (x + y).to_bits());
            assert_eq!((a - b).0[l].to_bits(), (x - y).to_bits());
            assert_eq!((a * b).0[l].to_bits(), (x * y).to_bits());
            assert_eq!((a / b).0[l].to_bits(), (x / y).to_bits());
            assert_eq!((-a).0[l].to_bits(), (-x).to_bits());
            assert_eq!(a.max(b).0[l].to_bits(), x.max(y).to_bits());
            assert_eq!(a.lt(b)[l], x < y);
            assert_eq!(Lanes::select(a.gt(b), a, b).0[l], if x > y { x } else { y });
        }
        let nan = Lanes::<4>::splat(f32::NAN);
        assert_eq!(nan.max(Lanes::splat(0.1)).0, [0.1; 4]);
        assert_eq!(nan.ge(Lanes::splat(0.0)), [false; 4]);
    }

    #[test]
    fn load_runs_are_the_values_one_load_at_a_time() {
        // Runs of SH rows (3 to 48 values) and shorter runs of longer rows (an active SH degree
        // under the stored one), from scattered Gaussians, the last one included.
        let src: Vec<f32> = (0..48 * 37).map(|v| v as f32 * 0.25 - 3.0).collect();
        for (stride, len) in [(48, 48), (48, 27), (48, 12), (27, 27), (12, 12), (12, 3), (3, 3), (48, 0), (9, 8)] {
            let count = src.len() / stride;
            let at: [usize; 8] = std::array::from_fn(|l| (l * 11 + 5) % count);
            let at = [at[0], at[1], at[2], count - 1, at[4], at[5], at[6], at[7]];
            let mut buf = [MaybeUninit::uninit(); 48];
            let got = Lanes::<8>::load_runs(at, &src, stride, &mut buf[..len]);
            let mut buf16 = [MaybeUninit::uninit(); 48];
            // Lanes 8..16 (the second transposed block) from other Gaussians than lanes 0..8.
            let at16: [usize; 16] = std::array::from_fn(|l| if l == 12 { count - 1 } else { (l * 7 + 3) % count });
            let got16 = Lanes::<16>::load_runs(at16, &src, stride, &mut buf16[..len]);
            assert_eq!(got.len(), len);
            for m in 0..len {
                for l in 0..16 {
                    let want = src[at16[l] * stride + m];
                    assert_eq!(got16[m].0[l], want, "16 lanes, stride {stride} len {len} value {m} lane {l}");
                }
                for l in 0..8 {
                    let want = src[at[l] * stride + m];
                    assert_eq!(got[m].0[l], want, "stride {stride} len {len} value {m} lane {l}");
                }
            }
        }
    }
}
