//! SSIM with its exact gradient, as 3DGS computes it: an 11x11 Gaussian window
//! (sigma 1.5, applied as two separable 1D passes), C1 = 0.01^2, C2 = 0.03^2,
//! zero-padded "same" borders (conv2d with padding 5), and the (weighted) mean
//! of the SSIM map over pixels and channels.
//!
//! With m = G*x, e = G*(x^2), c = G*(xy) the map value S depends on x only
//! through m, e and c, so dL/dx = G*(a dS/dm) + 2x G*(a dS/de) + y G*(a dS/dc)
//! (a the per-pixel weight of the mean; the window is symmetric and zero
//! padding makes the blur its own adjoint).

use rayon::prelude::*;

use crate::raster::Real;
#[cfg(target_arch = "x86_64")]
use crate::raster::simd::{self, Isa};

pub const WINDOW: usize = 11;
pub const SIGMA: f64 = 1.5;
pub const C1: f64 = 0.01 * 0.01;
pub const C2: f64 = 0.03 * 0.03;

/// The normalised 1D window; the 2D window is its outer product.
pub fn window() -> [f64; WINDOW] {
    let r = (WINDOW / 2) as f64;
    let mut g = [0.0; WINDOW];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - r;
        *v = (-d * d / (2.0 * SIGMA * SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// Zero-padded separable Gaussian blur of a w*h plane, in place, via `tmp` (whose contents do
/// not matter). Every output is its window's products g[k] v added in tap order to a zero,
/// multiply then add (no fused multiply-add, so every vector width gives the same bits), kept
/// in registers across the taps: an axpy per tap took each output row through memory 11 times.
/// Taps outside the plane read zeros. A sum started from +0 is never -0, so adding their +0
/// products gives the bits of leaving those taps out.
fn blur<T: Real>(plane: &mut [T], w: usize, g: &[T; WINDOW], tmp: &mut [T]) {
    blur_with(row_kernel::<T>(), plane, w, g, tmp)
}

fn blur_with<T: Real>(kernels: WeightedRows<T>, plane: &mut [T], w: usize, g: &[T; WINDOW], tmp: &mut [T]) {
    let r = WINDOW / 2;
    let src = &*plane;
    tmp.par_chunks_mut(w).zip(src.par_chunks(w)).with_min_len(4).for_each_init(
        || vec![T::zero(); w + 2 * r],
        |padded, (out, row)| {
            // Horizontally the window's rows are the padded row shifted by each tap.
            padded[r..r + w].copy_from_slice(row);
            let shifted: [&[T]; WINDOW] = std::array::from_fn(|k| &padded[k..k + w]);
            kernels(out, &shifted, g);
        },
    );
    let h = src.len() / w;
    let (tmp, zeros) = (&*tmp, vec![T::zero(); w]);
    plane.par_chunks_mut(w).enumerate().with_min_len(4).for_each(|(y, out)| {
        let rows: [&[T]; WINDOW] = std::array::from_fn(|k| match (y + k).checked_sub(r) {
            Some(yi) if yi < h => &tmp[yi * w..yi * w + w],
            _ => &zeros[..],
        });
        kernels(out, &rows, g);
    });
}

/// out[x] = sum over k of g[k] rows[k][x]: both passes of the blur.
type WeightedRows<T> = fn(&mut [T], &[&[T]; WINDOW], &[T; WINDOW]);

/// Sums of `B` neighbouring outputs at once: B / 8 independent chains of adds per AVX2
/// register, so the adds' latency overlaps.
#[inline(always)]
fn weighted_block<T: Real, const B: usize>(out: &mut [T], rows: &[&[T]; WINDOW], x: usize, g: &[T; WINDOW]) {
    let mut acc = [T::zero(); B];
    for (row, &gk) in rows.iter().zip(g) {
        let src = &row[x..x + B];
        for j in 0..B {
            acc[j] = acc[j] + gk * src[j];
        }
    }
    out[x..x + B].copy_from_slice(&acc);
}

#[inline(always)]
fn weighted_rows<T: Real>(out: &mut [T], rows: &[&[T]; WINDOW], g: &[T; WINDOW]) {
    assert!(rows.iter().all(|r| r.len() == out.len()), "window rows as long as the output");
    let mut x = 0;
    while x + 32 <= out.len() {
        weighted_block::<T, 32>(out, rows, x, g);
        x += 32;
    }
    while x + 8 <= out.len() {
        weighted_block::<T, 8>(out, rows, x, g);
        x += 8;
    }
    while x < out.len() {
        weighted_block::<T, 1>(out, rows, x, g);
        x += 1;
    }
}

/// The blur's row kernel, chosen once per blur. Generic code is built for baseline x86-64 (4
/// f32 lanes); in f32 on an AVX2 machine it runs 8 wide. `ICEG_SIMD=scalar` keeps the
/// baseline.
fn row_kernel<T: Real>() -> WeightedRows<T> {
    #[cfg(target_arch = "x86_64")]
    if std::any::TypeId::of::<T>() == std::any::TypeId::of::<f32>()
        && simd::active() != Isa::Scalar
        && Isa::Avx2.supported()
    {
        // SAFETY: T is f32, so this casts the f32 kernel to the same type.
        return unsafe { std::mem::transmute::<WeightedRows<f32>, WeightedRows<T>>(weighted_rows_f32_wide) };
    }
    weighted_rows::<T>
}

/// [`weighted_rows`] in f32 on AVX2 (the caller checked the CPU).
#[cfg(target_arch = "x86_64")]
fn weighted_rows_f32_wide(out: &mut [f32], rows: &[&[f32]; WINDOW], g: &[f32; WINDOW]) {
    // SAFETY: `row_kernel` hands this out only where AVX2 is present.
    unsafe { weighted_rows_avx2(out, rows, g) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn weighted_rows_avx2(out: &mut [f32], rows: &[&[f32]; WINDOW], g: &[f32; WINDOW]) {
    weighted_rows(out, rows, g)
}

/// Weighted mean SSIM of `x` against `y` (both h*w*3 interleaved); adds
/// `scale` * d(mean SSIM)/dx into `grad`. `weights` are per pixel, `wsum` their sum.
#[allow(clippy::too_many_arguments)]
pub fn ssim_with_grad<T: Real>(
    x: &[T],
    y: &[T],
    w: usize,
    h: usize,
    weights: &[f32],
    wsum: f64,
    scale: T,
    grad: &mut [T],
) -> f64 {
    let n = w * h;
    assert!(x.len() == n * 3 && y.len() == n * 3 && grad.len() == n * 3 && weights.len() == n);
    if n == 0 || wsum <= 0.0 {
        return 0.0;
    }
    let g = window().map(|v| T::from_f64(v).unwrap());
    let per_channel: Vec<(f64, Vec<T>)> =
        (0..3usize).into_par_iter().map(|c| channel(x, y, w, h, c, weights, wsum, &g)).collect();
    let mut total = 0.0;
    for (c, (s, gplane)) in per_channel.iter().enumerate() {
        total += s;
        for (p, &v) in gplane.iter().enumerate() {
            grad[p * 3 + c] = grad[p * 3 + c] + scale * v;
        }
    }
    total
}

/// One channel: its share of the mean SSIM and d(mean SSIM)/dx as a plane.
#[allow(clippy::too_many_arguments)]
fn channel<T: Real>(
    x: &[T],
    y: &[T],
    w: usize,
    h: usize,
    c: usize,
    weights: &[f32],
    wsum: f64,
    g: &[T; WINDOW],
) -> (f64, Vec<T>) {
    let n = w * h;
    let xs: Vec<T> = (0..n).map(|p| x[p * 3 + c]).collect();
    let ys: Vec<T> = (0..n).map(|p| y[p * 3 + c]).collect();
    // Planes are blurred in place. A zero-filled output plane per blur (memset was 2% of a
    // lego training run) held nothing the blur did not overwrite.
    let mut tmp = vec![T::zero(); n];
    let mut blurred = |mut plane: Vec<T>| {
        blur(&mut plane, w, g, &mut tmp);
        plane
    };
    let mu_x = blurred(xs.clone());
    let mu_y = blurred(ys.clone());
    let e_xx = blurred(xs.iter().map(|&v| v * v).collect());
    let e_yy = blurred(ys.iter().map(|&v| v * v).collect());
    let e_xy = blurred(xs.iter().zip(&ys).map(|(&a, &b)| a * b).collect());

    let c1 = T::from_f64(C1).unwrap();
    let c2 = T::from_f64(C2).unwrap();
    let two = T::from_f64(2.0).unwrap();
    let norm = 1.0 / (3.0 * wsum);
    // Per-pixel derivative planes, weighted; rows in parallel, row sums in order.
    let mut d_m = vec![T::zero(); n];
    let mut d_e = vec![T::zero(); n];
    let mut d_c = vec![T::zero(); n];
    let row_sums: Vec<f64> = d_m
        .par_chunks_mut(w)
        .zip(d_e.par_chunks_mut(w))
        .zip(d_c.par_chunks_mut(w))
        .enumerate()
        .map(|(row, ((dm, de), dc))| {
            let mut s = 0.0f64;
            for xi in 0..w {
                let p = row * w + xi;
                let wp = weights[p];
                if wp == 0.0 {
                    continue;
                }
                let (mx, my) = (mu_x[p], mu_y[p]);
                let a1 = two * mx * my + c1;
                let a2 = two * (e_xy[p] - mx * my) + c2;
                let b1 = mx * mx + my * my + c1;
                let b2 = (e_xx[p] - mx * mx) + (e_yy[p] - my * my) + c2;
                let b = b1 * b2;
                let ssim = a1 * a2 / b;
                s += wp as f64 * ssim.to_f64().unwrap();
                let a = T::from_f64(wp as f64 * norm).unwrap();
                dm[xi] = a * (two * my * (a2 - a1) - ssim * two * mx * (b2 - b1)) / b;
                de[xi] = -a * ssim / b2;
                dc[xi] = a * two * a1 / b;
            }
            s
        })
        .collect();
    let sum: f64 = row_sums.iter().sum::<f64>() * norm;
    let mut gm = blurred(d_m);
    let ge = blurred(d_e);
    let gc = blurred(d_c);
    for p in 0..n {
        gm[p] = gm[p] + two * xs[p] * ge[p] + ys[p] * gc[p];
    }
    (sum, gm)
}

/// Mean SSIM of two h*w*3 images (no mask), in f64.
pub fn ssim(x: &[f32], y: &[f32], w: usize, h: usize) -> f64 {
    let xd: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let yd: Vec<f64> = y.iter().map(|&v| v as f64).collect();
    let mut grad = vec![0.0; xd.len()];
    ssim_with_grad(&xd, &yd, w, h, &vec![1.0; w * h], (w * h) as f64, 0.0, &mut grad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        (0..n).map(|_| rng.random::<f64>()).collect()
    }

    /// The blur as one axpy per tap, skipping taps outside the plane (the former code, kept
    /// as the reference for the bits).
    fn blur_by_taps(plane: &[f32], w: usize, h: usize, g: &[f32; WINDOW], fused: bool) -> Vec<f32> {
        let r = WINDOW as isize / 2;
        let add = |o: f32, gk: f32, v: f32| if fused { gk.mul_add(v, o) } else { o + gk * v };
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                for (k, &gk) in g.iter().enumerate() {
                    let xs = x as isize + k as isize - r;
                    if (0..w as isize).contains(&xs) {
                        tmp[y * w + x] = add(tmp[y * w + x], gk, plane[y * w + xs as usize]);
                    }
                }
            }
        }
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            for (k, &gk) in g.iter().enumerate() {
                let ys = y as isize + k as isize - r;
                if (0..h as isize).contains(&ys) {
                    for x in 0..w {
                        out[y * w + x] = add(out[y * w + x], gk, tmp[ys as usize * w + x]);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn every_blur_build_gives_the_bits_of_one_axpy_per_tap() {
        let g = window().map(|v| v as f32);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let mut builds: Vec<(&str, WeightedRows<f32>)> = vec![("baseline", weighted_rows::<f32>)];
        #[cfg(target_arch = "x86_64")]
        if Isa::Avx2.supported() {
            builds.push(("avx2", weighted_rows_f32_wide));
        }
        // Widths below the window, around the 8 and 32 blocks and their sums; values of mixed
        // sign and scale, with zeros of both signs.
        for (w, h) in [(1, 1), (3, 17), (10, 4), (8, 9), (33, 12), (47, 6), (200, 15), (203, 13)] {
            let plane: Vec<f32> = (0..w * h)
                .map(|_| match rng.random_range(0..10) {
                    0 => 0.0,
                    1 => -0.0,
                    _ => rng.random_range(-3.0f32..3.0) * 10f32.powi(rng.random_range(-6..3)),
                })
                .collect();
            let want: Vec<u32> = blur_by_taps(&plane, w, h, &g, false).iter().map(|v| v.to_bits()).collect();
            for (name, kernels) in &builds {
                let mut got = plane.clone();
                blur_with(*kernels, &mut got, w, &g, &mut vec![f32::NAN; w * h]);
                assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want, "{name} {w}x{h}");
            }
            if w * h >= 200 {
                // A fused multiply-add would round once and differ somewhere in these.
                let fused: Vec<u32> = blur_by_taps(&plane, w, h, &g, true).iter().map(|v| v.to_bits()).collect();
                assert_ne!(fused, want, "{w}x{h}: cannot tell fused from plain");
            }
        }
    }

    #[test]
    fn window_is_normalised_and_symmetric() {
        let g = window();
        assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(g[0], g[10]);
        assert!(g[5] > 0.26 && g[5] < 0.27); // 1 / sum exp(-d^2 / 4.5)
    }

    #[test]
    fn identical_images_have_ssim_one() {
        let x: Vec<f32> = random(20 * 15 * 3, 1).iter().map(|&v| v as f32).collect();
        assert!((ssim(&x, &x, 20, 15) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn known_pairs() {
        // Constant images a, b: with zero padding mu = k a, sigma = 0, so per pixel
        // SSIM = (2 k^2 ab + C1) / (k^2 (a^2 + b^2) + C1) where k = window mass inside.
        let (w, h) = (12, 12);
        let a = vec![0.5f32; w * h * 3];
        let b = vec![0.25f32; w * h * 3];
        let s = ssim(&a, &b, w, h);
        let g = window();
        let mut expect = 0.0;
        for yy in 0..h {
            for xx in 0..w {
                let kx: f64 = (0..11).filter(|&k| (xx + k).checked_sub(5).is_some_and(|v| v < w)).map(|k| g[k]).sum();
                let ky: f64 = (0..11).filter(|&k| (yy + k).checked_sub(5).is_some_and(|v| v < h)).map(|k| g[k]).sum();
                let k = kx * ky;
                // sigma_x^2 = k a^2 - k^2 a^2 (zero padding adds variance at the border).
                let (ma, mb) = (k * 0.5, k * 0.25);
                let (va, vb, cov) = (k * 0.25 - ma * ma, k * 0.0625 - mb * mb, k * 0.125 - ma * mb);
                expect += (2.0 * ma * mb + C1) * (2.0 * cov + C2) / ((ma * ma + mb * mb + C1) * (va + vb + C2));
            }
        }
        expect /= (w * h) as f64;
        assert!((s - expect).abs() < 1e-6, "{s} vs {expect}");
        // Far from the border SSIM of constants 0.5 vs 0.25 is (0.25 + C1) / (0.3125 + C1);
        // zero padding makes the border look textured, which lowers the mean further.
        assert!(s < (0.25 + C1) / (0.3125 + C1) && s > 0.6, "{s}");
        // Noise lowers SSIM against the clean image more the stronger it is.
        let x = random(w * h * 3, 4);
        let clean: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let n = random(w * h * 3, 5);
        let noisy = |amp: f64| -> Vec<f32> { x.iter().zip(&n).map(|(&v, &e)| (v + amp * (e - 0.5)) as f32).collect() };
        let s1 = ssim(&clean, &noisy(0.1), w, h);
        let s2 = ssim(&clean, &noisy(0.4), w, h);
        assert!(1.0 > s1 && s1 > s2 && s2 > 0.0, "{s1} {s2}");
    }

    #[test]
    fn gradient_matches_finite_differences_f64() {
        let (w, h) = (9, 14);
        let x = random(w * h * 3, 1);
        let y = random(w * h * 3, 2);
        let weights: Vec<f32> = random(w * h, 3).iter().map(|&v| if v < 0.2 { 0.0 } else { v as f32 }).collect();
        for (wts, sum) in
            [(vec![1.0f32; w * h], (w * h) as f64), (weights.clone(), weights.iter().map(|&v| v as f64).sum())]
        {
            let mut grad = vec![0.0; x.len()];
            ssim_with_grad(&x, &y, w, h, &wts, sum, 1.0, &mut grad);
            let eval = |x: &[f64]| {
                let mut gg = vec![0.0; x.len()];
                ssim_with_grad(x, &y, w, h, &wts, sum, 0.0, &mut gg)
            };
            for i in (0..x.len()).step_by(7) {
                let eps = 1e-6;
                let mut xp = x.clone();
                xp[i] += eps;
                let up = eval(&xp);
                xp[i] -= 2.0 * eps;
                let down = eval(&xp);
                let fd = (up - down) / (2.0 * eps);
                assert!((fd - grad[i]).abs() < 1e-8 + 1e-5 * fd.abs(), "entry {i}: fd {fd} vs {}", grad[i]);
            }
        }
    }
}
