//! N f32 lanes as a plain array, for code that runs one computation on N Gaussians at once
//! (project_lanes.rs). Each operation is a per-lane loop that LLVM turns into vector
//! instructions inside the `#[target_feature]` functions that call it, so one source serves
//! AVX-512 (16 lanes) and AVX2 (8). Per lane it is exactly the scalar operation: IEEE add, sub,
//! mul, div and sqrt, and no fused multiply-add (Rust never contracts), so the lanes give the
//! scalar code's bits.

// Lane-index loops over fixed-size arrays are the form LLVM turns into one vector instruction.
#![allow(clippy::needless_range_loop)]

use std::ops::{Add, Div, Mul, Neg, Sub};

#[derive(Clone, Copy, Debug)]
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
}
