//! Front-to-back alpha compositing of one tile, and its exact back-to-front backward.
//! The pixel state of a tile lives in small reused buffers; Gaussians are the outer
//! loop so each one's constants stay in registers while its pixel box is swept.

#![allow(clippy::needless_range_loop)]

use super::consts::{ALPHA_CAP, ALPHA_MIN, TILE_SIZE, TRANSMITTANCE_MIN};
use super::project::Splat2d;
use super::simd::Isa;
use super::{Real, lit};

pub const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;
/// Per pair of (tile, Gaussian): d mean2d (2), d conic (3), d opacity, d colour (3), then features.
pub const PAIR_GRAD_FIXED: usize = 9;

/// Pixel rectangle of a tile: x0, y0 and its clipped size.
#[derive(Clone, Copy)]
pub struct TileRect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

/// Alpha of splat `s` at pixel centre (px + 0.5, py + 0.5), or None when skipped
/// (power > 0, or alpha < ALPHA_MIN). Returns (alpha, raw = opacity * exp(power), dx, dy).
/// The per-pixel form of [`row_alphas`], bit-identical to it.
#[inline(always)]
pub fn eval_alpha<T: Real>(s: &Splat2d<T>, px: T, py: T) -> Option<(T, T, T, T)> {
    let dx = s.mean[0] - px;
    let dy = s.mean[1] - py;
    let (alpha, raw) = falloff(s, dx, dy);
    (alpha > T::zero()).then_some((alpha, raw, dx, dy))
}

/// (alpha, raw) with alpha = 0 where the pixel is skipped. Branch-free so rows vectorise.
#[inline(always)]
fn falloff<T: Real>(s: &Splat2d<T>, dx: T, dy: T) -> (T, T) {
    let [a, b, c] = s.conic;
    let half: T = lit(0.5);
    let power = -(half * (a * dx * dx + c * dy * dy)) - b * dx * dy;
    let raw = s.opacity * power.max(lit(-80.0)).exp_fast();
    let alpha = raw.min(lit(ALPHA_CAP));
    let keep = power <= T::zero() && alpha >= lit(ALPHA_MIN);
    (if keep { alpha } else { T::zero() }, raw)
}

/// Falloff of `s` at the pixel centres x0 + k (k < N) of row y: alpha (0 where skipped)
/// and raw = opacity * exp(power). A fixed lane count lets the loop vectorise.
#[inline(always)]
fn row_lanes<T: Real, const N: usize>(s: &Splat2d<T>, x0: u32, y: u32, alpha: &mut [T], raw: &mut [T]) {
    let dy = s.mean[1] - lit::<T>(y as f64 + 0.5);
    let (alpha, raw) = (&mut alpha[..N], &mut raw[..N]);
    for k in 0..N {
        let dx = s.mean[0] - lit::<T>((x0 + k as u32) as f64 + 0.5);
        let (al, r) = falloff(s, dx, dy);
        alpha[k] = al;
        raw[k] = r;
    }
}

/// Falloff of `s` along tile row y for local columns lx0..=lx1 of the tile starting at
/// pixel x `tile_x0`; results land at `alpha[lx]`, `raw[lx]` (other entries are stale).
/// Narrow boxes evaluate 8 lanes instead of 16.
#[inline(always)]
pub fn row_alphas<T: Real>(
    s: &Splat2d<T>,
    tile_x0: u32,
    y: u32,
    (lx0, lx1): (u32, u32),
    alpha: &mut [T; 16],
    raw: &mut [T; 16],
) {
    if lx1 - lx0 < 8 {
        let start = lx0.min(8);
        let at = start as usize;
        row_lanes::<T, 8>(s, tile_x0 + start, y, &mut alpha[at..], &mut raw[at..]);
    } else {
        row_lanes::<T, 16>(s, tile_x0, y, alpha, raw);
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
    pub feat_acc: Vec<T>,
    /// Backward of the SIMD kernels: one row's per-pixel feature-gradient terms per channel.
    pub feat_terms: Aligned<T>,
    row_alpha: [T; 16],
    row_raw: [T; 16],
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
            feat_acc: vec![T::zero(); channels],
            feat_terms: Aligned::new(16 * channels, T::zero()),
            row_alpha: [T::zero(); 16],
            row_raw: [T::zero(); 16],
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
            row_alphas(s, r.x0, r.y0 + ly, (x0, x1), &mut sc.row_alpha, &mut sc.row_raw);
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
                    sc.color[q] = sc.color[q] + w * s.color[c];
                }
                sc.depth[p] = sc.depth[p] + w * s.depth;
                if let Some((f, ch)) = feat {
                    for k in 0..ch {
                        let q = k * TILE_PIXELS + p;
                        sc.features[q] = sc.features[q] + w * f[k];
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
/// PAIR_GRAD_FIXED + channels); each record sums its pixels in row-major order.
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

/// The scalar backward, one pixel at a time: the specification the SIMD kernels match.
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
        let mut acc = [zero; PAIR_GRAD_FIXED];
        sc.feat_acc.fill(zero);
        for ly in y0..=y1 {
            row_alphas(s, r.x0, r.y0 + ly, (x0, x1), &mut sc.row_alpha, &mut sc.row_raw);
            let dy = s.mean[1] - lit::<T>((r.y0 + ly) as f64 + 0.5);
            for lx in x0..=x1 {
                let p = ly as usize * ts + lx as usize;
                let alpha = sc.row_alpha[lx as usize];
                if alpha == T::zero() || slot as u32 >= g.last[p] {
                    continue;
                }
                let raw = sc.row_raw[lx as usize];
                let dx = s.mean[0] - lit::<T>((r.x0 + lx) as f64 + 0.5);
                let one_minus = T::one() - alpha;
                let t_before = sc.trans[p] / one_minus;
                let t_final = g.final_trans[p];
                let w = alpha * t_before;
                let mut v_alpha = zero;
                for c in 0..3 {
                    let q = c * TILE_PIXELS + p;
                    let vc = g.v_color[q];
                    acc[6 + c] = acc[6 + c] + w * vc;
                    let behind = sc.color[q] + t_final * g.background[c];
                    v_alpha = v_alpha + vc * (s.color[c] * t_before - behind / one_minus);
                    sc.color[q] = sc.color[q] + w * s.color[c];
                }
                if let Some(va) = g.v_alpha {
                    v_alpha = v_alpha + va[p] * t_final / one_minus;
                }
                if let (Some(f), Some(vf)) = (feat, g.v_features) {
                    for k in 0..ch {
                        let q = k * TILE_PIXELS + p;
                        let v = vf[q];
                        sc.feat_acc[k] = sc.feat_acc[k] + w * v;
                        v_alpha = v_alpha + v * (f[k] * t_before - sc.features[q] / one_minus);
                        sc.features[q] = sc.features[q] + w * f[k];
                    }
                }
                sc.trans[p] = t_before;
                if raw < cap {
                    let g_exp = raw / s.opacity;
                    acc[5] = acc[5] + v_alpha * g_exp;
                    let v_power = v_alpha * alpha;
                    let [a, b, c] = s.conic;
                    acc[0] = acc[0] - v_power * (a * dx + b * dy);
                    acc[1] = acc[1] - v_power * (b * dx + c * dy);
                    acc[2] = acc[2] - v_power * half * dx * dx;
                    acc[3] = acc[3] - v_power * dx * dy;
                    acc[4] = acc[4] - v_power * half * dy * dy;
                }
            }
        }
        let rec = &mut out[slot * stride..(slot + 1) * stride];
        rec[..PAIR_GRAD_FIXED].copy_from_slice(&acc);
        rec[PAIR_GRAD_FIXED..].copy_from_slice(&sc.feat_acc);
    }
}
