//! Row chords: on each tile row, the columns of a splat's box where its f32 falloff can keep a
//! pixel. The alpha >= 1/255 region is an ellipse, so a tilted or round splat leaves the box's
//! corners empty; the AVX2 forward skips a window whose lanes are all outside the chord, and
//! the rows above and below the chords. Only work is skipped: every pixel the falloff keeps
//! lies in its row's chord (the test below sweeps pixels as `project`'s box test does), so
//! images and gradients keep their bits.
//!
//! The chord of row dy solves d^T conic d <= quad_max for dx, in f64 from the stored f32
//! values: a dx^2 + 2 b dy dx + c dy^2 <= q gives dx = (-b dy +- sqrt(a q - det dy^2)) / a
//! with det = a c - b^2. `quad_max` already carries the f32 falloff's error (`pixel_box`),
//! including the f32 rounding of dx = mean - centre (2^-24 |dx| moves d^T conic d by at most
//! 2^-23 sqrt(cond) of itself, inside quad_max's 128 eps cond). The half-width is widened as
//! the box's is. dy is the kernels' own f32 value, so needs no margin.

use super::composite::TileRect;
use super::consts::TILE_SIZE;
use super::project::{HALF_WIDTH_WIDEN, HALF_WIDTH_WIDEN_PX, Splat2d};

/// Rows of chord bits: the SIMD version writes groups of 4 from y0 <= 15, so up to row 18.
pub(super) const CHORD_ROWS: usize = TILE_SIZE as usize + 4;

// The vector code stores 4 rows from any row of a 16-row tile and loads rows 0..16.
const _: () = assert!(TILE_SIZE == 16 && CHORD_ROWS >= TILE_SIZE as usize + 3);

/// A box's chords in one tile.
#[derive(Clone, Copy)]
pub(super) struct Chords {
    /// Per tile row, the chord's columns as bits (bit k: local column k); rows outside the
    /// box hold no meaning.
    pub spans: [u32; CHORD_ROWS],
    /// Bit ly set where row ly's chord has a column.
    pub rows: u32,
}

impl Chords {
    /// Box columns x0..=x1 on rows y0..=y1.
    #[inline(always)]
    pub fn whole_box((x0, x1, y0, y1): (u32, u32, u32, u32)) -> Self {
        let mut spans = [0; CHORD_ROWS];
        spans[y0 as usize..=y1 as usize].fill(span_bits(x0, x1));
        Chords { spans, rows: span_bits(y0, y1) }
    }

    /// The first and last rows with a column, or None.
    #[inline(always)]
    pub fn row_range(&self) -> Option<(u32, u32)> {
        (self.rows != 0).then(|| (self.rows.trailing_zeros(), 31 - self.rows.leading_zeros()))
    }
}

/// Per-splat constants of the chords of one tile, in f64 (see the module note).
struct ChordTerms {
    /// a times quad_max.
    qa: f64,
    det: f64,
    inv_a: f64,
    /// b / a: the chord's centre moves by this per unit of dy.
    slope: f64,
    /// mean x in local column units: mean_x - x0 - 0.5.
    centre0: f64,
}

impl ChordTerms {
    /// None when a is not positive (not a projected splat): then the whole box is kept.
    fn new(s: &Splat2d<f32>, r: TileRect) -> Option<Self> {
        let [a, b, c] = s.conic.map(f64::from);
        (a > 0.0).then(|| {
            let inv_a = 1.0 / a;
            ChordTerms {
                qa: f64::from(s.quad_max) * a,
                det: a * c - b * b,
                inv_a,
                slope: b * inv_a,
                centre0: f64::from(s.mean[0]) - f64::from(r.x0) - 0.5,
            }
        })
    }
}

const WIDEN: f64 = 1.0 + HALF_WIDTH_WIDEN;
const WIDEN_PX: f64 = HALF_WIDTH_WIDEN_PX;

/// Columns x0..=x1 as bits.
#[inline(always)]
pub(super) fn span_bits(x0: u32, x1: u32) -> u32 {
    (2u32 << x1) - (1u32 << x0)
}

/// The chord of local row ly inside box columns x0..=x1: the scalar reference of
/// `row_chords_avx2`, the same operations in the same order.
#[cfg(test)]
fn row_chord(s: &Splat2d<f32>, r: TileRect, ly: u32, (x0, x1): (u32, u32)) -> u32 {
    let Some(k) = ChordTerms::new(s, r) else {
        return span_bits(x0, x1);
    };
    let dy = f64::from(s.mean[1] - ((r.y0 + ly) as f32 + 0.5));
    let disc = (-k.det).mul_add(dy * dy, k.qa);
    if disc < 0.0 {
        return 0;
    }
    let half = (disc.sqrt() * k.inv_a).mul_add(WIDEN, WIDEN_PX);
    let centre = dy.mul_add(k.slope, k.centre0);
    // max/min keep the box where the centre or the half-width is NaN; the outer min/max keep
    // both ends in i32 range for the vector code's conversion.
    let lo = (centre - half).max(f64::from(x0)).ceil().min(f64::from(x1) + 1.0);
    let hi = (centre + half).min(f64::from(x1)).floor().max(-1.0);
    if lo > hi { 0 } else { span_bits(lo as u32, hi as u32) }
}

/// The chords (as `row_chord` computes each) of rows y0..=y1 of box `bx` (local), four rows per f64 register.
///
/// # Safety
/// The CPU must have AVX2 and FMA, and the caller must be compiled with them. `bx` is a local
/// box of one tile (y0 <= y1 < 16, x0 <= x1 < 16), as `local_box` gives.
#[inline(always)]
pub(super) unsafe fn row_chords_avx2(s: &Splat2d<f32>, r: TileRect, bx: (u32, u32, u32, u32)) -> Chords {
    use std::arch::x86_64::*;
    let (x0, x1, y0, y1) = bx;
    debug_assert!(x0 <= x1 && y0 <= y1 && x1 < TILE_SIZE && y1 < TILE_SIZE, "not a tile's box: {bx:?}");
    let Some(k) = ChordTerms::new(s, r) else {
        return Chords::whole_box(bx);
    };
    let mut out = Chords { spans: [0; CHORD_ROWS], rows: 0 };
    unsafe {
        let (qa, det, inv_a) = (_mm256_set1_pd(k.qa), _mm256_set1_pd(k.det), _mm256_set1_pd(k.inv_a));
        let (slope, centre0) = (_mm256_set1_pd(k.slope), _mm256_set1_pd(k.centre0));
        let (x0f, x1f) = (_mm256_set1_pd(f64::from(x0)), _mm256_set1_pd(f64::from(x1)));
        let (past_x1, minus_one) = (_mm256_set1_pd(f64::from(x1) + 1.0), _mm256_set1_pd(-1.0));
        let mean_y = _mm_set1_ps(s.mean[1]);
        let (one, two) = (_mm_set1_epi32(1), _mm_set1_epi32(2));
        let mut ly = y0;
        while ly <= y1 {
            // Row centres (r.y0 + ly + k) + 0.5 are exact in f32, so dy has the kernels' bits.
            let rows = _mm_add_epi32(_mm_set1_epi32((r.y0 + ly) as i32), _mm_setr_epi32(0, 1, 2, 3));
            let centre_y = _mm_add_ps(_mm_cvtepi32_ps(rows), _mm_set1_ps(0.5));
            let dy = _mm256_cvtps_pd(_mm_sub_ps(mean_y, centre_y));
            let disc = _mm256_fnmadd_pd(det, _mm256_mul_pd(dy, dy), qa);
            let empty = _mm256_cmp_pd::<_CMP_LT_OQ>(disc, _mm256_setzero_pd());
            let half = _mm256_fmadd_pd(
                _mm256_mul_pd(_mm256_sqrt_pd(disc), inv_a),
                _mm256_set1_pd(WIDEN),
                _mm256_set1_pd(WIDEN_PX),
            );
            let centre = _mm256_fmadd_pd(dy, slope, centre0);
            // maxpd/minpd return the second operand where either is NaN: the box's column.
            let lo = _mm256_ceil_pd(_mm256_max_pd(_mm256_sub_pd(centre, half), x0f));
            let hi = _mm256_floor_pd(_mm256_min_pd(_mm256_add_pd(centre, half), x1f));
            // In i32 range: a huge centre would convert to i32::MIN and pass the lo > hi test.
            let (lo, hi) = (_mm256_min_pd(lo, past_x1), _mm256_max_pd(hi, minus_one));
            let hi = _mm256_blendv_pd(hi, minus_one, empty);
            let (lo, hi) = (_mm256_cvtpd_epi32(lo), _mm256_cvtpd_epi32(hi));
            // A shift count of 32 or more (hi = -1) gives 0; lo > hi is masked either way.
            let bits = _mm_sub_epi32(_mm_sllv_epi32(two, hi), _mm_sllv_epi32(one, lo));
            let bits = _mm_andnot_si128(_mm_cmpgt_epi32(lo, hi), bits);
            // Safety: ly <= y1 <= 15, so rows ly..ly + 4 are inside CHORD_ROWS.
            _mm_storeu_si128(out.spans.as_mut_ptr().add(ly as usize).cast(), bits);
            ly += 4;
        }
        // Rows 0..16 at once; rows outside the box are masked off.
        let p = out.spans.as_ptr().cast::<__m256i>();
        let zero = _mm256_setzero_si256();
        // No closure: it would be compiled without the target features.
        let (top, bottom) = (_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1)));
        let top = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(top, zero))) as u32;
        let bottom = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(bottom, zero))) as u32;
        out.rows = !(top | bottom << 8) & span_bits(y0, y1);
    }
    out
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::super::composite::{eval_alpha, local_box};
    use super::super::consts::ALPHA_MIN;
    use super::super::project::{Cam, project};
    use super::super::scene::{SceneSpec, camera, random_gaussians};
    use super::*;

    #[target_feature(enable = "avx2,fma")]
    unsafe fn chords_avx2(s: &Splat2d<f32>, r: TileRect, bx: (u32, u32, u32, u32)) -> Chords {
        unsafe { row_chords_avx2(s, r, bx) }
    }

    /// The vector chords where this CPU can compute them.
    fn vector_chords(s: &Splat2d<f32>, r: TileRect, bx: (u32, u32, u32, u32)) -> Option<Chords> {
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        // Safety: the features were just detected.
        avx2.then(|| unsafe { chords_avx2(s, r, bx) })
    }

    /// Splats no projection makes, each over the whole 64x64 image: no bound, a non-positive or
    /// NaN conic entry, det <= 0, a NaN mean, and centres far outside i32 pixels.
    fn odd_splats() -> Vec<Splat2d<f32>> {
        let base = Splat2d {
            mean: [30.3, 31.7],
            conic: [0.02, 0.015, 0.03],
            opacity: 0.9,
            pixel_box: [0, 63, 0, 63],
            quad_max: 2.0 * (0.9f32 * 255.0).ln() * 1.01,
            ..Default::default()
        };
        let with = |f: &dyn Fn(&mut Splat2d<f32>)| {
            let mut s = base;
            f(&mut s);
            s
        };
        vec![
            base,
            with(&|s| s.quad_max = f32::INFINITY),
            with(&|s| s.conic[0] = 0.0),
            with(&|s| s.conic[0] = -0.02),
            with(&|s| s.conic[1] = f32::NAN),
            with(&|s| s.conic[1] = 0.05),
            with(&|s| s.mean[0] = f32::NAN),
            with(&|s| s.mean[0] = 3e9),
            with(&|s| s.mean[0] = -3e9),
            with(&|s| (s.conic, s.mean[0]) = ([1e-12, 0.0, 0.03], 3e9)),
        ]
    }

    /// Projected splats over a 64x64 image: random scenes of round blobs to needles (as the
    /// kernels' tests make them), then hand-made needles whose condition passes 1e4 and
    /// opacities just above 1/255.
    fn splats(seed: u64) -> Vec<Splat2d<f32>> {
        let cam = camera(64, 64, 60.0);
        let mut spec = SceneSpec::covering(&cam, 3000, 30.0, 1);
        spec.opacity_logit = (-5.6, 5.0);
        spec.anisotropy = 8.0;
        let g = random_gaussians(&cam, &spec, seed).map(|v| v as f32);
        let c = Cam::<f32>::new(&cam);
        let mut out: Vec<Splat2d<f32>> = (0..g.len()).filter_map(|i| project(&g.view(), i, &c, 1)).collect();
        let mut rng = Pcg64::seed_from_u64(seed);
        for _ in 0..600 {
            let major: f64 = rng.random_range(1.0..60.0);
            let minor = major * rng.random_range(0.0..1.0f64).powi(3);
            let theta = rng.random_range(0.0..std::f64::consts::PI);
            let (cs, sn) = (theta.cos(), theta.sin());
            let (l1, l2) = (major * major, minor * minor);
            let a = (l1 * cs * cs + l2 * sn * sn) as f32 + 0.3;
            let b = ((l1 - l2) * cs * sn) as f32;
            let c = (l1 * sn * sn + l2 * cs * cs) as f32 + 0.3;
            let det = a * c - b * b;
            let opacity = if rng.random_bool(0.3) {
                (ALPHA_MIN * (1.0 + rng.random_range(0.0..0.05f64))) as f32
            } else {
                rng.random_range(ALPHA_MIN as f32..1.0)
            };
            let mean = [rng.random_range(-5.0..69.0f32), rng.random_range(-5.0..69.0f32)];
            let mut s = Splat2d { mean, conic: [c / det, -b / det, a / det], opacity, ..Default::default() };
            (s.pixel_box, s.quad_max) = super::super::project::pixel_box(mean, [a, c], c / det, opacity, 64, 64);
            out.push(s);
        }
        out
    }

    #[test]
    fn every_pixel_the_falloff_keeps_lies_in_its_rows_chord_and_the_avx2_chords_match() {
        let (mut box_pixels, mut chord_pixels, mut kept, mut empty_rows) = (0u64, 0u64, 0u64, 0u64);
        let mut compared = 0u64;
        let all = splats(1).into_iter().chain(splats(2)).chain(odd_splats());
        for s in all {
            // The last column and row of tiles clipped, as at an image's edge.
            for (tx, ty) in (0..4).flat_map(|ty| (0..4).map(move |tx| (tx, ty))) {
                let clip = |t: u32| if t == 3 { TILE_SIZE - 5 } else { TILE_SIZE };
                let r = TileRect { x0: tx * TILE_SIZE, y0: ty * TILE_SIZE, w: clip(tx), h: clip(ty) };
                let Some((x0, x1, y0, y1)) = local_box(&s, r) else {
                    continue;
                };
                let vector = vector_chords(&s, r, (x0, x1, y0, y1));
                if let Some(v) = vector {
                    assert_eq!(v.rows & !span_bits(y0, y1), 0, "{r:?}: {s:?}");
                }
                for ly in y0..=y1 {
                    let chord = row_chord(&s, r, ly, (x0, x1));
                    if let Some(v) = vector {
                        assert_eq!(v.spans[ly as usize], chord, "row {ly} of {r:?}: {s:?}");
                        assert_eq!(v.rows >> ly & 1, u32::from(chord != 0), "row {ly} of {r:?}: {s:?}");
                        compared += 1;
                    }
                    assert_eq!(chord & !span_bits(x0, x1), 0, "chord outside the box: {s:?}");
                    box_pixels += u64::from(x1 - x0 + 1);
                    chord_pixels += u64::from(chord.count_ones());
                    empty_rows += u64::from(chord == 0);
                    for lx in x0..=x1 {
                        let centre = |p: u32| p as f32 + 0.5;
                        if eval_alpha(&s, centre(r.x0 + lx), centre(r.y0 + ly)).is_some() {
                            kept += 1;
                            assert!(chord >> lx & 1 == 1, "column {lx} of row {ly} of {r:?} kept: {s:?}");
                        }
                    }
                }
            }
        }
        if compared == 0 {
            eprintln!("this CPU has no AVX2 and FMA: the vector chords were not compared");
        }
        // The point: fewer pixels than the box, and still every kept one.
        assert!(kept > 100_000 && empty_rows > 1000, "easy cases: {kept} kept, {empty_rows} empty rows");
        assert!((chord_pixels as f64) < 0.85 * box_pixels as f64, "chords {chord_pixels} of {box_pixels} box pixels");
    }
}
