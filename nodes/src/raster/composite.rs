//! Front-to-back alpha compositing of one tile, and its exact back-to-front backward.
//! The pixel state of a tile lives in small reused buffers; Gaussians are the outer
//! loop so each one's constants stay in registers while its pixel box is swept.

#![allow(clippy::needless_range_loop)]

use super::consts::{ALPHA_CAP, ALPHA_MIN, POWER_MIN, TILE_SIZE, TRANSMITTANCE_MIN};
use super::project::Splat2d;
use super::simd::Isa;
use super::{Real, lit};

pub const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;
/// Per pair of (tile, Gaussian): d mean2d (2), d conic (3), d opacity, d colour (3), then features.
pub const PAIR_GRAD_FIXED: usize = 9;

/// Pixel rectangle of a tile: x0, y0 and its clipped size.
#[derive(Clone, Copy, Debug)]
pub struct TileRect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

/// Alpha of splat `s` at pixel centre (px + 0.5, py + 0.5), or None when skipped
/// (power > 0, or alpha < ALPHA_MIN). Returns (alpha, exp(power), dx, dy).
/// The per-pixel form of [`row_alphas`], bit-identical to it.
#[inline(always)]
pub fn eval_alpha<T: Real>(s: &Splat2d<T>, px: T, py: T) -> Option<(T, T, T, T)> {
    let dx = s.mean[0] - px;
    let dy = s.mean[1] - py;
    let (alpha, e) = falloff(s, dx, dy);
    (alpha > T::zero()).then_some((alpha, e, dx, dy))
}

/// (alpha, exp(power)) with alpha = 0 where the pixel is skipped; alpha = min(opacity exp(power),
/// ALPHA_CAP). Branch-free so rows vectorise.
#[inline(always)]
fn falloff<T: Real>(s: &Splat2d<T>, dx: T, dy: T) -> (T, T) {
    let [a, b, c] = s.conic;
    let half: T = lit(0.5);
    let power = -(half * (a * dx).mul_add(dx, c * dy * dy)) - b * dx * dy;
    let e = power.max(lit(POWER_MIN)).exp_fast();
    let alpha = (s.opacity * e).min(lit(ALPHA_CAP));
    let keep = power <= T::zero() && alpha >= lit(ALPHA_MIN);
    (if keep { alpha } else { T::zero() }, e)
}

/// Falloff of `s` at the pixel centres x0 + k (k < N) of row y: alpha (0 where skipped)
/// and exp(power). A fixed lane count lets the loop vectorise.
#[inline(always)]
fn row_lanes<T: Real, const N: usize>(s: &Splat2d<T>, x0: u32, y: u32, alpha: &mut [T], exp: &mut [T]) {
    let dy = s.mean[1] - lit::<T>(y as f64 + 0.5);
    let (alpha, exp) = (&mut alpha[..N], &mut exp[..N]);
    for k in 0..N {
        let dx = s.mean[0] - lit::<T>((x0 + k as u32) as f64 + 0.5);
        let (al, e) = falloff(s, dx, dy);
        alpha[k] = al;
        exp[k] = e;
    }
}

/// Falloff of `s` along tile row y for local columns lx0..=lx1 of the tile starting at
/// pixel x `tile_x0`; results land at `alpha[lx]`, `exp[lx]` (other entries are stale).
/// Narrow boxes evaluate 8 lanes instead of 16.
#[inline(always)]
pub fn row_alphas<T: Real>(
    s: &Splat2d<T>,
    tile_x0: u32,
    y: u32,
    (lx0, lx1): (u32, u32),
    alpha: &mut [T; 16],
    exp: &mut [T; 16],
) {
    if lx1 - lx0 < 8 {
        let start = lx0.min(8);
        let at = start as usize;
        row_lanes::<T, 8>(s, tile_x0 + start, y, &mut alpha[at..], &mut exp[at..]);
    } else {
        row_lanes::<T, 16>(s, tile_x0, y, alpha, exp);
    }
}

/// Pixel box of `s` inside the tile, in tile-local coordinates (inclusive), or None.
#[inline(always)]
pub(super) fn local_box<T>(s: &Splat2d<T>, r: TileRect) -> Option<(u32, u32, u32, u32)> {
    let [bx0, bx1, by0, by1] = s.pixel_box;
    let x0 = bx0.max(r.x0 as i32);
    let x1 = bx1.min((r.x0 + r.w) as i32 - 1);
    let y0 = by0.max(r.y0 as i32);
    let y1 = by1.min((r.y0 + r.h) as i32 - 1);
    if x0 > x1 || y0 > y1 {
        return None;
    }
    Some((x0 as u32 - r.x0, x1 as u32 - r.x0, y0 as u32 - r.y0, y1 as u32 - r.y0))
}

/// A fixed-length buffer whose first element sits on a 64-byte boundary, so every tile row of
/// 16 f32 is one cache line: vector loads and stores of a row never split across two lines.
pub struct Aligned<U> {
    buf: Vec<U>,
    start: usize,
    len: usize,
}

impl<U: Copy> Aligned<U> {
    pub fn new(len: usize, value: U) -> Self {
        let size = size_of::<U>().max(1);
        let buf = vec![value; len + 64 / size];
        let misalign = buf.as_ptr() as usize % 64;
        let start = if misalign == 0 { 0 } else { (64 - misalign) / size };
        Aligned { buf, start, len }
    }
}

impl<U> std::ops::Deref for Aligned<U> {
    type Target = [U];
    fn deref(&self) -> &[U] {
        &self.buf[self.start..self.start + self.len]
    }
}

impl<U> std::ops::DerefMut for Aligned<U> {
    fn deref_mut(&mut self) -> &mut [U] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

/// Reused per-thread buffers for one tile. Per-pixel state is tile-local (p = y * TILE_SIZE + x)
/// and per channel (colour c * TILE_PIXELS + p, features k * TILE_PIXELS + p), so a tile row
/// of one channel is 16 consecutive values: one AVX-512 vector, two AVX2 ones.
pub struct TileScratch<T> {
    pub trans: Aligned<T>,
    /// Per tile row, bit x set when pixel x is finished (saturated, or outside the image).
    pub done: [u16; TILE_SIZE as usize],
    pub last: Aligned<u32>,
    pub color: Aligned<T>,
    pub depth: Aligned<T>,
    pub features: Aligned<T>,
    /// Backward: per feature channel, the 16 column sums of the current record.
    pub feat_cols: Aligned<T>,
    row_alpha: [T; 16],
    row_exp: [T; 16],
}

impl<T: Real> TileScratch<T> {
    pub fn new(channels: usize) -> Self {
        TileScratch {
            trans: Aligned::new(TILE_PIXELS, T::one()),
            done: [0; TILE_SIZE as usize],
            last: Aligned::new(TILE_PIXELS, 0),
            color: Aligned::new(TILE_PIXELS * 3, T::zero()),
            depth: Aligned::new(TILE_PIXELS, T::zero()),
            features: Aligned::new(TILE_PIXELS * channels, T::zero()),
            feat_cols: Aligned::new(16 * channels, T::zero()),
            row_alpha: [T::zero(); 16],
            row_exp: [T::zero(); 16],
        }
    }

    /// Forward start state of tile `r`: nothing blended, pixels outside the image done.
    /// Returns the number of pixels still open.
    pub fn reset_forward(&mut self, r: TileRect) -> usize {
        self.trans.fill(T::one());
        self.last.fill(0);
        self.color.fill(T::zero());
        self.depth.fill(T::zero());
        self.features.fill(T::zero());
        let open = ((1u32 << r.w) - 1) as u16;
        for (y, d) in self.done.iter_mut().enumerate() {
            *d = if (y as u32) < r.h { !open } else { u16::MAX };
        }
        (r.w * r.h) as usize
    }
}

/// Composites `list` (sorted front to back) into `sc` with the kernels for `isa` (every
/// choice gives the same bits). Afterwards `sc.trans` holds final transmittance and
/// `sc.last` the number of list entries up to and including the last one that contributed.
pub fn forward_tile<T: Real>(
    isa: Isa,
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<T>],
    features: Option<(&[T], usize)>,
    sc: &mut TileScratch<T>,
) {
    T::forward_tile_kernel(isa, r, list, splats, features, sc)
}

/// The scalar forward, one pixel at a time: the specification the SIMD kernels match.
pub fn forward_tile_scalar<T: Real>(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<T>],
    features: Option<(&[T], usize)>,
    sc: &mut TileScratch<T>,
) {
    let ts = TILE_SIZE as usize;
    let mut remaining = sc.reset_forward(r);
    let t_min: T = lit(TRANSMITTANCE_MIN);
    for (slot, &id) in list.iter().enumerate() {
        if remaining == 0 {
            break;
        }
        let s = &splats[id as usize];
        let Some((x0, x1, y0, y1)) = local_box(s, r) else {
            continue;
        };
        let feat = features.map(|(f, ch)| (&f[id as usize * ch..id as usize * ch + ch], ch));
        for ly in y0..=y1 {
            row_alphas(s, r.x0, r.y0 + ly, (x0, x1), &mut sc.row_alpha, &mut sc.row_exp);
            for lx in x0..=x1 {
                let p = ly as usize * ts + lx as usize;
                let alpha = sc.row_alpha[lx as usize];
                if alpha == T::zero() || sc.done[ly as usize] >> lx & 1 != 0 {
                    continue;
                }
                let t = sc.trans[p];
                let next = t * (T::one() - alpha);
                if next < t_min {
                    sc.done[ly as usize] |= 1 << lx;
                    remaining -= 1;
                    continue;
                }
                let w = alpha * t;
                for c in 0..3 {
                    let q = c * TILE_PIXELS + p;
                    sc.color[q] = w.mul_add(s.color[c], sc.color[q]);
                }
                sc.depth[p] = w.mul_add(s.depth, sc.depth[p]);
                if let Some((f, ch)) = feat {
                    for k in 0..ch {
                        let q = k * TILE_PIXELS + p;
                        sc.features[q] = w.mul_add(f[k], sc.features[q]);
                    }
                }
                sc.trans[p] = next;
                sc.last[p] = slot as u32 + 1;
            }
        }
    }
}

/// Upstream gradients and saved state of one tile, tile-local layout (p = y * TILE_SIZE + x),
/// per channel like [`TileScratch`] (v_color c * TILE_PIXELS + p, v_features k * TILE_PIXELS + p).
pub struct TileGradIn<'a, T> {
    pub final_trans: &'a [T],
    pub last: &'a [u32],
    pub v_color: &'a [T],
    pub v_alpha: Option<&'a [T]>,
    pub v_features: Option<&'a [T]>,
    pub background: [T; 3],
}

/// Back-to-front pass over one tile with the kernels for `isa` (every choice gives the same
/// bits). `sc.trans`, `sc.color` (colour accumulated behind) and `sc.features` are used as
/// running state. Writes one gradient record per list entry into `out` (stride
/// PAIR_GRAD_FIXED + channels); each record sums its pixels per tile column, rows top to
/// bottom, and combines the columns by [`column_tree`].
#[allow(clippy::too_many_arguments)]
pub fn backward_tile<T: Real>(
    isa: Isa,
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<T>],
    features: Option<(&[T], usize)>,
    g: &TileGradIn<T>,
    sc: &mut TileScratch<T>,
    out: &mut [T],
) {
    T::backward_tile_kernel(isa, r, list, splats, features, g, sc, out)
}

/// A record's 16 column sums combined in a fixed tree: columns k and k + 8, then k and k + 4,
/// k and k + 2, 0 and 1. The backward sums each column top to bottom and then combines them so,
/// which lets the SIMD kernels keep one sum per lane in a register (a pixel-by-pixel order
/// put a dependent scalar add per pixel per sum on the critical path).
#[inline(always)]
pub fn column_tree<T: Real>(c: &[T]) -> T {
    let mut s: [T; 8] = std::array::from_fn(|k| c[k] + c[k + 8]);
    for half in [4, 2, 1] {
        for k in 0..half {
            s[k] = s[k] + s[k + half];
        }
    }
    s[0]
}

/// The scalar backward, one pixel at a time: the specification the SIMD kernels match.
/// Each record term is summed per tile column, rows top to bottom, and the columns are then
/// combined by [`column_tree`]. Divisions by 1 - alpha: the transmittance is restored by a
/// division (the pixel state stays exactly as the forward's inverse), the other terms multiply
/// by its reciprocal (one division per pixel instead of five).
pub fn backward_tile_scalar<T: Real>(
    r: TileRect,
    list: &[u32],
    splats: &[Splat2d<T>],
    features: Option<(&[T], usize)>,
    g: &TileGradIn<T>,
    sc: &mut TileScratch<T>,
    out: &mut [T],
) {
    let ts = TILE_SIZE as usize;
    let ch = features.map_or(0, |(_, c)| c);
    let stride = PAIR_GRAD_FIXED + ch;
    out.fill(T::zero());
    sc.trans.copy_from_slice(g.final_trans);
    sc.color.fill(T::zero());
    sc.features.fill(T::zero());
    let max_last = g.last.iter().copied().max().unwrap_or(0) as usize;
    let zero = T::zero();
    let (half, cap): (T, T) = (lit(0.5), lit(ALPHA_CAP));
    for slot in (0..max_last).rev() {
        let id = list[slot] as usize;
        let s = &splats[id];
        let Some((x0, x1, y0, y1)) = local_box(s, r) else {
            continue;
        };
        let feat = features.map(|(f, c)| &f[id * c..id * c + c]);
        // Per record term, one running sum per tile column.
        let mut cols = [[zero; 16]; PAIR_GRAD_FIXED];
        sc.feat_cols.fill(zero);
        for ly in y0..=y1 {
            row_alphas(s, r.x0, r.y0 + ly, (x0, x1), &mut sc.row_alpha, &mut sc.row_exp);
            let dy = s.mean[1] - lit::<T>((r.y0 + ly) as f64 + 0.5);
            for lx in x0..=x1 {
                let p = ly as usize * ts + lx as usize;
                let col = lx as usize;
                let alpha = sc.row_alpha[col];
                if alpha == T::zero() || slot as u32 >= g.last[p] {
                    continue;
                }
                let e = sc.row_exp[col];
                let dx = s.mean[0] - lit::<T>((r.x0 + lx) as f64 + 0.5);
                let one_minus = T::one() - alpha;
                let inv = T::one() / one_minus;
                let t_before = sc.trans[p] / one_minus;
                let t_final = g.final_trans[p];
                let w = alpha * t_before;
                let mut v_alpha = zero;
                for c in 0..3 {
                    let q = c * TILE_PIXELS + p;
                    let vc = g.v_color[q];
                    cols[6 + c][col] = cols[6 + c][col] + w * vc;
                    let behind = sc.color[q] + t_final * g.background[c];
                    v_alpha = v_alpha + vc * (s.color[c] * t_before - behind * inv);
                    sc.color[q] = sc.color[q] + w * s.color[c];
                }
                if let Some(va) = g.v_alpha {
                    v_alpha = v_alpha + va[p] * t_final * inv;
                }
                if let (Some(f), Some(vf)) = (feat, g.v_features) {
                    for k in 0..ch {
                        let q = k * TILE_PIXELS + p;
                        let v = vf[q];
                        let at = k * 16 + col;
                        sc.feat_cols[at] = sc.feat_cols[at] + w * v;
                        v_alpha = v_alpha + v * (f[k] * t_before - sc.features[q] * inv);
                        sc.features[q] = sc.features[q] + w * f[k];
                    }
                }
                sc.trans[p] = t_before;
                if s.opacity * e < cap {
                    // d alpha / d opacity below the cap.
                    cols[5][col] = cols[5][col] + v_alpha * e;
                    let v_power = v_alpha * alpha;
                    let [a, b, c] = s.conic;
                    cols[0][col] = cols[0][col] - v_power * (a * dx + b * dy);
                    cols[1][col] = cols[1][col] - v_power * (b * dx + c * dy);
                    cols[2][col] = cols[2][col] - v_power * half * dx * dx;
                    cols[3][col] = cols[3][col] - v_power * dx * dy;
                    cols[4][col] = cols[4][col] - v_power * half * dy * dy;
                }
            }
        }
        let rec = &mut out[slot * stride..(slot + 1) * stride];
        for k in 0..PAIR_GRAD_FIXED {
            rec[k] = column_tree(&cols[k]);
        }
        for k in 0..ch {
            rec[PAIR_GRAD_FIXED + k] = column_tree(&sc.feat_cols[k * 16..k * 16 + 16]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::column_tree;

    #[test]
    fn column_tree_adds_in_its_documented_order() {
        // 2^24 + 1 is not an f32: which pairs meet first decides what survives.
        let big = 16_777_216.0f32;
        let mut c = [0.0f32; 16];
        c[0] = big;
        c[8] = 1.0;
        c[4] = 1.0;
        c[12] = -big;
        // (big + 1) rounds to big, (1 - big) to 1 - big exactly; their sum is 1.
        assert_eq!(column_tree(&c), 1.0);
        // Left to right the ones would be absorbed by big first: 0.
        assert_eq!(c.iter().fold(0.0f32, |a, &b| a + b), 0.0);
        let ramp: [f64; 16] = std::array::from_fn(|k| k as f64);
        assert_eq!(column_tree(&ramp), 120.0);
    }
}
