//! The projection and its backward (project.rs) on 16 Gaussians at a time with AVX-512, 8
//! with AVX2: the same generic source instantiated on `Lanes`, inside functions compiled for
//! the extension, so every operation becomes one vector instruction for all lanes. Lanes
//! read their Gaussian's parameters with per-lane loads (the layout is one Gaussian after
//! another); libm calls (ln, the exps off glibc's main path) stay per lane, so the bits are the
//! scalar code's. The f64 screen tail (radius, pixel box) runs in f64 lanes. The forward takes
//! Gaussians in order (a range's last partial chunk runs the scalar code); the backward packs
//! each run's active Gaussians into the lanes, since most Gaussians of a view get no gradient.

use super::arith::array_of;
use super::lanes::Lanes;
use super::prefetch::{prefetch, prefetch_run};
use super::project::{
    BackwardIn, Cam, Grad2d, ProjectedMut, RawGrad, RawGradOut, Splat2d, backward_lanes, backward_range_scalar,
    pixel_boxes, project_lanes, project_range_scalar, radii_on_screen,
};
use super::sh;
use super::simd::Isa;
use crate::splat::GaussiansRef;

/// Entry k of `out` = `project(g, first + k, ..)` for every k.
pub fn project_range(
    isa: Isa,
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    out: ProjectedMut<'_, f32>,
) {
    assert!(isa.supported(), "this CPU cannot run the {} kernels", isa.name());
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features (asserted above).
        Isa::Avx512 => unsafe { project_avx512(g, first, cam, degree, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx2 => unsafe { project_avx2(g, first, cam, degree, out) },
        _ => project_range_scalar(g, first, cam, degree, out),
    }
}

/// [`super::project::backward`] of Gaussians first.. into `out` (one entry per Gaussian, SH
/// rows of `g`'s width), leaving those `inp` marks inactive untouched.
pub fn backward_range(
    isa: Isa,
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    inp: &BackwardIn<f32>,
    out: RawGradOut<f32>,
) {
    assert!(isa.supported(), "this CPU cannot run the {} kernels", isa.name());
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features (asserted above).
        Isa::Avx512 => unsafe { backward_avx512(g, first, cam, degree, inp, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx2 => unsafe { backward_avx2(g, first, cam, degree, inp, out) },
        _ => backward_range_scalar(g, first, cam, degree, inp, out),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,fma")]
fn project_avx512(g: &GaussiansRef<'_, f32>, first: usize, cam: &Cam<f32>, degree: u32, out: ProjectedMut<'_, f32>) {
    project_chunks::<16>(g, first, cam, degree, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn project_avx2(g: &GaussiansRef<'_, f32>, first: usize, cam: &Cam<f32>, degree: u32, out: ProjectedMut<'_, f32>) {
    project_chunks::<8>(g, first, cam, degree, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,fma")]
fn backward_avx512(
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    inp: &BackwardIn<f32>,
    out: RawGradOut<f32>,
) {
    backward_chunks::<16>(g, first, cam, degree, inp, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn backward_avx2(
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    inp: &BackwardIn<f32>,
    out: RawGradOut<f32>,
) {
    backward_chunks::<8>(g, first, cam, degree, inp, out)
}

#[inline(always)]
fn project_chunks<const N: usize>(
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    mut out: ProjectedMut<'_, f32>,
) {
    let lanes_cam = Cam::<Lanes<N>>::splat(cam);
    let full = out.len() / N * N;
    assert!(first + full <= g.len());
    for c in 0..full / N {
        let i = first + c * N;
        let (front, s, opacity, color) = project_lanes::<Lanes<N>>(g, array_of(|l| i + l), &lanes_cam, degree);
        // Every lane's box, culled or not: in lanes that costs less than a call per splat.
        let wide = |v: &Lanes<N>| array_of(|l| v.0[l] as f64);
        let (boxes, quad_max) = pixel_boxes::<N>(
            [wide(&s.mean[0]), wide(&s.mean[1])],
            [wide(&s.cov_diag[0]), wide(&s.cov_diag[1])],
            wide(&s.conic[0]),
            wide(&opacity),
            cam.width,
            cam.height,
        );
        let (radius, on_screen) =
            radii_on_screen::<N>([&s.mean[0].0, &s.mean[1].0], &s.det.0, &s.lambda_max.0, cam.width, cam.height);
        for (l, &in_front) in front.iter().enumerate() {
            let projected = (in_front && on_screen[l]).then(|| Splat2d {
                mean: [s.mean[0].0[l], s.mean[1].0[l]],
                conic: array_of(|k| s.conic[k].0[l]),
                depth: s.depth.0[l],
                opacity: opacity.0[l],
                color: array_of(|k| color[k].0[l]),
                radius: radius[l],
                pixel_box: boxes[l],
                quad_max: quad_max[l] as f32,
            });
            out.put(c * N + l, projected);
        }
    }
    project_range_scalar(g, first + full, cam, degree, out.tail(full));
}

#[inline(always)]
fn backward_chunks<const N: usize>(
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<f32>,
    degree: u32,
    inp: &BackwardIn<f32>,
    mut out: RawGradOut<f32>,
) {
    let n = out.len();
    let row = g.coeffs_per_channel() * 3;
    assert!(first + n <= g.len() && out.sh.len() == n * row, "run outside the scene");
    let lanes_cam = Cam::<Lanes<N>>::splat(cam);
    // The run's active Gaussians fill the lanes N at a time, wherever they sit: most Gaussians
    // of a view get no gradient, and a vector of mostly idle lanes would cost a full one.
    // Lanes are independent, so which Gaussians share a vector changes no bits.
    let mut batch = [(0usize, Grad2d::<f32>::default(), [0.0f32; 3]); N];
    let mut used = 0;
    let len = sh::sh_count(degree) * 3;
    for j in 0..n {
        // The SH rows (192 bytes at degree 3) and 2D gradients of the Gaussians two batches on:
        // these streams missed the cache most (the hardware prefetcher follows only so many).
        let ahead = first + j + 2 * N;
        prefetch_run(g.sh, ahead * row, len);
        prefetch(inp.g2, ahead);
        prefetch(inp.colors, ahead);
        match inp.active(first + j) {
            None => out.put_zero(j, row),
            Some((d, color)) => {
                batch[used] = (j, d, color);
                used += 1;
                if used == N {
                    backward_batch(g, first, &lanes_cam, degree, &batch, N, &mut out);
                    used = 0;
                }
            }
        }
    }
    if used > 0 {
        // Idle lanes repeat the first Gaussian; their results are not stored.
        for l in used..N {
            batch[l] = batch[0];
        }
        backward_batch(g, first, &lanes_cam, degree, &batch, used, &mut out);
    }
}

/// The backward of `batch` (run position, 2D gradient, projected colour per lane), storing the
/// first `used` lanes' gradients.
#[inline(always)]
fn backward_batch<const N: usize>(
    g: &GaussiansRef<'_, f32>,
    first: usize,
    cam: &Cam<Lanes<N>>,
    degree: u32,
    batch: &[(usize, Grad2d<f32>, [f32; 3]); N],
    used: usize,
    out: &mut RawGradOut<f32>,
) {
    let row = g.coeffs_per_channel() * 3;
    let count = sh::sh_count(degree);
    let at: [usize; N] = array_of(|l| first + batch[l].0);
    let g2 = Grad2d {
        mean: array_of(|k| Lanes::from_fn(|l| batch[l].1.mean[k])),
        conic: array_of(|k| Lanes::from_fn(|l| batch[l].1.conic[k])),
        opacity: Lanes::from_fn(|l| batch[l].1.opacity),
        color: array_of(|k| Lanes::from_fn(|l| batch[l].1.color[k])),
    };
    let color: [Lanes<N>; 3] = array_of(|k| Lanes::from_fn(|l| batch[l].2[k]));
    let (raw, bas, v_raw) = backward_lanes::<Lanes<N>>(g, at, cam, degree, &g2, color);
    for (l, &(pos, _, _)) in batch.iter().enumerate().take(used) {
        let mine = RawGrad {
            mean: array_of(|k| raw.mean[k].0[l]),
            log_scale: array_of(|k| raw.log_scale[k].0[l]),
            rotation: array_of(|k| raw.rotation[k].0[l]),
            opacity_logit: raw.opacity_logit.0[l],
        };
        // Scalar products: the bits of the vector ones.
        out.put(pos, row, &mine, count, |k, ch| bas[k].0[l] * v_raw[ch].0[l]);
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use std::mem::MaybeUninit;

    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::super::project::{Cam, Grad2d, backward, project};
    use super::super::scene::camera;
    use super::*;
    use crate::splat::Gaussians;

    /// Gaussians that reach every branch: behind the near plane, off-screen, clamped J on both
    /// sides, tiny and huge scales, near-zero quaternions, colours the clamp cuts, one at the
    /// camera centre, and NaN parameters.
    fn awkward(n: usize, degree: u32) -> Gaussians<f32> {
        let mut rng = Pcg64::seed_from_u64(9);
        let k = crate::splat::sh_coeffs(degree);
        let mut g = Gaussians { sh_degree: degree, ..Default::default() };
        for i in 0..n {
            let z = rng.random_range(-1.0f32..8.0);
            let spread = rng.random_range(0.0f32..2.5) * z.abs();
            g.means.push([rng.random_range(-1.0..=1.0) * spread, rng.random_range(-1.0..=1.0) * spread, z]);
            g.log_scales.push(std::array::from_fn(|_| rng.random_range(-9.0..2.0)));
            let tiny = if rng.random_bool(0.05) { 1e-20 } else { 1.0 };
            g.rotations.push(std::array::from_fn(|_| rng.random_range(-1.0..=1.0) * tiny));
            g.opacity_logits.push(rng.random_range(-8.0..8.0));
            g.sh.extend((0..k * 3).map(|_| rng.random_range(-1.5..=1.5)));
            match i % 97 {
                5 => g.means[i] = [0.0; 3],
                11 => g.log_scales[i][1] = f32::NAN,
                23 => g.means[i][0] = f32::NAN,
                _ => {}
            }
        }
        g
    }

    fn bits<const M: usize>(v: [f32; M]) -> [u32; M] {
        v.map(f32::to_bits)
    }

    #[test]
    fn every_lane_build_has_the_bits_of_the_scalar_projection_and_backward() {
        let mut cam_spec = camera(120, 90, 100.0);
        cam_spec.cx = 50.0;
        let cam = Cam::<f32>::new(&cam_spec);
        for degree in [0, 1, 3] {
            // A count that leaves a partial last chunk for every lane width.
            let g = awkward(16 * 40 + 13, degree);
            let n = g.len();
            let want: Vec<Option<Splat2d<f32>>> = (0..n).map(|i| project(&g.view(), i, &cam, degree)).collect();
            let visible: Vec<bool> = want.iter().map(Option::is_some).collect();
            assert!(visible.iter().filter(|&&v| v).count() > n / 4, "the scene should keep many Gaussians");
            assert!(visible.iter().filter(|&&v| !v).count() > n / 10, "and cull some");
            let mut rng = Pcg64::seed_from_u64(degree as u64);
            let mut r = || rng.random_range(-1.0f32..1.0);
            let g2: Vec<Grad2d<f32>> = (0..n)
                .map(|i| match i % 7 {
                    3 => Grad2d::default(),
                    _ => Grad2d { mean: [r(), r()], conic: [r(), r(), r()], opacity: r(), color: [r(), r(), r()] },
                })
                .collect();
            let colors: Vec<[f32; 3]> = want.iter().map(|s| s.map_or([0.0; 3], |s| s.color)).collect();
            let inp = BackwardIn { g2: &g2, colors: &colors, visible: &visible };
            let row = g.coeffs_per_channel() * 3;
            let run = |isa: Isa| {
                // Garbage first, as below: an entry the projection failed to write would show.
                let unwritten = Splat2d { mean: [f32::NAN; 2], radius: 7, ..Default::default() };
                let (mut splats, mut visible) = (vec![unwritten; n], vec![true; n]);
                project_range(isa, &g.view(), 0, &cam, degree, ProjectedMut::new(&mut splats, &mut visible));
                for (i, s) in splats.iter().enumerate().filter(|&(i, _)| !visible[i]) {
                    let default = Splat2d::<f32>::default();
                    assert_eq!(
                        (bits(s.mean), s.radius, s.quad_max),
                        (bits(default.mean), 0, f32::INFINITY),
                        "culled {i}"
                    );
                }
                let got: Vec<Option<Splat2d<f32>>> =
                    splats.into_iter().zip(visible).map(|(s, v)| v.then_some(s)).collect();
                // NaN everywhere first: an entry the backward failed to write would show.
                fn garbage<U: Copy>(v: U, len: usize) -> Vec<MaybeUninit<U>> {
                    vec![MaybeUninit::new(v); len]
                }
                fn read<U: Copy>(v: Vec<MaybeUninit<U>>) -> Vec<U> {
                    // SAFETY: every entry was initialised by `garbage`.
                    v.into_iter().map(|x| unsafe { x.assume_init() }).collect()
                }
                let nan = f32::NAN;
                let (mut means, mut scales, mut rots) =
                    (garbage([nan; 3], n), garbage([nan; 3], n), garbage([nan; 4], n));
                let (mut logits, mut sh) = (garbage(nan, n), garbage(nan, n * row));
                let out = RawGradOut {
                    means: &mut means,
                    log_scales: &mut scales,
                    rotations: &mut rots,
                    logits: &mut logits,
                    sh: &mut sh,
                };
                backward_range(isa, &g.view(), 0, &cam, degree, &inp, out);
                let (means, scales, rots, logits, sh) = (read(means), read(scales), read(rots), read(logits), read(sh));
                (got, means, scales, rots, logits, sh)
            };
            let scalar = run(Isa::Scalar);
            for i in 0..n {
                let (a, b) = (&want[i], &scalar.0[i]);
                assert_eq!(a.is_some(), b.is_some(), "Gaussian {i}");
            }
            // The scalar range is the per-Gaussian backward, and zeros where inactive.
            for i in 0..n {
                if inp.active(i).is_none() {
                    let all = scalar.1[i]
                        .iter()
                        .chain(&scalar.2[i])
                        .chain(&scalar.3[i])
                        .chain(&scalar.5[i * row..(i + 1) * row]);
                    assert!(all.chain([&scalar.4[i]]).all(|&v| v.to_bits() == 0), "inactive Gaussian {i}");
                }
                if let Some((d, color)) = inp.active(i) {
                    let mut sh = vec![0.0; row];
                    let raw = backward(&g.view(), i, &cam, degree, &d, color, &mut sh);
                    assert_eq!(bits(raw.mean), bits(scalar.1[i]), "Gaussian {i}");
                    assert_eq!(
                        sh.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        scalar.5[i * row..(i + 1) * row].iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                    );
                }
            }
            for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
                let got = run(isa);
                for i in 0..n {
                    let name = format!("{} degree {degree} Gaussian {i}", isa.name());
                    match (&want[i], &got.0[i]) {
                        (None, None) => {}
                        (Some(a), Some(b)) => {
                            assert_eq!(bits(a.mean), bits(b.mean), "{name}");
                            assert_eq!(bits(a.conic), bits(b.conic), "{name}");
                            assert_eq!(bits(a.color), bits(b.color), "{name}");
                            assert_eq!(a.depth.to_bits(), b.depth.to_bits(), "{name}");
                            assert_eq!(a.opacity.to_bits(), b.opacity.to_bits(), "{name}");
                            assert_eq!((a.radius, a.pixel_box), (b.radius, b.pixel_box), "{name}");
                            assert_eq!(a.quad_max.to_bits(), b.quad_max.to_bits(), "{name}");
                        }
                        _ => panic!("{name}: culled in one build only"),
                    }
                    assert_eq!(bits(scalar.1[i]), bits(got.1[i]), "{name} mean grad");
                    assert_eq!(bits(scalar.2[i]), bits(got.2[i]), "{name} scale grad");
                    assert_eq!(bits(scalar.3[i]), bits(got.3[i]), "{name} rotation grad");
                    assert_eq!(scalar.4[i].to_bits(), got.4[i].to_bits(), "{name} opacity grad");
                    for k in i * row..(i + 1) * row {
                        assert_eq!(scalar.5[k].to_bits(), got.5[k].to_bits(), "{name} SH grad {k}");
                    }
                }
            }
        }
    }
}
