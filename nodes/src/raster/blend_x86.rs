//! The f32 tile kernels of composite.rs in explicit x86 SIMD: a tile row of 16 pixels is one
//! AVX-512 vector or two AVX2 ones, with lane masks for "outside the box", "alpha below
//! 1/255" (or power > 0), "done" (forward) and "past its last contributor" (backward). On
//! AVX-512 a box of at most 8 columns puts two rows of 8 in one vector (`TwoRows`), on AVX2 a
//! box of at most 4 columns two rows of 4 (`TwoHalfRows`).
//!
//! Same bytes as the scalar code: per lane the same operations in the same order (a fused
//! multiply-add exactly where the scalar code calls `mul_add`: the exp polynomial, the falloff's
//! quadratic and the forward's blend; elsewhere separate multiply and add; IEEE division;
//! `fastmath::exp_f32` step by step; min/max with the constant second so NaN resolves as Rust's
//! f32::min/max do). Two steps are folded where the result is the same bits: -(0.5 quad) as
//! (-0.5) quad, and exp's lower clamp, which the falloff's bound makes the identity. The
//! backward keeps one sum per tile column in a lane, adding rows top to bottom as the scalar loop
//! does, and combines the columns in `column_tree`'s order (masked lanes add +0 or -0, which
//! leaves a sum unchanged: the sums start at +0 and so are never -0).
//!
//! Safety: every `unsafe` here is either a call of a `#[target_feature]` function, made only
//! after `Isa::supported` confirmed the CPU has the feature, or a vector load/store at
//! `p0 + lane` where p0 = row * 16 + window start and window start + lane count <= 16 (for
//! `TwoRows` and `TwoHalfRows` also at p0 + 16 + lane, the next row: `row_pair` keeps the first
//! row at most 14, so both rows are inside the tile, and lanes outside the box are masked and
//! written back with their old bits), into per-tile buffers whose lengths `check_lengths` and
//! `backward` assert first (prefetch hints never fault).

#![allow(clippy::too_many_arguments)]

use std::arch::x86_64::*;

use super::chords::{Chords, row_chords_avx2, span_bits};
use super::composite::{PAIR_GRAD_FIXED, TILE_PIXELS, TileGradIn, TileRect, TileScratch, column_tree, local_box};
use super::consts::{ALPHA_CAP, ALPHA_MIN, POWER_MIN, TILE_SIZE, TRANSMITTANCE_MIN};
use super::fastmath::{C6, C24, C120, C720, EXP_HI, EXP_LO, LN2_HI, LN2_LO, LOG2E, ROUND};
use super::lit;
use super::prefetch::prefetch;
use super::project::Splat2d;
use super::simd::Isa;

const TS: usize = TILE_SIZE as usize;

/// The vector operations the kernels need, for one register width. Every method is unsafe:
/// it must run inside a function compiled with the width's target features.
trait Lanes: Sized {
    const N: usize;
    /// Two rows per register, for boxes narrower than half the lanes.
    type Paired: PairedRows<Self>;
    type F: Copy;
    type M: Copy;
    unsafe fn splat(x: f32) -> Self::F;
    unsafe fn load(p: *const f32) -> Self::F;
    unsafe fn store(p: *mut f32, v: Self::F);
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn sub(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn mul(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn div(a: Self::F, b: Self::F) -> Self::F;
    /// a b + c rounded once.
    unsafe fn fma(a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    /// min(a, b), b when a is NaN.
    unsafe fn min(a: Self::F, b: Self::F) -> Self::F;
    /// max(a, b), b when a is NaN.
    unsafe fn max(a: Self::F, b: Self::F) -> Self::F;
    /// Sign flipped (exact, like scalar negation).
    unsafe fn neg(a: Self::F) -> Self::F;
    /// m and a < b, m and a <= b, m and a >= b, m and not a < b: one masked compare on
    /// AVX-512, which keeps the masks in mask registers (written as an `and`, the compiler
    /// moved them through general registers and back, on the falloff's chain).
    unsafe fn lt_where(m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    unsafe fn le_where(m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    unsafe fn ge_where(m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    unsafe fn not_lt_where(m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    unsafe fn and(a: Self::M, b: Self::M) -> Self::M;
    /// m ? yes : no per lane.
    unsafe fn select(m: Self::M, yes: Self::F, no: Self::F) -> Self::F;
    /// `v`, hidden from the optimiser: a `select` against a load of p, stored back to p, stays a
    /// blend and a full store instead of becoming a masked store (microcoded on AMD's Zen 2:
    /// measured, the AVX2 forward took 3.5 times as long as on an AVX-512 Intel core).
    unsafe fn opaque(v: Self::F) -> Self::F;
    unsafe fn bits(m: Self::M) -> u32;
    unsafe fn from_bits(b: u32) -> Self::M;
    /// 2^n for the integer n that `shifted` = x log2 e + ROUND carries (`exp_f32`'s scale).
    unsafe fn exp_scale(shifted: Self::F) -> Self::F;
    /// p[k] = v where m.
    unsafe fn store_u32_where(p: *mut u32, m: Self::M, v: u32);
    /// slot < p[k] per lane (values below 2^31).
    unsafe fn below(slot: u32, p: *const u32) -> Self::M;
    /// The first level of `column_tree` (column k plus column k + 8, k < 8) of a record term
    /// whose column sums sit in the lanes of windows `starts[..n]` (other columns +0).
    unsafe fn column_pairs(acc: &[Self::F; 2], starts: [usize; 2], n: usize) -> __m256;
    /// The forward of one splat whose box is narrower than half the lanes.
    unsafe fn forward_narrow(
        t: &ForwardTile,
        done: &mut [u16; TS],
        s: &Splat2d<f32>,
        slot: u32,
        feat: Option<&[f32]>,
        bx: (u32, u32, u32, u32),
    ) -> usize;
    /// The columns of box `bx` each of its rows walks, as bits: its chord (see chords.rs) or
    /// the whole box row.
    unsafe fn row_spans(s: &Splat2d<f32>, r: TileRect, bx: (u32, u32, u32, u32)) -> Chords;
}

struct Avx512;
struct Avx2;

impl Lanes for Avx512 {
    const N: usize = 16;
    type Paired = TwoRows;
    type F = __m512;
    type M = __mmask16;
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        unsafe { _mm512_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        unsafe { _mm512_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        unsafe { _mm512_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn div(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_div_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn min(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_min_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn max(a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_max_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn neg(a: __m512) -> __m512 {
        unsafe { _mm512_xor_ps(a, _mm512_set1_ps(-0.0)) }
    }
    #[inline(always)]
    unsafe fn lt_where(m: __mmask16, a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(m, a, b) }
    }
    #[inline(always)]
    unsafe fn le_where(m: __mmask16, a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(m, a, b) }
    }
    #[inline(always)]
    unsafe fn ge_where(m: __mmask16, a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(m, a, b) }
    }
    #[inline(always)]
    unsafe fn not_lt_where(m: __mmask16, a: __m512, b: __m512) -> __mmask16 {
        unsafe { _mm512_mask_cmp_ps_mask::<_CMP_NLT_UQ>(m, a, b) }
    }
    #[inline(always)]
    unsafe fn and(a: __mmask16, b: __mmask16) -> __mmask16 {
        a & b
    }
    #[inline(always)]
    unsafe fn opaque(v: __m512) -> __m512 {
        v
    }
    #[inline(always)]
    unsafe fn select(m: __mmask16, yes: __m512, no: __m512) -> __m512 {
        unsafe { _mm512_mask_blend_ps(m, no, yes) }
    }
    #[inline(always)]
    unsafe fn bits(m: __mmask16) -> u32 {
        m as u32
    }
    #[inline(always)]
    unsafe fn from_bits(b: u32) -> __mmask16 {
        b as u16
    }
    #[inline(always)]
    unsafe fn exp_scale(shifted: __m512) -> __m512 {
        unsafe {
            let n = _mm512_sub_epi32(_mm512_castps_si512(shifted), _mm512_set1_epi32(ROUND.to_bits() as i32));
            _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_add_epi32(n, _mm512_set1_epi32(127))))
        }
    }
    #[inline(always)]
    unsafe fn store_u32_where(p: *mut u32, m: __mmask16, v: u32) {
        unsafe { _mm512_mask_storeu_epi32(p as *mut i32, m, _mm512_set1_epi32(v as i32)) }
    }
    #[inline(always)]
    unsafe fn below(slot: u32, p: *const u32) -> __mmask16 {
        unsafe { _mm512_cmplt_epu32_mask(_mm512_set1_epi32(slot as i32), _mm512_loadu_si512(p as *const _)) }
    }
    #[inline(always)]
    unsafe fn column_pairs(acc: &[__m512; 2], _: [usize; 2], _: usize) -> __m256 {
        // One 16-lane window holds all 16 columns.
        unsafe { _mm256_add_ps(_mm512_castps512_ps256(acc[0]), _mm512_extractf32x8_ps::<1>(acc[0])) }
    }
    #[inline(always)]
    unsafe fn forward_narrow(
        t: &ForwardTile,
        done: &mut [u16; TS],
        s: &Splat2d<f32>,
        slot: u32,
        feat: Option<&[f32]>,
        bx: (u32, u32, u32, u32),
    ) -> usize {
        unsafe { forward_splat_two_rows::<Avx512, TwoRows>(t, done, s, slot, feat, bx) }
    }
    #[inline(always)]
    unsafe fn row_spans(_: &Splat2d<f32>, _: TileRect, bx: (u32, u32, u32, u32)) -> Chords {
        // A 16-lane window is a whole row, so chords skip only the rows left empty: with them
        // the composite at 800x800 100k went from 37-40 to 42 ms (Zen 5).
        Chords::whole_box(bx)
    }
}

impl Lanes for Avx2 {
    const N: usize = 8;
    type Paired = TwoHalfRows;
    type F = __m256;
    /// All-ones lanes where set.
    type M = __m256;
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        unsafe { _mm256_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        unsafe { _mm256_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        unsafe { _mm256_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn div(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_div_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn min(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_min_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn max(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_max_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn neg(a: __m256) -> __m256 {
        unsafe { _mm256_xor_ps(a, _mm256_set1_ps(-0.0)) }
    }
    #[inline(always)]
    unsafe fn lt_where(m: __m256, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_LT_OQ>(a, b)) }
    }
    #[inline(always)]
    unsafe fn le_where(m: __m256, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_LE_OQ>(a, b)) }
    }
    #[inline(always)]
    unsafe fn ge_where(m: __m256, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_GE_OQ>(a, b)) }
    }
    #[inline(always)]
    unsafe fn not_lt_where(m: __m256, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_andnot_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(a, b), m) }
    }
    #[inline(always)]
    unsafe fn and(a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_and_ps(a, b) }
    }
    // `inline`, not `inline(always)`, which target_feature forbids; callers have AVX, so it
    // inlines.
    #[inline]
    #[target_feature(enable = "avx")]
    unsafe fn opaque(mut v: __m256) -> __m256 {
        // SAFETY: an empty template; the value only passes through a register.
        unsafe { std::arch::asm!("/* {0} */", inout(ymm_reg) v, options(pure, nomem, nostack, preserves_flags)) };
        v
    }
    #[inline(always)]
    unsafe fn select(m: __m256, yes: __m256, no: __m256) -> __m256 {
        unsafe { _mm256_blendv_ps(no, yes, m) }
    }
    #[inline(always)]
    unsafe fn bits(m: __m256) -> u32 {
        unsafe { _mm256_movemask_ps(m) as u32 }
    }
    #[inline(always)]
    unsafe fn from_bits(b: u32) -> __m256 {
        unsafe {
            let lane_bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
            let set = _mm256_and_si256(_mm256_set1_epi32(b as i32), lane_bit);
            _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane_bit))
        }
    }
    #[inline(always)]
    unsafe fn exp_scale(shifted: __m256) -> __m256 {
        unsafe {
            let n = _mm256_sub_epi32(_mm256_castps_si256(shifted), _mm256_set1_epi32(ROUND.to_bits() as i32));
            _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(n, _mm256_set1_epi32(127))))
        }
    }
    #[inline(always)]
    unsafe fn store_u32_where(p: *mut u32, m: __m256, v: u32) {
        // A blend and a full store: `vpmaskmovd` to memory is microcoded on Zen 2.
        unsafe {
            let (p, v) = (p as *mut f32, _mm256_castsi256_ps(_mm256_set1_epi32(v as i32)));
            OneRow::<Avx2>::store_where(p, m, v, _mm256_loadu_ps(p))
        }
    }
    #[inline(always)]
    unsafe fn below(slot: u32, p: *const u32) -> __m256 {
        unsafe {
            let last = _mm256_loadu_si256(p as *const __m256i);
            _mm256_castsi256_ps(_mm256_cmpgt_epi32(last, _mm256_set1_epi32(slot as i32)))
        }
    }
    #[inline(always)]
    unsafe fn column_pairs(acc: &[__m256; 2], starts: [usize; 2], n: usize) -> __m256 {
        unsafe {
            if n == 2 {
                // Columns 0..8 and 8..16.
                return _mm256_add_ps(acc[0], acc[1]);
            }
            // One window at col0: column k + col0 is lane k, so column k pairs a lane with a
            // +0 column, and adding +0 leaves it as it is (sums are never -0): pair k is lane
            // (k - col0) mod 8.
            let col0 = starts[0] as i32;
            let idx = _mm256_and_si256(
                _mm256_sub_epi32(_mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), _mm256_set1_epi32(col0)),
                _mm256_set1_epi32(7),
            );
            _mm256_permutevar8x32_ps(acc[0], idx)
        }
    }
    #[inline(always)]
    unsafe fn forward_narrow(
        t: &ForwardTile,
        done: &mut [u16; TS],
        s: &Splat2d<f32>,
        slot: u32,
        feat: Option<&[f32]>,
        bx: (u32, u32, u32, u32),
    ) -> usize {
        unsafe { forward_splat_two_rows::<Avx2, TwoHalfRows>(t, done, s, slot, feat, bx) }
    }
    #[inline(always)]
    unsafe fn row_spans(s: &Splat2d<f32>, r: TileRect, bx: (u32, u32, u32, u32)) -> Chords {
        unsafe { row_chords_avx2(s, r, bx) }
    }
}

/// How a window's pixel state is reached: one tile row per register ([`OneRow`]) or, for boxes
/// narrower than half the lanes, two rows of half the lanes ([`TwoRows`] on 16 lanes: lanes
/// 8..16 are the row below, same columns; [`TwoHalfRows`] on 8), so that narrow boxes fill the
/// register. Per lane the arithmetic is the same either way.
trait Access<V: Lanes> {
    /// A record term's running column sums.
    type Acc: Copy;
    unsafe fn load(p: *const f32) -> V::F;
    unsafe fn store(p: *mut f32, v: V::F);
    /// p = m ? yes : old, where `old` is what p holds: a blend and a full store
    /// ([`Lanes::opaque`] keeps it from becoming a masked store).
    #[inline(always)]
    unsafe fn store_where(p: *mut f32, m: V::M, yes: V::F, old: V::F) {
        unsafe { Self::store(p, V::opaque(V::select(m, yes, old))) }
    }
    unsafe fn store_u32_where(p: *mut u32, m: V::M, v: u32);
    unsafe fn below(slot: u32, p: *const u32) -> V::M;
    /// acc plus the window's rows, top to bottom (the scalar code's order per column).
    unsafe fn accumulate(acc: Self::Acc, v: V::F) -> Self::Acc;
    /// The same for column sums kept in memory at p.
    unsafe fn accumulate_at(p: *mut f32, v: V::F);
    /// The pixel-centre x of the window's columns, from the tile's row of them at p.
    unsafe fn centres(p: *const f32) -> V::F;
    /// The backward's row terms of the window's rows from tile row ly.
    unsafe fn row_terms(s: &Splat2d<f32>, cy: &Row, ly: u32) -> RowTerms<V::F>;
}

struct OneRow<V>(std::marker::PhantomData<V>);

impl<V: Lanes> Access<V> for OneRow<V> {
    type Acc = V::F;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> V::F {
        unsafe { V::load(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: V::F) {
        unsafe { V::store(p, v) }
    }
    #[inline(always)]
    unsafe fn store_u32_where(p: *mut u32, m: V::M, v: u32) {
        unsafe { V::store_u32_where(p, m, v) }
    }
    #[inline(always)]
    unsafe fn below(slot: u32, p: *const u32) -> V::M {
        unsafe { V::below(slot, p) }
    }
    #[inline(always)]
    unsafe fn accumulate(acc: V::F, v: V::F) -> V::F {
        unsafe { V::add(acc, v) }
    }
    #[inline(always)]
    unsafe fn accumulate_at(p: *mut f32, v: V::F) {
        unsafe { V::store(p, V::add(V::load(p), v)) }
    }
    #[inline(always)]
    unsafe fn centres(p: *const f32) -> V::F {
        unsafe { V::load(p) }
    }
    #[inline(always)]
    unsafe fn row_terms(s: &Splat2d<f32>, cy: &Row, ly: u32) -> RowTerms<V::F> {
        let [_, b, c] = s.conic;
        let dy = row_dy(s, cy, ly);
        unsafe {
            RowTerms { dy: V::splat(dy), c_dy2: V::splat(c * dy * dy), b_dy: V::splat(b * dy), c_dy: V::splat(c * dy) }
        }
    }
}

struct TwoRows;

impl Access<Avx512> for TwoRows {
    type Acc = __m256;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        unsafe { _mm512_insertf32x8::<1>(_mm512_castps256_ps512(_mm256_loadu_ps(p)), _mm256_loadu_ps(p.add(TS))) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        unsafe {
            _mm256_storeu_ps(p, _mm512_castps512_ps256(v));
            _mm256_storeu_ps(p.add(TS), _mm512_extractf32x8_ps::<1>(v));
        }
    }
    #[inline(always)]
    unsafe fn store_u32_where(p: *mut u32, m: __mmask16, v: u32) {
        unsafe {
            let v = _mm256_set1_epi32(v as i32);
            _mm256_mask_storeu_epi32(p as *mut i32, m as u8, v);
            _mm256_mask_storeu_epi32(p.add(TS) as *mut i32, (m >> 8) as u8, v);
        }
    }
    #[inline(always)]
    unsafe fn below(slot: u32, p: *const u32) -> __mmask16 {
        unsafe {
            let lo = _mm256_loadu_si256(p as *const __m256i);
            let hi = _mm256_loadu_si256(p.add(TS) as *const __m256i);
            let last = _mm512_inserti32x8::<1>(_mm512_castsi256_si512(lo), hi);
            _mm512_cmplt_epu32_mask(_mm512_set1_epi32(slot as i32), last)
        }
    }
    #[inline(always)]
    unsafe fn accumulate(acc: __m256, v: __m512) -> __m256 {
        unsafe { _mm256_add_ps(_mm256_add_ps(acc, _mm512_castps512_ps256(v)), _mm512_extractf32x8_ps::<1>(v)) }
    }
    #[inline(always)]
    unsafe fn accumulate_at(p: *mut f32, v: __m512) {
        unsafe { _mm256_storeu_ps(p, TwoRows::accumulate(_mm256_loadu_ps(p), v)) }
    }
    #[inline(always)]
    unsafe fn centres(p: *const f32) -> __m512 {
        unsafe { TwoRows::twice(p) }
    }
    #[inline(always)]
    unsafe fn row_terms(s: &Splat2d<f32>, cy: &Row, ly: u32) -> RowTerms<__m512> {
        unsafe { paired_row_terms::<Avx512, TwoRows>(s, cy, ly) }
    }
}

/// An [`Access`] with two rows per register, `HALF` lanes each: what the two-rows paths need.
trait PairedRows<V: Lanes>: Access<V> {
    /// Lanes per row.
    const HALF: u32;
    /// The HALF values at p in both rows' lanes.
    unsafe fn twice(p: *const f32) -> V::F;
    /// a in the upper row's lanes, b in the lower row's.
    unsafe fn halves(a: f32, b: f32) -> V::F;
    /// Column sums at +0.
    unsafe fn zero() -> Self::Acc;
    /// The HALF column sums as an 8-lane window starting `shift` columns to their left (+0 in
    /// the other lanes).
    unsafe fn as_window8(acc: Self::Acc, shift: usize) -> __m256;
}

/// Row terms of rows ly and ly + 1 in the two halves.
#[inline(always)]
unsafe fn paired_row_terms<V: Lanes, A: PairedRows<V>>(s: &Splat2d<f32>, cy: &Row, ly: u32) -> RowTerms<V::F> {
    let [_, b, c] = s.conic;
    let (dy0, dy1) = (row_dy(s, cy, ly), row_dy(s, cy, ly + 1));
    unsafe {
        RowTerms {
            dy: A::halves(dy0, dy1),
            c_dy2: A::halves(c * dy0 * dy0, c * dy1 * dy1),
            b_dy: A::halves(b * dy0, b * dy1),
            c_dy: A::halves(c * dy0, c * dy1),
        }
    }
}

impl PairedRows<Avx512> for TwoRows {
    const HALF: u32 = 8;
    #[inline(always)]
    unsafe fn twice(p: *const f32) -> __m512 {
        unsafe { _mm512_broadcast_f32x8(_mm256_loadu_ps(p)) }
    }
    #[inline(always)]
    unsafe fn halves(a: f32, b: f32) -> __m512 {
        unsafe { _mm512_insertf32x8::<1>(_mm512_set1_ps(a), _mm256_set1_ps(b)) }
    }
    #[inline(always)]
    unsafe fn zero() -> __m256 {
        unsafe { _mm256_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn as_window8(acc: __m256, _: usize) -> __m256 {
        // Both windows start at min(x0, 8): the shift is 0.
        acc
    }
}

/// [`TwoRows`] for AVX2: a box narrower than 4 columns takes rows ly and ly + 1 in the two
/// 4-lane halves of one register (the 4 columns from min(x0, 12)).
struct TwoHalfRows;

impl Access<Avx2> for TwoHalfRows {
    type Acc = __m128;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        unsafe { _mm256_set_m128(_mm_loadu_ps(p.add(TS)), _mm_loadu_ps(p)) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        unsafe {
            _mm_storeu_ps(p, _mm256_castps256_ps128(v));
            _mm_storeu_ps(p.add(TS), _mm256_extractf128_ps::<1>(v));
        }
    }
    #[inline(always)]
    unsafe fn store_u32_where(p: *mut u32, m: __m256, v: u32) {
        unsafe {
            let (p, v) = (p as *mut f32, _mm256_castsi256_ps(_mm256_set1_epi32(v as i32)));
            TwoHalfRows::store_where(p, m, v, TwoHalfRows::load(p));
        }
    }
    #[inline(always)]
    unsafe fn below(slot: u32, p: *const u32) -> __m256 {
        unsafe {
            let last = _mm256_castps_si256(TwoHalfRows::load(p as *const f32));
            _mm256_castsi256_ps(_mm256_cmpgt_epi32(last, _mm256_set1_epi32(slot as i32)))
        }
    }
    #[inline(always)]
    unsafe fn accumulate(acc: __m128, v: __m256) -> __m128 {
        unsafe { _mm_add_ps(_mm_add_ps(acc, _mm256_castps256_ps128(v)), _mm256_extractf128_ps::<1>(v)) }
    }
    #[inline(always)]
    unsafe fn accumulate_at(p: *mut f32, v: __m256) {
        unsafe { _mm_storeu_ps(p, TwoHalfRows::accumulate(_mm_loadu_ps(p), v)) }
    }
    #[inline(always)]
    unsafe fn centres(p: *const f32) -> __m256 {
        unsafe { TwoHalfRows::twice(p) }
    }
    #[inline(always)]
    unsafe fn row_terms(s: &Splat2d<f32>, cy: &Row, ly: u32) -> RowTerms<__m256> {
        unsafe { paired_row_terms::<Avx2, TwoHalfRows>(s, cy, ly) }
    }
}

impl PairedRows<Avx2> for TwoHalfRows {
    const HALF: u32 = 4;
    #[inline(always)]
    unsafe fn twice(p: *const f32) -> __m256 {
        unsafe {
            let row = _mm_loadu_ps(p);
            _mm256_set_m128(row, row)
        }
    }
    #[inline(always)]
    unsafe fn halves(a: f32, b: f32) -> __m256 {
        unsafe { _mm256_set_m128(_mm_set1_ps(b), _mm_set1_ps(a)) }
    }
    #[inline(always)]
    unsafe fn zero() -> __m128 {
        unsafe { _mm_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn as_window8(acc: __m128, shift: usize) -> __m256 {
        // Lane l takes column l - shift; the lanes left over read the +0 upper half.
        unsafe {
            let idx = _mm256_and_si256(
                _mm256_sub_epi32(_mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7), _mm256_set1_epi32(shift as i32)),
                _mm256_set1_epi32(7),
            );
            _mm256_permutevar8x32_ps(_mm256_set_m128(_mm_setzero_ps(), acc), idx)
        }
    }
}

/// One Gaussian's constants in lanes.
struct Splat<V: Lanes> {
    mean_x: V::F,
    a: V::F,
    b: V::F,
    opacity: V::F,
    color: [V::F; 3],
    depth: V::F,
}

impl<V: Lanes> Splat<V> {
    #[inline(always)]
    unsafe fn new(s: &Splat2d<f32>) -> Self {
        unsafe {
            Splat {
                mean_x: V::splat(s.mean[0]),
                a: V::splat(s.conic[0]),
                b: V::splat(s.conic[1]),
                opacity: V::splat(s.opacity),
                color: [V::splat(s.color[0]), V::splat(s.color[1]), V::splat(s.color[2])],
                depth: V::splat(s.depth),
            }
        }
    }
}

/// `fastmath::exp_f32` lane-wise for x >= POWER_MIN (the falloff's bound), where its lower clamp
/// at EXP_LO is the identity and is left out: it sat on the falloff's dependency chain, which
/// is what the tile kernels wait for.
#[inline(always)]
unsafe fn exp_above_lo<V: Lanes>(x: V::F) -> V::F {
    const { assert!(EXP_LO <= FALLOFF_POWER_MIN) };
    unsafe {
        let x = V::min(x, V::splat(EXP_HI));
        let shifted = V::add(V::mul(x, V::splat(LOG2E)), V::splat(ROUND));
        let n = V::sub(shifted, V::splat(ROUND));
        let r = V::sub(V::sub(x, V::mul(n, V::splat(LN2_HI))), V::mul(n, V::splat(LN2_LO)));
        let one = V::splat(1.0);
        let mut p = V::fma(r, V::splat(C720), V::splat(C120));
        p = V::fma(r, p, V::splat(C24));
        p = V::fma(r, p, V::splat(C6));
        p = V::fma(r, p, V::splat(0.5));
        p = V::fma(r, p, one);
        p = V::fma(r, p, one);
        V::mul(p, V::exp_scale(shifted))
    }
}

/// `consts::POWER_MIN` as the kernels' f32 (exact).
const FALLOFF_POWER_MIN: f32 = POWER_MIN as f32;

/// composite.rs `falloff` lane-wise at dx (per lane) and dy, for the lanes of `lanes`: (alpha,
/// exp(power), keep and in `lanes`). `c_dy2` is c dy dy, computed once per row in scalar (the
/// same rounding as per pixel).
#[inline(always)]
unsafe fn falloff<V: Lanes>(s: &Splat<V>, dx: V::F, dy: V::F, c_dy2: V::F, lanes: V::M) -> (V::F, V::F, V::M) {
    unsafe {
        let quad = V::fma(V::mul(s.a, dx), dx, c_dy2);
        let cross = V::mul(V::mul(s.b, dx), dy);
        // (-0.5) quad is -(0.5 quad) to the bit (rounding is symmetric in sign) one operation
        // sooner; only a NaN's sign differs, and a NaN power is never kept and maps to POWER_MIN.
        let power = V::sub(V::mul(V::splat(-0.5), quad), cross);
        let e = exp_above_lo::<V>(V::max(power, V::splat(FALLOFF_POWER_MIN)));
        let alpha = V::min(V::mul(s.opacity, e), V::splat(lit(ALPHA_CAP)));
        let keep = V::ge_where(V::le_where(lanes, power, V::splat(0.0)), alpha, V::splat(lit(ALPHA_MIN)));
        (alpha, e, keep)
    }
}

/// Window starts covering local columns x0..=x1 with N-lane windows: one 16-lane window, or
/// for 8 lanes one window (from min(x0, 8)) when the box is narrower than 8, else two.
#[inline(always)]
fn windows<V: Lanes>(x0: u32, x1: u32) -> ([usize; 2], usize) {
    if V::N == 16 {
        ([0, 0], 1)
    } else if x1 - x0 < 8 {
        ([x0.min(8) as usize, 0], 1)
    } else {
        ([0, 8], 2)
    }
}

/// The rest of `column_tree` from its first level: (k, k + 4), then (k, k + 2), then (0, 1).
#[inline(always)]
unsafe fn pairs_tree(s8: __m256) -> f32 {
    unsafe {
        let s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps::<1>(s8));
        let s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
        _mm_cvtss_f32(_mm_add_ss(s2, _mm_shuffle_ps::<0b01>(s2, s2)))
    }
}

/// One tile row of values on a cache line.
#[derive(Clone, Copy)]
#[repr(align(64))]
struct Row([f32; 16]);

/// Pixel-centre x of every tile column.
fn centres_x(r: TileRect) -> Row {
    Row(std::array::from_fn(|k| lit((r.x0 + k as u32) as f64 + 0.5)))
}

/// Pixel-centre y of every tile row, once per tile rather than a conversion per row and splat.
fn centres_y(r: TileRect) -> Row {
    Row(std::array::from_fn(|k| lit((r.y0 + k as u32) as f64 + 0.5)))
}

/// The buffer lengths the raw-pointer accesses rely on.
fn check_lengths(sc: &TileScratch<f32>, channels: usize) {
    assert!(
        sc.trans.len() == TILE_PIXELS
            && sc.last.len() == TILE_PIXELS
            && sc.depth.len() == TILE_PIXELS
            && sc.color.len() == 3 * TILE_PIXELS
            && sc.features.len() >= channels * TILE_PIXELS
            && sc.feat_cols.len() >= 16 * channels,
        "tile scratch sized for fewer channels than {channels}"
    );
}

/// *p += w value where `blend` (no closure: it would be compiled without the target features).
#[inline(always)]
unsafe fn blend_into<V: Lanes, A: Access<V>>(p: *mut f32, blend: V::M, w: V::F, value: V::F) {
    unsafe {
        let old = A::load(p);
        A::store_where(p, blend, V::fma(w, value, old), old);
    }
}

#[inline(always)]
unsafe fn forward<V: Lanes>(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    sc: &mut TileScratch<f32>,
) {
    let ch = features.map_or(0, |(_, c)| c);
    check_lengths(sc, ch);
    let mut remaining = sc.reset_forward(r);
    let tile = ForwardTile {
        r,
        cx: centres_x(r),
        cy: centres_y(r),
        trans: sc.trans.as_mut_ptr(),
        last: sc.last.as_mut_ptr(),
        depth: sc.depth.as_mut_ptr(),
        color: sc.color.as_mut_ptr(),
        features: sc.features.as_mut_ptr(),
    };
    unsafe {
        for (slot, &id) in list.iter().enumerate() {
            if remaining == 0 {
                break;
            }
            prefetch_splat(splats, list, slot + PREFETCH_AHEAD);
            let s = &splats[id as usize];
            let Some(bx) = local_box(s, r) else {
                continue;
            };
            let feat = features.map(|(f, c)| &f[id as usize * c..id as usize * c + c]);
            // Boxes narrower than half a register take two rows per register (measured:
            // 16-lane rows composited 1M tiny splats at half the speed of two rows of 8; on
            // AVX2 two rows of 4 took a lego step's composite from 11.6 to 9.5 ms).
            remaining -= if bx.1 - bx.0 < (V::N / 2) as u32 {
                V::forward_narrow(&tile, &mut sc.done, s, slot as u32, feat, bx)
            } else {
                forward_splat::<V>(&tile, &mut sc.done, s, slot as u32, feat, bx)
            };
        }
    }
}

/// Where the forward of one tile keeps its state (raw pointers into buffers whose lengths
/// `forward` asserted).
struct ForwardTile {
    r: TileRect,
    cx: Row,
    /// Pixel-centre y of every tile row.
    cy: Row,
    trans: *mut f32,
    last: *mut u32,
    depth: *mut f32,
    color: *mut f32,
    features: *mut f32,
}

/// Blends splat `s` (list entry `slot`) into its box (each row's chord of it); returns how many
/// pixels saturated.
#[inline(always)]
unsafe fn forward_splat<V: Lanes>(
    t: &ForwardTile,
    done: &mut [u16; TS],
    s: &Splat2d<f32>,
    slot: u32,
    feat: Option<&[f32]>,
    (x0, x1, y0, y1): (u32, u32, u32, u32),
) -> usize {
    let lane_bits = (1u32 << V::N) - 1;
    let (starts, n_windows) = windows::<V>(x0, x1);
    let mut saturated_count = 0;
    unsafe {
        // Chords from 4 rows up: below that they cost more than the windows they skip (a lego
        // step's forward had 7.6% more instructions with them on every box, 0.6% with this).
        let bx = (x0, x1, y0, y1);
        let chords = if y1 - y0 >= 3 { V::row_spans(s, t.r, bx) } else { Chords::whole_box(bx) };
        let Some((y0, y1)) = chords.row_range() else {
            return 0;
        };
        let v = Splat::<V>::new(s);
        for ly in y0..=y1 {
            let open = chords.spans[ly as usize] & !(done[ly as usize] as u32);
            if open == 0 {
                continue;
            }
            let dy = row_dy(s, &t.cy, ly);
            let (dy_v, c_dy2) = (V::splat(dy), V::splat(s.conic[2] * dy * dy));
            for &col0 in &starts[..n_windows] {
                let lanes = (open >> col0) & lane_bits;
                if lanes == 0 {
                    continue;
                }
                let dx = V::sub(v.mean_x, V::load(t.cx.0.as_ptr().add(col0)));
                let p0 = ly as usize * TS + col0;
                let sat_bits = forward_window::<V, OneRow<V>>(t, &v, slot, feat, p0, lanes, dx, dy_v, c_dy2);
                if sat_bits != 0 {
                    done[ly as usize] |= (sat_bits << col0) as u16;
                    saturated_count += sat_bits.count_ones() as usize;
                }
            }
        }
    }
    saturated_count
}

/// `forward_splat` for a box narrower than half the lanes: two rows in one register (the
/// window of `A::HALF` columns at min(x0, 16 - HALF)), pairs as `row_pair` gives them.
#[inline(always)]
unsafe fn forward_splat_two_rows<V: Lanes, A: PairedRows<V>>(
    t: &ForwardTile,
    done: &mut [u16; TS],
    s: &Splat2d<f32>,
    slot: u32,
    feat: Option<&[f32]>,
    (x0, x1, y0, y1): (u32, u32, u32, u32),
) -> usize {
    let half_bits = (1u32 << A::HALF) - 1;
    let box_bits = span_bits(x0, x1);
    let col0 = x0.min(TS as u32 - A::HALF) as usize;
    let mut saturated_count = 0;
    unsafe {
        let v = Splat::<V>::new(s);
        let dx = V::sub(v.mean_x, A::twice(t.cx.0.as_ptr().add(col0)));
        let c = s.conic[2];
        let mut ly = y0;
        while ly <= y1 {
            let (top, in_box) = row_pair(ly, y1);
            let (r0, r1) = (top as usize, top as usize + 1);
            let open = [(r0, in_box[0]), (r1, in_box[1])]
                .map(|(r, walk)| ((box_bits & !(done[r] as u32)) >> col0) & half_bits & (walk as u32).wrapping_neg());
            let lanes = open[0] | open[1] << A::HALF;
            if lanes != 0 {
                let (dy0, dy1) = (row_dy(s, &t.cy, top), row_dy(s, &t.cy, top + 1));
                let (dy_v, c_dy2) = (A::halves(dy0, dy1), A::halves(c * dy0 * dy0, c * dy1 * dy1));
                let p0 = r0 * TS + col0;
                let sat = forward_window::<V, A>(t, &v, slot, feat, p0, lanes, dx, dy_v, c_dy2);
                if sat != 0 {
                    done[r0] |= ((sat & half_bits) << col0) as u16;
                    done[r1] |= ((sat >> A::HALF) << col0) as u16;
                    saturated_count += sat.count_ones() as usize;
                }
            }
            ly += 2;
        }
    }
    saturated_count
}

/// The pair of rows a narrow box walks from its row ly (y1 its last row): rows top and
/// top + 1, and whether each is to be walked. An odd count's last row pairs with the row
/// below, or at the tile's last row with the row above, and that row's lanes stay closed, so
/// every row of a narrow box takes the two-rows path (a lane closed there adds +0 or -0 to a
/// column sum, which leaves it as it is).
#[inline(always)]
fn row_pair(ly: u32, y1: u32) -> (u32, [bool; 2]) {
    let top = ly.min(TS as u32 - 2);
    (top, [top == ly, top < y1])
}

/// Pixel-centre dy of tile row ly (the scalar code's rounding), from the tile's `centres_y`.
#[inline(always)]
fn row_dy(s: &Splat2d<f32>, cy: &Row, ly: u32) -> f32 {
    s.mean[1] - cy.0[ly as usize]
}

/// Blends one window (lanes `lanes` open) at p0; returns the lanes that saturated.
#[inline(always)]
unsafe fn forward_window<V: Lanes, A: Access<V>>(
    t: &ForwardTile,
    v: &Splat<V>,
    slot: u32,
    feat: Option<&[f32]>,
    p0: usize,
    lanes: u32,
    dx: V::F,
    dy_v: V::F,
    c_dy2: V::F,
) -> u32 {
    unsafe {
        let (one, t_min) = (V::splat(1.0), V::splat(lit(TRANSMITTANCE_MIN)));
        let (alpha, _, active) = falloff::<V>(v, dx, dy_v, c_dy2, V::from_bits(lanes));
        // No early return where no lane blends: closed lanes are written back with their old
        // bits, and that branch waits for the end of the falloff's chain and often mispredicts
        // (lego, cachegrind's model: forward mispredicts -13%, instructions +3%).
        // Zero where inactive: alpha t there may be subnormal (see backward_update).
        let alpha = V::select(active, alpha, V::splat(0.0));
        let tr = A::load(t.trans.add(p0));
        let next = V::mul(tr, V::sub(one, alpha));
        let saturated = V::lt_where(active, next, t_min);
        let blend = V::not_lt_where(active, next, t_min);
        let sat_bits = V::bits(saturated);
        let w = V::mul(alpha, tr);
        for c in 0..3 {
            blend_into::<V, A>(t.color.add(c * TILE_PIXELS + p0), blend, w, v.color[c]);
        }
        blend_into::<V, A>(t.depth.add(p0), blend, w, v.depth);
        if let Some(f) = feat {
            for (k, &fk) in f.iter().enumerate() {
                blend_into::<V, A>(t.features.add(k * TILE_PIXELS + p0), blend, w, V::splat(fk));
            }
        }
        A::store_where(t.trans.add(p0), blend, next, tr);
        A::store_u32_where(t.last.add(p0), blend, slot + 1);
        sat_bits
    }
}

/// Where the backward of one tile keeps its state (raw pointers into buffers whose lengths
/// `backward` asserted), so each splat's pass can pick its own lane width.
struct BackwardTile<'a> {
    cx: Row,
    /// Pixel-centre y of every tile row.
    cy: Row,
    trans: *mut f32,
    behind: *mut f32,
    feat_behind: *mut f32,
    feat_cols: *mut f32,
    t_final: *const f32,
    last: *const u32,
    v_color: *const f32,
    v_alpha: Option<&'a [f32]>,
    v_features: Option<&'a [f32]>,
    background: [f32; 3],
}

/// Software prefetch distance in list entries: splats are read in list order but lie
/// scattered in memory (1M-splat scenes miss the caches on every one).
const PREFETCH_AHEAD: usize = 8;

#[inline(always)]
fn prefetch_splat(splats: &[Splat2d<f32>], list: &[u32], at: usize) {
    if let Some(&id) = list.get(at) {
        prefetch(splats, id as usize);
    }
}

#[inline(always)]
unsafe fn backward<V: Lanes>(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    g: &TileGradIn<f32>,
    sc: &mut TileScratch<f32>,
    out: &mut [f32],
) {
    let ch = features.map_or(0, |(_, c)| c);
    check_lengths(sc, ch);
    assert!(g.final_trans.len() == TILE_PIXELS && g.last.len() == TILE_PIXELS && g.v_color.len() == 3 * TILE_PIXELS);
    assert!(g.v_alpha.is_none_or(|a| a.len() == TILE_PIXELS), "alpha gradient not one tile");
    assert!(g.v_features.is_none_or(|f| f.len() >= ch * TILE_PIXELS), "feature gradient not one tile");
    out.fill(0.0);
    sc.trans.copy_from_slice(g.final_trans);
    sc.color.fill(0.0);
    sc.features.fill(0.0);
    let max_last = g.last.iter().copied().max().unwrap_or(0) as usize;
    let tile = BackwardTile {
        cx: centres_x(r),
        cy: centres_y(r),
        trans: sc.trans.as_mut_ptr(),
        behind: sc.color.as_mut_ptr(),
        feat_behind: sc.features.as_mut_ptr(),
        feat_cols: sc.feat_cols.as_mut_ptr(),
        t_final: g.final_trans.as_ptr(),
        last: g.last.as_ptr(),
        v_color: g.v_color.as_ptr(),
        v_alpha: g.v_alpha,
        v_features: g.v_features,
        background: g.background,
    };
    unsafe {
        // Each splat's windows are evaluated before the splat behind it is updated (see
        // `SplatWindows`); `ahead` indexes the buffer being evaluated.
        let mut bufs = [SplatWindows::<V>::new(), SplatWindows::<V>::new()];
        let (mut ahead, mut waiting) = (0, false);
        for slot in (0..max_last).rev() {
            prefetch_splat(splats, list, slot.wrapping_sub(PREFETCH_AHEAD));
            let s = &splats[list[slot] as usize];
            let Some(bx) = local_box(s, r) else {
                continue;
            };
            // A splat with no walked lane it keeps adds nothing: its record stays +0, which
            // is what its column sums would give.
            if !backward_evaluate_splat::<V>(&tile, s, slot as u32, bx, &mut bufs[ahead]) {
                continue;
            }
            if waiting {
                backward_finish_splat::<V>(&tile, list, splats, features, &bufs[1 - ahead], out);
            }
            (ahead, waiting) = (1 - ahead, true);
        }
        if waiting {
            backward_finish_splat::<V>(&tile, list, splats, features, &bufs[1 - ahead], out);
        }
    }
}

/// Updates the pixels of an evaluated splat and writes its record.
#[inline(always)]
unsafe fn backward_finish_splat<V: Lanes>(
    t: &BackwardTile,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    w: &SplatWindows<V>,
    out: &mut [f32],
) {
    let ch = features.map_or(0, |(_, c)| c);
    let (slot, id) = (w.slot as usize, list[w.slot as usize] as usize);
    let s = &splats[id];
    let feat = features.map(|(f, c)| &f[id * c..id * c + c]).filter(|_| t.v_features.is_some());
    unsafe {
        if ch > 0 {
            // No memset call per record when there are no feature channels.
            std::ptr::write_bytes(t.feat_cols, 0, 16 * ch);
        }
        let sums = if w.narrow {
            backward_update_narrow::<V, V::Paired>(t, s, feat, w)
        } else {
            backward_update_wide::<V>(t, s, feat, w)
        };
        let stride = PAIR_GRAD_FIXED + ch;
        let rec = &mut out[slot * stride..(slot + 1) * stride];
        rec[..PAIR_GRAD_FIXED].copy_from_slice(&sums);
        for k in 0..ch {
            rec[PAIR_GRAD_FIXED + k] = column_tree(std::slice::from_raw_parts(t.feat_cols.add(16 * k), 16));
        }
    }
}

/// Most windows a splat's box has in a tile: 16 rows of two 8-lane windows.
const MAX_WINDOWS: usize = 2 * TS;

/// One splat's evaluated windows in a tile, in the scalar code's order. The backward evaluates
/// the falloff of every window of a splat before it updates the pixels for the splat behind it
/// (software pipelining): the falloff's long exp chain reads no pixel state, and a window's
/// work from start to end is longer than the out-of-order window, so without this the chains
/// of one window hardly overlap anything (measured on an idle Zen 2: 800x800 10k backward per
/// tile 110 -> 73 ms).
struct SplatWindows<V: Lanes> {
    slot: u32,
    bx: (u32, u32, u32, u32),
    /// Two rows per register (`Lanes::Paired`): the box is narrower than half the lanes
    /// (half the divisions for the same pixels).
    narrow: bool,
    n: usize,
    windows: [Evaluated<V>; MAX_WINDOWS],
}

impl<V: Lanes> SplatWindows<V> {
    #[inline(always)]
    unsafe fn new() -> Self {
        let none = unsafe { Evaluated::<V>::none() };
        SplatWindows { slot: 0, bx: (0, 0, 0, 0), narrow: false, n: 0, windows: [none; MAX_WINDOWS] }
    }

    #[inline(always)]
    unsafe fn push(&mut self, w: Option<Evaluated<V>>) {
        if let Some(w) = w {
            // Written always and kept where a lane is active: a branch there would wait for the
            // end of the exp chain, and a mispredicted one discards the work behind it
            // (cachegrind's model: a third fewer mispredicts, 1.6% more instructions).
            self.windows[self.n] = w;
            self.n += unsafe { w.any_active() } as usize;
        }
    }
}

/// Evaluates the windows of splat `s` (list entry `slot`, box `bx`) into `out`; false when no
/// lane of them is walked and kept.
#[inline(always)]
unsafe fn backward_evaluate_splat<V: Lanes>(
    t: &BackwardTile,
    s: &Splat2d<f32>,
    slot: u32,
    bx: (u32, u32, u32, u32),
    out: &mut SplatWindows<V>,
) -> bool {
    let (x0, x1, y0, y1) = bx;
    let box_bits = span_bits(x0, x1);
    (out.slot, out.bx, out.n) = (slot, bx, 0);
    out.narrow = x1 - x0 < (V::N / 2) as u32;
    unsafe {
        let v = Splat::<V>::new(s);
        if out.narrow {
            backward_evaluate_pairs::<V, V::Paired>(t, s, &v, slot, bx, out);
        } else {
            // Every window of the box, not only those meeting their row's chord as in the
            // forward: the skipped falloffs saved less than the chords and the branches cost
            // (backward per tile 3% slower at 800x800 100k).
            let lane_bits = (1u32 << V::N) - 1;
            let (starts, n_windows) = windows::<V>(x0, x1);
            for ly in y0..=y1 {
                let rows = OneRow::<V>::row_terms(s, &t.cy, ly);
                for (wi, &col0) in starts[..n_windows].iter().enumerate() {
                    let lanes = (box_bits >> col0) & lane_bits;
                    let dx = V::sub(v.mean_x, V::load(t.cx.0.as_ptr().add(col0)));
                    let p0 = ly as usize * TS + col0;
                    out.push(backward_evaluate::<V, OneRow<V>>(t, &v, slot, p0, (col0, wi), lanes, dx, rows));
                }
            }
        }
    }
    out.n > 0
}

/// The row pairs of a narrow box (the `A::HALF` columns at min(x0, 16 - HALF)), as `row_pair`
/// gives them.
#[inline(always)]
unsafe fn backward_evaluate_pairs<V: Lanes, A: PairedRows<V>>(
    t: &BackwardTile,
    s: &Splat2d<f32>,
    v: &Splat<V>,
    slot: u32,
    (x0, x1, y0, y1): (u32, u32, u32, u32),
    out: &mut SplatWindows<V>,
) {
    let col0 = x0.min(TS as u32 - A::HALF) as usize;
    let lanes = (span_bits(x0, x1) >> col0) & ((1u32 << A::HALF) - 1);
    unsafe {
        let dx = V::sub(v.mean_x, A::centres(t.cx.0.as_ptr().add(col0)));
        let mut ly = y0;
        while ly <= y1 {
            let (top, in_box) = row_pair(ly, y1);
            let walked =
                lanes & (in_box[0] as u32).wrapping_neg() | lanes << A::HALF & (in_box[1] as u32).wrapping_neg();
            let rows = A::row_terms(s, &t.cy, top);
            out.push(backward_evaluate::<V, A>(t, v, slot, top as usize * TS + col0, (col0, 0), walked, dx, rows));
            ly += 2;
        }
    }
}

/// The pixel updates of a splat evaluated as `narrow`: the row pairs' column sums, moved to
/// the 8-lane window at min(x0, 8) for `column_sums`; returns the record's sums. Every column
/// keeps the scalar code's top-to-bottom order.
#[inline(always)]
unsafe fn backward_update_narrow<V: Lanes, A: PairedRows<V>>(
    t: &BackwardTile,
    s: &Splat2d<f32>,
    feat: Option<&[f32]>,
    w: &SplatWindows<V>,
) -> [f32; PAIR_GRAD_FIXED] {
    let (x0, x1, _, _) = w.bx;
    unsafe {
        let v = Splat::<V>::new(s);
        let mut paired = [A::zero(); PAIR_GRAD_FIXED];
        for e in &w.windows[..w.n] {
            backward_update::<V, A>(t, (s, &v), feat, e, &mut paired);
        }
        let col0 = x0.min(TS as u32 - A::HALF) as usize;
        let shift = col0 - x0.min(8) as usize;
        let mut acc = [[_mm256_setzero_ps(); PAIR_GRAD_FIXED]; 2];
        for k in 0..PAIR_GRAD_FIXED {
            acc[0][k] = A::as_window8(paired[k], shift);
        }
        column_sums::<Avx2>(&acc, x0, x1)
    }
}

/// The pixel updates of a splat evaluated one row per register; returns the record's sums.
/// The column sums stay in registers across the rows and are combined there in
/// `column_tree`'s order.
#[inline(always)]
unsafe fn backward_update_wide<V: Lanes>(
    t: &BackwardTile,
    s: &Splat2d<f32>,
    feat: Option<&[f32]>,
    w: &SplatWindows<V>,
) -> [f32; PAIR_GRAD_FIXED] {
    unsafe {
        let v = Splat::<V>::new(s);
        let mut acc = [[V::splat(0.0); PAIR_GRAD_FIXED]; 2];
        for e in &w.windows[..w.n] {
            backward_update::<V, OneRow<V>>(t, (s, &v), feat, e, &mut acc[e.wi]);
        }
        column_sums::<V>(&acc, w.bx.0, w.bx.1)
    }
}

/// A record's sums from the column sums of the windows of box columns x0..=x1.
#[inline(always)]
unsafe fn column_sums<V: Lanes>(acc: &[[V::F; PAIR_GRAD_FIXED]; 2], x0: u32, x1: u32) -> [f32; PAIR_GRAD_FIXED] {
    let (starts, n_windows) = windows::<V>(x0, x1);
    // A loop, not array::from_fn: a closure would be compiled without the target features.
    let mut sums = [0.0f32; PAIR_GRAD_FIXED];
    for k in 0..PAIR_GRAD_FIXED {
        sums[k] = unsafe { pairs_tree(V::column_pairs(&[acc[0][k], acc[1][k]], starts, n_windows)) };
    }
    sums
}

/// Per-row values of the falloff and its gradient: dy, c dy dy, b dy and c dy (computed in
/// scalar per row, the same rounding as per pixel).
#[derive(Clone, Copy)]
struct RowTerms<F> {
    dy: F,
    c_dy2: F,
    b_dy: F,
    c_dy: F,
}

/// A window whose falloff is evaluated, waiting for its pixel update (see `SplatWindows`). It
/// keeps only the falloff's results: the update derives dx and the row terms again, which
/// costs less than keeping them.
struct Evaluated<V: Lanes> {
    ly: u32,
    col0: usize,
    /// Which window of its row (the column sums it adds to).
    wi: usize,
    alpha: V::F,
    e: V::F,
    active: V::M,
}

// By hand: a derive would ask for V: Copy.
impl<V: Lanes> Clone for Evaluated<V> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<V: Lanes> Copy for Evaluated<V> {}

impl<V: Lanes> Evaluated<V> {
    /// A placeholder (no lane active).
    #[inline(always)]
    unsafe fn none() -> Self {
        unsafe { Evaluated { ly: 0, col0: 0, wi: 0, alpha: V::splat(0.0), e: V::splat(0.0), active: V::from_bits(0) } }
    }

    /// Whether a lane is walked and kept: only such windows are updated.
    #[inline(always)]
    unsafe fn any_active(&self) -> bool {
        unsafe { V::bits(self.active) != 0 }
    }
}

/// The falloff of one window (lanes `lanes` of the box) of `backward_splat` at p0, or None
/// when no lane there is walked. Reads no pixel state.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn backward_evaluate<V: Lanes, A: Access<V>>(
    t: &BackwardTile,
    v: &Splat<V>,
    slot: u32,
    p0: usize,
    (col0, wi): (usize, usize),
    lanes: u32,
    dx: V::F,
    rows: RowTerms<V::F>,
) -> Option<Evaluated<V>> {
    unsafe {
        let walked = V::and(A::below(slot, t.last.add(p0)), V::from_bits(lanes));
        if V::bits(walked) == 0 {
            return None;
        }
        let (alpha, e, active) = falloff::<V>(v, dx, rows.dy, rows.c_dy2, walked);
        Some(Evaluated { ly: (p0 / TS) as u32, col0, wi, alpha, e, active })
    }
}

/// The pixel update of an evaluated window of `backward_splat`: updates the pixel state and
/// adds the record terms into `sums`.
#[inline(always)]
unsafe fn backward_update<V: Lanes, A: Access<V>>(
    t: &BackwardTile,
    (s, v): (&Splat2d<f32>, &Splat<V>),
    feat: Option<&[f32]>,
    w: &Evaluated<V>,
    sums: &mut [A::Acc; PAIR_GRAD_FIXED],
) {
    let Evaluated { ly, col0, alpha, e, active, .. } = *w;
    let p0 = ly as usize * TS + col0;
    unsafe {
        let dx = V::sub(v.mean_x, A::centres(t.cx.0.as_ptr().add(col0)));
        let rows = &A::row_terms(s, &t.cy, ly);
        let (zero, one, half, cap) = (V::splat(0.0), V::splat(1.0), V::splat(0.5), V::splat(lit(ALPHA_CAP)));
        let dy_v = rows.dy;
        // Zeros in inactive lanes keep their products out of the subnormal range (a microcode
        // assist per instruction) and make every record term there +0 or -0 without a mask: w
        // is +0, so w times a finite upstream gradient (`backward_tile` checked) is a zero, and
        // v_alpha is zeroed where capped or inactive, so every term built on it is too (dx, dy,
        // e and the conic, which the dilation bounds by 1 / 0.3, are finite). Adding a zero
        // leaves a column sum as it was: sums start at +0 and so are never -0.
        let (alpha, e) = (V::select(active, alpha, zero), V::select(active, e, zero));
        let one_minus = V::sub(one, alpha);
        let inv = V::div(one, one_minus);
        let t_old = A::load(t.trans.add(p0));
        let t_before = V::div(t_old, one_minus);
        let tf = A::load(t.t_final.add(p0));
        let w = V::mul(alpha, t_before);
        let mut v_alpha = zero;
        for k in 0..3 {
            let q = k * TILE_PIXELS + p0;
            let vc = A::load(t.v_color.add(q));
            sums[6 + k] = A::accumulate(sums[6 + k], V::mul(w, vc));
            let acc_behind = A::load(t.behind.add(q));
            let bh = V::add(acc_behind, V::mul(tf, V::splat(t.background[k])));
            let d = V::sub(V::mul(v.color[k], t_before), V::mul(bh, inv));
            v_alpha = V::add(v_alpha, V::mul(vc, d));
            let updated = V::add(acc_behind, V::mul(w, v.color[k]));
            A::store_where(t.behind.add(q), active, updated, acc_behind);
        }
        if let Some(va) = t.v_alpha {
            let va = A::load(va.as_ptr().add(p0));
            v_alpha = V::add(v_alpha, V::mul(V::mul(va, tf), inv));
        }
        if let (Some(f), Some(vf)) = (feat, t.v_features) {
            for (k, &fk) in f.iter().enumerate() {
                let q = k * TILE_PIXELS + p0;
                let vk = A::load(vf.as_ptr().add(q));
                A::accumulate_at(t.feat_cols.add(k * 16 + col0), V::mul(w, vk));
                let fb = A::load(t.feat_behind.add(q));
                let fk = V::splat(fk);
                let d = V::sub(V::mul(fk, t_before), V::mul(fb, inv));
                v_alpha = V::add(v_alpha, V::mul(vk, d));
                A::store_where(t.feat_behind.add(q), active, V::add(fb, V::mul(w, fk)), fb);
            }
        }
        A::store_where(t.trans.add(p0), active, t_before, t_old);
        let uncapped = V::lt_where(active, V::mul(v.opacity, e), cap);
        let v_alpha = V::select(uncapped, v_alpha, zero);
        let v_power = V::mul(v_alpha, alpha);
        let vp_half = V::mul(v_power, half);
        // The scalar code subtracts the first five; x - y is x + (-y) to the bit.
        let grads = [
            V::neg(V::mul(v_power, V::add(V::mul(v.a, dx), rows.b_dy))),
            V::neg(V::mul(v_power, V::add(V::mul(v.b, dx), rows.c_dy))),
            V::neg(V::mul(V::mul(vp_half, dx), dx)),
            V::neg(V::mul(V::mul(v_power, dx), dy_v)),
            V::neg(V::mul(V::mul(vp_half, dy_v), dy_v)),
            V::mul(v_alpha, e),
        ];
        for (k, d) in grads.into_iter().enumerate() {
            sums[k] = A::accumulate(sums[k], d);
        }
    }
}

// The scalar bit instructions too (`simd::Isa::supported` checks them): without them the
// saturated-lane count was a dozen instructions instead of one popcnt.
#[target_feature(enable = "avx2,fma,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn forward_avx2(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    sc: &mut TileScratch<f32>,
) {
    unsafe { forward::<Avx2>(r, list, splats, features, sc) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,fma,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn forward_avx512(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    sc: &mut TileScratch<f32>,
) {
    unsafe { forward::<Avx512>(r, list, splats, features, sc) }
}

#[target_feature(enable = "avx2,fma,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn backward_avx2(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    g: &TileGradIn<f32>,
    sc: &mut TileScratch<f32>,
    out: &mut [f32],
) {
    unsafe { backward::<Avx2>(r, list, splats, features, g, sc, out) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,fma,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn backward_avx512(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    g: &TileGradIn<f32>,
    sc: &mut TileScratch<f32>,
    out: &mut [f32],
) {
    unsafe { backward::<Avx512>(r, list, splats, features, g, sc, out) }
}

/// composite::forward_tile for f32 on `isa`.
pub fn forward_tile(
    isa: Isa,
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    sc: &mut TileScratch<f32>,
) {
    assert!(isa.supported(), "this CPU cannot run the {} kernels", isa.name());
    match isa {
        // SAFETY: the CPU has the features (asserted above).
        Isa::Avx512 => unsafe { forward_avx512(r, list, splats, features, sc) },
        Isa::Avx2 => unsafe { forward_avx2(r, list, splats, features, sc) },
        Isa::Scalar => super::composite::forward_tile_scalar(r, list, splats, features, sc),
    }
}

/// No infinity or NaN in `v` (a fold, not `all`, so that it vectorises).
fn all_finite(v: &[f32]) -> bool {
    v.iter().fold(true, |ok, x| ok & x.is_finite())
}

/// composite::backward_tile for f32 on `isa`.
pub fn backward_tile(
    isa: Isa,
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<f32>],
    features: Option<(&[f32], usize)>,
    g: &TileGradIn<f32>,
    sc: &mut TileScratch<f32>,
    out: &mut [f32],
) {
    assert!(isa.supported(), "this CPU cannot run the {} kernels", isa.name());
    // The kernels leave inactive lanes unmasked, which is exact only for finite upstream
    // gradients; a tile with an infinity or NaN in them takes the scalar code.
    let ch = features.map_or(0, |(_, c)| c);
    let finite =
        all_finite(g.v_color) && g.v_features.is_none_or(|f| all_finite(&f[..(ch * TILE_PIXELS).min(f.len())]));
    let isa = if finite { isa } else { Isa::Scalar };
    match isa {
        // SAFETY: the CPU has the features (asserted above).
        Isa::Avx512 => unsafe { backward_avx512(r, list, splats, features, g, sc, out) },
        Isa::Avx2 => unsafe { backward_avx2(r, list, splats, features, g, sc, out) },
        Isa::Scalar => super::composite::backward_tile_scalar(r, list, splats, features, g, sc, out),
    }
}

#[cfg(test)]
mod tests {
    use super::super::project::{Cam, project};
    use super::super::scene::{SceneSpec, camera, random_gaussians};
    use super::*;

    const CH: usize = 3;

    type Scene = (Vec<Splat2d<f32>>, Vec<f32>, Vec<(TileRect, Vec<u32>)>);

    /// Projected random splats over a 45x38 image (3x3 tiles, the last row and column
    /// clipped), per-splat features, and per tile its front-to-back list. Sizes from a few
    /// pixels (boxes narrower than 8 lanes) to several tiles; opacities up to sigmoid(5), so
    /// pixels saturate and alpha reaches its cap.
    fn scene(count: usize, seed: u64, overdraw: f64) -> Scene {
        let cam = camera(45, 38, 40.0);
        let mut spec = SceneSpec::covering(&cam, count, overdraw, 1);
        spec.opacity_logit = (-1.0, 5.0);
        spec.anisotropy = 3.0;
        let g = random_gaussians(&cam, &spec, seed).map(|v| v as f32);
        let c = Cam::<f32>::new(&cam);
        let splats: Vec<Splat2d<f32>> = (0..g.len()).filter_map(|i| project(&g.view(), i, &c, 1)).collect();
        let features = (0..splats.len() * CH).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect();
        let mut order: Vec<u32> = (0..splats.len() as u32).collect();
        order.sort_by(|&a, &b| splats[a as usize].depth.total_cmp(&splats[b as usize].depth));
        let mut tiles = Vec::new();
        for ty in 0..3 {
            for tx in 0..3 {
                let (x0, y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
                let r = TileRect { x0, y0, w: TILE_SIZE.min(45 - x0), h: TILE_SIZE.min(38 - y0) };
                let list = order.iter().copied().filter(|&i| local_box(&splats[i as usize], r).is_some()).collect();
                tiles.push((r, list));
            }
        }
        (splats, features, tiles)
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Whether a local box takes the two-rows paths on every width (at most 4 columns) with an
    /// odd row count (one included), so that its last row pairs with a closed row.
    fn narrow_odd((x0, x1, y0, y1): (u32, u32, u32, u32)) -> bool {
        x1 - x0 < 4 && (y1 - y0) % 2 == 0
    }

    /// (tile, splat) pairs whose box is `narrow_odd` with 3 rows or more, and those of them in
    /// the tile's last 4 columns.
    fn narrow_pairs(splats: &[Splat2d<f32>], tiles: &[(TileRect, Vec<u32>)]) -> (usize, usize) {
        let boxes = tiles.iter().flat_map(|(r, list)| list.iter().filter_map(|&i| local_box(&splats[i as usize], *r)));
        let narrow: Vec<_> = boxes.filter(|&b| narrow_odd(b) && b.3 > b.2).collect();
        (narrow.len(), narrow.iter().filter(|b| b.0 > 12).count())
    }

    /// List entries of tile `r` whose box is `narrow_odd` and ends at the tile's last row, with
    /// a pixel of that row still open when the entry is reached (its slot below the pixel's
    /// `last`): the pairs that walk rows 14 and 15 with row 14 closed, on every width.
    fn walked_last_row_pairs(splats: &[Splat2d<f32>], r: TileRect, list: &[u32], last: &[u32]) -> usize {
        let walked = |slot: usize, b: (u32, u32, u32, u32)| {
            let (x0, x1, _, y1) = b;
            narrow_odd(b)
                && y1 == TS as u32 - 1
                && (x0..=x1).any(|x| (slot as u32) < last[y1 as usize * TS + x as usize])
        };
        let boxes = list.iter().map(|&i| local_box(&splats[i as usize], r));
        boxes.enumerate().filter(|&(slot, b)| b.is_some_and(|b| walked(slot, b))).count()
    }

    fn simd_isas() -> Vec<Isa> {
        let isas = [Isa::Avx2, Isa::Avx512];
        for isa in isas.iter().filter(|i| !i.supported()) {
            eprintln!("this CPU cannot run the {} kernels; not tested here", isa.name());
        }
        isas.into_iter().filter(|i| i.supported()).collect()
    }

    /// Final state of a forward as words: trans, last, colour, depth, features, done.
    fn forward_state(sc: &TileScratch<f32>) -> Vec<u32> {
        let mut all = bits(&sc.trans);
        all.extend(sc.last.iter());
        all.extend(bits(&sc.color));
        all.extend(bits(&sc.depth));
        all.extend(bits(&sc.features));
        all.extend(sc.done.iter().map(|&d| d as u32));
        all
    }

    #[test]
    fn forward_kernels_give_the_bits_of_the_scalar_code() {
        let (mut saturated, mut blended, mut narrow, mut last_row) = (0, 0, (0, 0), 0);
        for (seed, overdraw) in [(3, 30.0), (4, 4.0), (5, 80.0)] {
            let (splats, features, tiles) = scene(400, seed, overdraw);
            let n = narrow_pairs(&splats, &tiles);
            narrow = (narrow.0 + n.0, narrow.1 + n.1);
            for with_features in [false, true] {
                let feat = with_features.then_some((&features[..], CH));
                let ch = if with_features { CH } else { 0 };
                let (mut want, mut got) = (TileScratch::<f32>::new(ch), TileScratch::<f32>::new(ch));
                for (r, list) in &tiles {
                    super::super::composite::forward_tile_scalar(*r, list, &splats, feat, &mut want);
                    for isa in simd_isas() {
                        forward_tile(isa, *r, list, &splats, feat, &mut got);
                        let what = format!("{} tile at {},{} seed {seed}", isa.name(), r.x0, r.y0);
                        assert!(forward_state(&got) == forward_state(&want), "{what}");
                    }
                    saturated += (0..TILE_PIXELS).filter(|&p| want.done[p / 16] >> (p % 16) & 1 != 0).count();
                    last_row += walked_last_row_pairs(&splats, *r, list, &want.last);
                    blended += want.last.iter().filter(|&&l| l > 0).count();
                }
            }
        }
        assert!(saturated > 500 && blended > 3000, "scenes too thin: {saturated} done, {blended} blended");
        assert!(narrow.0 > 100 && narrow.1 > 5, "too few narrow boxes: {narrow:?}");
        assert!(last_row > 5, "too few walked pairs of rows 14 and 15: {last_row}");
    }

    #[test]
    fn backward_kernels_give_the_bits_of_the_scalar_code() {
        let (mut capped, mut narrow, mut last_row) = (0, (0, 0), 0);
        for (seed, overdraw) in [(6, 30.0), (7, 4.0), (8, 80.0)] {
            let (splats, features, tiles) = scene(400, seed, overdraw);
            let n = narrow_pairs(&splats, &tiles);
            narrow = (narrow.0 + n.0, narrow.1 + n.1);
            let mut sc = TileScratch::<f32>::new(CH);
            for (r, list) in &tiles {
                super::super::composite::forward_tile_scalar(*r, list, &splats, Some((&features, CH)), &mut sc);
                let (final_trans, last) = (sc.trans.to_vec(), sc.last.to_vec());
                last_row += walked_last_row_pairs(&splats, *r, list, &last);
                // Mixed signs and magnitudes, so a changed summation order would show.
                let pattern = |n: usize, k: usize| {
                    (0..n).map(|i| ((i * k % 13) as f32 - 6.0) * 10f32.powi((i % 5) as i32 - 3)).collect::<Vec<f32>>()
                };
                let (v_color, v_alpha, v_feat) =
                    (pattern(TILE_PIXELS * 3, 7), pattern(TILE_PIXELS, 5), pattern(TILE_PIXELS * CH, 3));
                for (with_alpha, with_features) in [(false, false), (true, false), (false, true), (true, true)] {
                    let g = TileGradIn {
                        final_trans: &final_trans,
                        last: &last,
                        v_color: &v_color,
                        v_alpha: with_alpha.then_some(&v_alpha[..]),
                        v_features: with_features.then_some(&v_feat[..]),
                        background: [0.2, 0.5, 0.9],
                    };
                    let n = list.len() * (PAIR_GRAD_FIXED + CH);
                    let mut want = vec![f32::NAN; n];
                    let mut scalar_sc = TileScratch::<f32>::new(CH);
                    let f = Some((&features[..], CH));
                    super::super::composite::backward_tile_scalar(*r, list, &splats, f, &g, &mut scalar_sc, &mut want);
                    for isa in simd_isas() {
                        let mut got = vec![f32::NAN; n];
                        let mut simd_sc = TileScratch::<f32>::new(CH);
                        backward_tile(isa, *r, list, &splats, f, &g, &mut simd_sc, &mut got);
                        let what = format!(
                            "{} tile at {},{} seed {seed} {with_alpha} {with_features}",
                            isa.name(),
                            r.x0,
                            r.y0
                        );
                        assert_eq!(bits(&got), bits(&want), "{what}");
                        assert_eq!(bits(&simd_sc.trans), bits(&scalar_sc.trans), "{what}");
                        assert_eq!(bits(&simd_sc.color), bits(&scalar_sc.color), "{what}");
                    }
                    assert!(want.iter().all(|v| v.is_finite()), "every record written");
                }
                capped += list.iter().filter(|&&i| splats[i as usize].opacity > ALPHA_CAP as f32).count();
            }
        }
        assert!(capped > 20, "too few splats reach the alpha cap: {capped}");
        assert!(narrow.0 > 100 && narrow.1 > 5, "too few narrow boxes: {narrow:?}");
        assert!(last_row > 5, "too few walked pairs of rows 14 and 15: {last_row}");
    }

    /// The kernels leave inactive lanes unmasked; an infinity or NaN among the upstream
    /// gradients would leak from there into other splats' records, so such tiles must come
    /// out as the scalar code's.
    #[test]
    fn backward_kernels_give_the_scalar_bits_for_non_finite_upstream_gradients() {
        let (splats, features, tiles) = scene(400, 9, 30.0);
        let f = Some((&features[..], CH));
        let mut checked = 0;
        for (r, list) in &tiles {
            let mut sc = TileScratch::<f32>::new(CH);
            super::super::composite::forward_tile_scalar(*r, list, &splats, f, &mut sc);
            let (final_trans, last) = (sc.trans.to_vec(), sc.last.to_vec());
            for (bad_pixel, bad) in [(37, f32::NAN), (120, f32::INFINITY), (200, f32::NEG_INFINITY)] {
                for which in 0..3 {
                    let mut v_color: Vec<f32> = (0..TILE_PIXELS * 3).map(|i| (i % 11) as f32 * 0.1 - 0.5).collect();
                    let mut v_alpha: Vec<f32> = (0..TILE_PIXELS).map(|i| (i % 7) as f32 * 0.2 - 0.6).collect();
                    let mut v_feat: Vec<f32> = (0..TILE_PIXELS * CH).map(|i| (i % 5) as f32 * 0.3 - 0.6).collect();
                    match which {
                        0 => v_color[TILE_PIXELS + bad_pixel] = bad,
                        1 => v_alpha[bad_pixel] = bad,
                        _ => v_feat[2 * TILE_PIXELS + bad_pixel] = bad,
                    }
                    let g = TileGradIn {
                        final_trans: &final_trans,
                        last: &last,
                        v_color: &v_color,
                        v_alpha: Some(&v_alpha[..]),
                        v_features: Some(&v_feat[..]),
                        background: [0.2, 0.5, 0.9],
                    };
                    let n = list.len() * (PAIR_GRAD_FIXED + CH);
                    let mut want = vec![0.0; n];
                    let mut scalar_sc = TileScratch::<f32>::new(CH);
                    super::super::composite::backward_tile_scalar(*r, list, &splats, f, &g, &mut scalar_sc, &mut want);
                    for isa in simd_isas() {
                        let mut got = vec![0.0; n];
                        backward_tile(isa, *r, list, &splats, f, &g, &mut TileScratch::<f32>::new(CH), &mut got);
                        assert_eq!(
                            bits(&got),
                            bits(&want),
                            "{} tile at {},{}, case {which} {bad}",
                            isa.name(),
                            r.x0,
                            r.y0
                        );
                    }
                    checked += want.iter().filter(|v| v.is_finite()).count();
                }
            }
        }
        assert!(checked > 1000, "too few finite record terms left to compare: {checked}");
    }
}
