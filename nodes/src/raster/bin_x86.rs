//! [`tile_rect`](super::bin::tile_rect) of four splats at a time in AVX2: the radius box in f64
//! lanes, the pixel box in i32 lanes, with the scalar rule's bits for every input. Built for the
//! baseline CPU, the scalar rule is a chain of about 120 instructions per splat (integer round
//! trips for floor and ceiling, saturating casts), and it ran on every visible splat of every
//! view.

use std::arch::x86_64::*;
use std::mem::MaybeUninit;

use super::bin::tile_rects_scalar;
use super::consts::TILE_SIZE;
use super::project::Splat2d;
use super::simd::Isa;

/// `out[k] = tile_rect(&splats[k], tiles_x, tiles_y)` for every k.
pub(super) fn tile_rects(
    isa: Isa,
    splats: &[Splat2d<f32>],
    tiles_x: u32,
    tiles_y: u32,
    out: &mut [MaybeUninit<[u32; 4]>],
) {
    match isa {
        Isa::Avx2 | Isa::Avx512 => {
            assert_eq!(splats.len(), out.len(), "one rectangle per splat");
            // SAFETY: these ISAs are only chosen on CPUs that have AVX2 (simd::Isa::supported).
            unsafe { tile_rects_avx2(splats, tiles_x, tiles_y, out) }
        }
        Isa::Scalar => tile_rects_scalar(splats, tiles_x, tiles_y, out),
    }
}

#[target_feature(enable = "avx2")]
fn tile_rects_avx2(splats: &[Splat2d<f32>], tiles_x: u32, tiles_y: u32, out: &mut [MaybeUninit<[u32; 4]>]) {
    let mut quads = out.chunks_exact_mut(4);
    for (s, dst) in splats.chunks_exact(4).zip(&mut quads) {
        // SAFETY: AVX2 is enabled here; `dst` has room for four rectangles.
        unsafe { rects4([&s[0], &s[1], &s[2], &s[3]], tiles_x, tiles_y, dst.as_mut_ptr().cast()) };
    }
    let rest = splats.len() / 4 * 4;
    tile_rects_scalar(&splats[rest..], tiles_x, tiles_y, quads.into_remainder());
}

/// The four splats' rectangles, stored as `[x0, x1, y0, y1]` each at `out` (64 bytes).
#[inline(always)]
unsafe fn rects4(s: [&Splat2d<f32>; 4], tiles_x: u32, tiles_y: u32, out: *mut __m128i) {
    unsafe {
        // Lane k holds splat k (set_* take the highest lane first). No closures here: LLVM may
        // leave one out of line, built without AVX2.
        let radius =
            radius_f64(_mm_set_epi32(s[3].radius as i32, s[2].radius as i32, s[1].radius as i32, s[0].radius as i32));
        let mean_x = _mm256_set_pd(s[3].mean[0] as f64, s[2].mean[0] as f64, s[1].mean[0] as f64, s[0].mean[0] as f64);
        let mean_y = _mm256_set_pd(s[3].mean[1] as f64, s[2].mean[1] as f64, s[1].mean[1] as f64, s[0].mean[1] as f64);
        let (rx0, rx1) = radius_span(mean_x, radius, tiles_x);
        let (ry0, ry1) = radius_span(mean_y, radius, tiles_y);
        let mut b = [_mm_setzero_si128(); 4];
        for (j, b) in b.iter_mut().enumerate() {
            *b = _mm_set_epi32(s[3].pixel_box[j], s[2].pixel_box[j], s[1].pixel_box[j], s[0].pixel_box[j]);
        }
        let (px0, px1) = pixel_span(b[0], b[1], tiles_x);
        let (py0, py1) = pixel_span(b[2], b[3], tiles_y);
        let x0 = _mm_max_epi32(rx0, px0);
        let x1 = _mm_max_epi32(_mm_min_epi32(rx1, px1), x0);
        let y0 = _mm_max_epi32(ry0, py0);
        let y1 = _mm_max_epi32(_mm_min_epi32(ry1, py1), y0);
        // An empty pixel box gives the empty rectangle [0; 4].
        let empty = _mm_or_si128(_mm_cmpgt_epi32(b[0], b[1]), _mm_cmpgt_epi32(b[2], b[3]));
        let (x0, x1) = (_mm_andnot_si128(empty, x0), _mm_andnot_si128(empty, x1));
        let (y0, y1) = (_mm_andnot_si128(empty, y0), _mm_andnot_si128(empty, y1));
        // Transposed: lanes are splats, each splat's rectangle is four consecutive u32.
        let (xs_lo, ys_lo) = (_mm_unpacklo_epi32(x0, x1), _mm_unpacklo_epi32(y0, y1));
        let (xs_hi, ys_hi) = (_mm_unpackhi_epi32(x0, x1), _mm_unpackhi_epi32(y0, y1));
        _mm_storeu_si128(out, _mm_unpacklo_epi64(xs_lo, ys_lo));
        _mm_storeu_si128(out.add(1), _mm_unpackhi_epi64(xs_lo, ys_lo));
        _mm_storeu_si128(out.add(2), _mm_unpacklo_epi64(xs_hi, ys_hi));
        _mm_storeu_si128(out.add(3), _mm_unpackhi_epi64(xs_hi, ys_hi));
    }
}

/// The u32 in each i32 lane as f64, exactly (the signed conversion of x - 2^31, plus 2^31).
#[inline(always)]
unsafe fn radius_f64(bits: __m128i) -> __m256d {
    unsafe {
        let flipped = _mm_xor_si128(bits, _mm_set1_epi32(i32::MIN));
        _mm256_add_pd(_mm256_cvtepi32_pd(flipped), _mm256_set1_pd(2_147_483_648.0))
    }
}

/// `radius_tile_rect` on one axis: floor((m - r) / 16) and ceil((m + r) / 16), clamped to
/// 0..=n. Operand order in max and min makes a NaN clamp to 0, as the scalar rule's does.
#[inline(always)]
unsafe fn radius_span(m: __m256d, r: __m256d, n: u32) -> (__m128i, __m128i) {
    unsafe {
        let per_tile = _mm256_set1_pd(1.0 / TILE_SIZE as f64);
        let lo = _mm256_round_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(
            _mm256_sub_pd(m, r),
            per_tile,
        ));
        let hi = _mm256_round_pd::<{ _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(
            _mm256_add_pd(m, r),
            per_tile,
        ));
        (clamp_to_tiles(lo, n), clamp_to_tiles(hi, n))
    }
}

/// An integer-valued f64 (or NaN, or an infinity) clamped to 0..=n, as i32.
#[inline(always)]
unsafe fn clamp_to_tiles(v: __m256d, n: u32) -> __m128i {
    unsafe {
        // maxpd returns its second operand when either is NaN.
        let v = _mm256_min_pd(_mm256_max_pd(v, _mm256_setzero_pd()), _mm256_set1_pd(n as f64));
        _mm256_cvttpd_epi32(v)
    }
}

/// `tile_span` on one axis: tiles lo >> 4 ..= hi >> 4, clamped to 0..=n.
#[inline(always)]
unsafe fn pixel_span(lo: __m128i, hi: __m128i, n: u32) -> (__m128i, __m128i) {
    const SHIFT: i32 = TILE_SIZE.trailing_zeros() as i32;
    unsafe {
        let (zero, n) = (_mm_setzero_si128(), _mm_set1_epi32(n as i32));
        let first = _mm_srai_epi32::<SHIFT>(lo);
        let end = _mm_add_epi32(_mm_srai_epi32::<SHIFT>(hi), _mm_set1_epi32(1));
        (_mm_min_epi32(_mm_max_epi32(first, zero), n), _mm_min_epi32(_mm_max_epi32(end, zero), n))
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;
    use crate::raster::bin::tile_rect;

    #[test]
    fn four_at_a_time_gives_the_scalar_rules_rectangles() {
        if !Isa::Avx2.supported() {
            eprintln!("no AVX2 on this CPU: the lane rectangles are not checked here");
            return;
        }
        let mut rng = Pcg64::seed_from_u64(9);
        let odd_f = [0.0, -0.0, 8.0, 15.999_999, 16.0, -16.0, 1e30, -1e30, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        let odd_r = [0, 1, 16, 255, 1 << 20, i32::MAX as u32, 1 << 31, u32::MAX - 1, u32::MAX];
        let odd_b = [i32::MIN, i32::MIN + 1, -17, -16, -1, 0, 15, 16, 199, 200, 4095, i32::MAX - 1, i32::MAX];
        let mut splats = Vec::new();
        for i in 0..60_003 {
            let (x0, y0) = (rng.random_range(-50..260), rng.random_range(-50..260));
            let mut s = Splat2d::<f32> {
                mean: [rng.random_range(-100.0..300.0), rng.random_range(-100.0..300.0)],
                radius: rng.random_range(0..120),
                pixel_box: [x0, x0 + rng.random_range(-3..90), y0, y0 + rng.random_range(-3..90)],
                ..Default::default()
            };
            if i % 3 == 0 {
                match rng.random_range(0..3) {
                    0 => s.mean[rng.random_range(0..2)] = odd_f[rng.random_range(0..odd_f.len())],
                    1 => s.radius = odd_r[rng.random_range(0..odd_r.len())],
                    _ => s.pixel_box[rng.random_range(0..4)] = odd_b[rng.random_range(0..odd_b.len())],
                }
            }
            splats.push(s);
        }
        for (tiles_x, tiles_y) in [(13, 13), (1, 7), (0, 0), (50, 3), (1 << 28, 1 << 28)] {
            for len in [splats.len(), 4, 3, 0] {
                let mut out = vec![MaybeUninit::uninit(); len];
                tile_rects(Isa::Avx2, &splats[..len], tiles_x, tiles_y, &mut out);
                for (s, got) in splats.iter().zip(&out) {
                    // SAFETY: tile_rects wrote every entry.
                    let got = unsafe { got.assume_init() };
                    let want = tile_rect(s, tiles_x, tiles_y);
                    assert_eq!(got, want, "tiles {tiles_x}x{tiles_y}, splat {s:?}");
                }
            }
        }
    }
}
