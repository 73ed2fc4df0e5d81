//! The arithmetic the projection and its backward are written in (project.rs), so that one
//! source runs on one Gaussian (f32, f64) or on N at once (`Lanes`, one Gaussian per lane).
//! Branches become `pick`s, which give the same values. The method names differ from
//! `num_traits::Float`'s so that code bounded by `Real` never sees two candidates.

use std::mem::MaybeUninit;
use std::ops::{Add, Div, Mul, Neg, Sub};

use super::lanes::{Lanes, Mask};
use super::{Real, lit};

/// `[f(0), .., f(M - 1)]`, always inlined. `array::map`, `array::from_fn` and `Iterator::fold`
/// are generic core functions LLVM may leave out of line, and an out-of-line copy is compiled
/// for the baseline CPU: inside the AVX2 kernels it ran as SSE behind a call (8% of lego
/// training went to such copies).
#[inline(always)]
pub fn array_of<T: Copy, const M: usize>(mut f: impl FnMut(usize) -> T) -> [T; M] {
    let first = f(0);
    let mut out = [first; M];
    #[allow(clippy::needless_range_loop)] // a counted loop is the form that surely inlines
    for k in 1..M {
        out[k] = f(k);
    }
    out
}

/// `out` as the values written into it.
///
/// # Safety
/// Every entry of `out` must have been written.
#[inline(always)]
pub unsafe fn assume_written<T>(out: &[MaybeUninit<T>]) -> &[T] {
    // SAFETY: MaybeUninit<T> has the layout of T, and the caller says every entry holds one.
    unsafe { &*(out as *const [MaybeUninit<T>] as *const [T]) }
}

pub trait Arith:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// The float of one lane.
    type Scalar: Real;
    /// A per-lane condition.
    type Mask: Copy;
    /// Which Gaussian each lane holds.
    type Index: Copy;

    /// An f64 literal rounded to the lane type (as `lit`).
    fn lit(x: f64) -> Self;
    /// Every lane `x`.
    fn splat(x: Self::Scalar) -> Self;
    /// Lane l holds `f(at[l])`: its Gaussian's value.
    fn load(at: Self::Index, f: impl Fn(usize) -> Self::Scalar) -> Self;
    /// Fills `out[m]` with each lane's `src[at * stride + m]` (a run of values its Gaussian
    /// stores together: its SH row) and returns it.
    fn load_runs<'a>(
        at: Self::Index,
        src: &[Self::Scalar],
        stride: usize,
        out: &'a mut [MaybeUninit<Self>],
    ) -> &'a [Self];
    /// `f` on every lane (libm calls stay the scalar code's).
    fn each(self, f: impl Fn(Self::Scalar) -> Self::Scalar) -> Self;
    /// e^x on every lane, with the bits of libm's exp of the scalar type.
    fn exp_each(self) -> Self;
    fn root(self) -> Self;
    /// `Float::max` per lane (the other value where one is NaN).
    fn max_of(self, b: Self) -> Self;
    fn less(self, b: Self) -> Self::Mask;
    fn greater(self, b: Self) -> Self::Mask;
    fn at_least(self, b: Self) -> Self::Mask;
    fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    fn not(m: Self::Mask) -> Self::Mask;
    /// `yes` where `m`, else `no`.
    fn pick(m: Self::Mask, yes: Self, no: Self) -> Self;
}

impl<T: Real> Arith for T {
    type Scalar = T;
    type Mask = bool;
    type Index = usize;
    #[inline(always)]
    fn lit(x: f64) -> T {
        lit(x)
    }
    #[inline(always)]
    fn splat(x: T) -> T {
        x
    }
    #[inline(always)]
    fn load(at: usize, f: impl Fn(usize) -> T) -> T {
        f(at)
    }
    #[inline(always)]
    fn load_runs<'a>(at: usize, src: &[T], stride: usize, out: &'a mut [MaybeUninit<T>]) -> &'a [T] {
        assert!(out.len() <= stride, "a run of {} values in rows of {stride}", out.len());
        let run = &src[at * stride..][..out.len()];
        for (o, &v) in out.iter_mut().zip(run) {
            o.write(v);
        }
        // SAFETY: every entry was written above (`run` is as long as `out`).
        unsafe { assume_written(out) }
    }
    #[inline(always)]
    fn each(self, f: impl Fn(T) -> T) -> T {
        f(self)
    }
    #[inline(always)]
    fn exp_each(self) -> T {
        self.exp()
    }
    #[inline(always)]
    fn root(self) -> T {
        self.sqrt()
    }
    #[inline(always)]
    fn max_of(self, b: T) -> T {
        self.max(b)
    }
    #[inline(always)]
    fn less(self, b: T) -> bool {
        self < b
    }
    #[inline(always)]
    fn greater(self, b: T) -> bool {
        self > b
    }
    #[inline(always)]
    fn at_least(self, b: T) -> bool {
        self >= b
    }
    #[inline(always)]
    fn and(a: bool, b: bool) -> bool {
        a && b
    }
    #[inline(always)]
    fn not(m: bool) -> bool {
        !m
    }
    #[inline(always)]
    fn pick(m: bool, yes: T, no: T) -> T {
        if m { yes } else { no }
    }
}

impl<const N: usize> Arith for Lanes<N> {
    type Scalar = f32;
    type Mask = Mask<N>;
    type Index = [usize; N];
    #[inline(always)]
    fn lit(x: f64) -> Self {
        Lanes::splat(lit(x))
    }
    #[inline(always)]
    fn splat(x: f32) -> Self {
        Lanes::splat(x)
    }
    #[inline(always)]
    fn load(at: [usize; N], f: impl Fn(usize) -> f32) -> Self {
        Lanes::from_fn(|l| f(at[l]))
    }
    #[inline(always)]
    fn load_runs<'a>(at: [usize; N], src: &[f32], stride: usize, out: &'a mut [MaybeUninit<Self>]) -> &'a [Self] {
        Lanes::load_runs(at, src, stride, out)
    }
    #[inline(always)]
    fn each(self, f: impl Fn(f32) -> f32) -> Self {
        self.map(f)
    }
    #[inline(always)]
    fn exp_each(self) -> Self {
        self.exp()
    }
    #[inline(always)]
    fn root(self) -> Self {
        self.sqrt()
    }
    #[inline(always)]
    fn max_of(self, b: Self) -> Self {
        self.max(b)
    }
    #[inline(always)]
    fn less(self, b: Self) -> Mask<N> {
        self.lt(b)
    }
    #[inline(always)]
    fn greater(self, b: Self) -> Mask<N> {
        self.gt(b)
    }
    #[inline(always)]
    fn at_least(self, b: Self) -> Mask<N> {
        self.ge(b)
    }
    #[inline(always)]
    fn and(a: Mask<N>, b: Mask<N>) -> Mask<N> {
        array_of(|l| a[l] && b[l])
    }
    #[inline(always)]
    fn not(m: Mask<N>) -> Mask<N> {
        array_of(|l| !m[l])
    }
    #[inline(always)]
    fn pick(m: Mask<N>, yes: Self, no: Self) -> Self {
        Lanes::select(m, yes, no)
    }
}
