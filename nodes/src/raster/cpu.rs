//! The CPU reference rasteriser: projection in parallel over Gaussians, tile binning,
//! compositing in parallel over rows of tiles, and a backward pass whose reduction
//! runs in a fixed order so results are bit-identical run to run.

use rayon::prelude::*;

use super::bin::{TileBins, bin, spatial_order};
use super::composite::{PAIR_GRAD_FIXED, TILE_PIXELS, TileGradIn, TileRect, TileScratch, backward_tile, forward_tile};
use super::consts::TILE_SIZE;
use super::project::{Cam, Grad2d, Splat2d, backward as project_backward, project};
use super::{GaussianGrads, OutputGrads, Rasterizer, Real, RenderSettings, Rendered, lit};
use crate::camera::Camera;
use crate::splat::Gaussians;

/// The CPU rasteriser (the specification other backends are tested against).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuRasterizer;

/// What forward keeps for backward.
pub struct CpuSaved<T> {
    /// Projected visible Gaussians in spatial order; `bins` index into this.
    pub splats: Vec<Splat2d<T>>,
    /// Scene index of each entry of `splats`.
    pub scene_ids: Vec<u32>,
    /// Per scene Gaussian: survived culling.
    pub visible: Vec<bool>,
    pub bins: TileBins,
    /// Final transmittance per pixel (h*w).
    pub final_trans: Vec<T>,
    /// Per pixel, how many entries of its tile list were walked up to the last contributor.
    pub last: Vec<u32>,
    pub degree: u32,
}

impl<T: Real> CpuSaved<T> {
    /// Number of (tile, Gaussian) pairs; the work measure used by the benchmark.
    pub fn pair_count(&self) -> usize {
        self.bins.ids.len()
    }
}

fn active_degree<T>(g: &Gaussians<T>, s: &RenderSettings) -> u32 {
    s.active_sh_degree.map_or(g.sh_degree, |d| d.min(g.sh_degree))
}

fn check_inputs<T>(g: &Gaussians<T>, camera: &Camera, features: Option<(&[T], usize)>) {
    if let Err(e) = g.check_shapes() {
        panic!("rasteriser given inconsistent Gaussians: {e}");
    }
    if let Some((f, ch)) = features {
        assert_eq!(f.len(), g.len() * ch, "features: {} values for {} Gaussians x {ch} channels", f.len(), g.len());
    }
    assert!(camera.width > 0 && camera.height > 0, "camera has an empty image");
}

fn tile_rect(camera: &Camera, tx: u32, ty: u32) -> TileRect {
    let (x0, y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
    TileRect { x0, y0, w: TILE_SIZE.min(camera.width - x0), h: TILE_SIZE.min(camera.height - y0) }
}

/// Splits `v` into consecutive chunks of the given lengths.
fn split_lengths<U>(mut v: &mut [U], lengths: impl Iterator<Item = usize>) -> Vec<&mut [U]> {
    let mut out = Vec::new();
    for n in lengths {
        let (head, tail) = v.split_at_mut(n);
        out.push(head);
        v = tail;
    }
    out
}

impl<T: Real> Rasterizer<T> for CpuRasterizer {
    type Saved = CpuSaved<T>;

    fn forward(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
    ) -> (Rendered<T>, CpuSaved<T>) {
        check_inputs(gaussians, camera, features);
        let cam = Cam::<T>::new(camera);
        let degree = active_degree(gaussians, settings);
        let projected: Vec<Option<Splat2d<T>>> =
            (0..gaussians.len()).into_par_iter().map(|i| project(gaussians, i, &cam, degree)).collect();
        let visible: Vec<bool> = projected.iter().map(Option::is_some).collect();
        let scene_ids = spatial_order(&projected, camera.width, camera.height);
        let splats: Vec<Splat2d<T>> = scene_ids.iter().map(|&i| projected[i as usize].unwrap_or_default()).collect();
        drop(projected);
        let bins = bin(&splats, &scene_ids, camera.width, camera.height);
        // Features gathered into the same order as `splats`.
        let ordered_features: Option<(Vec<T>, usize)> = features.map(|(f, c)| {
            (scene_ids.iter().flat_map(|&i| f[i as usize * c..(i as usize + 1) * c].iter().copied()).collect(), c)
        });
        let features = ordered_features.as_ref().map(|(f, c)| (&f[..], *c));

        let (w, h) = (camera.width as usize, camera.height as usize);
        let ch = features.map_or(0, |(_, c)| c);
        let ts = TILE_SIZE as usize;
        let mut color = vec![T::zero(); w * h * 3];
        let mut alpha = vec![T::zero(); w * h];
        let mut depth = vec![T::zero(); w * h];
        let mut feats = vec![T::zero(); w * h * ch];
        let mut final_trans = vec![T::one(); w * h];
        let mut last = vec![0u32; w * h];
        let band_rows = |b: usize| ts.min(h - b * ts);
        let bands = bins.tiles_y as usize;
        let rows = || (0..bands).map(band_rows);
        let jobs: Vec<_> = split_lengths(&mut color, rows().map(|r| r * w * 3))
            .into_iter()
            .zip(split_lengths(&mut alpha, rows().map(|r| r * w)))
            .zip(split_lengths(&mut depth, rows().map(|r| r * w)))
            .zip(split_lengths(&mut feats, rows().map(|r| r * w * ch)))
            .zip(split_lengths(&mut final_trans, rows().map(|r| r * w)))
            .zip(split_lengths(&mut last, rows().map(|r| r * w)))
            .enumerate()
            .collect();
        let bg: [T; 3] = settings.background.map(lit);
        jobs.into_par_iter().for_each(|(ty, (((((col, al), de), fe), tr), la))| {
            let mut sc = TileScratch::<T>::new(ch);
            for tx in 0..bins.tiles_x {
                let r = tile_rect(camera, tx, ty as u32);
                let t = ty * bins.tiles_x as usize + tx as usize;
                forward_tile(r, bins.tile(t), &splats, features, &mut sc);
                for ly in 0..r.h as usize {
                    for lx in 0..r.w as usize {
                        let p = ly * ts + lx;
                        let q = ly * w + r.x0 as usize + lx;
                        let tf = sc.trans[p];
                        for c in 0..3 {
                            col[q * 3 + c] = sc.color[p * 3 + c] + tf * bg[c];
                        }
                        al[q] = T::one() - tf;
                        de[q] = sc.depth[p];
                        fe[q * ch..(q + 1) * ch].copy_from_slice(&sc.features[p * ch..(p + 1) * ch]);
                        tr[q] = tf;
                        la[q] = sc.last[p];
                    }
                }
            }
        });
        let rendered = Rendered {
            width: camera.width,
            height: camera.height,
            color,
            alpha,
            depth,
            features: features.map(|_| feats),
            feature_channels: ch,
        };
        (rendered, CpuSaved { splats, scene_ids, visible, bins, final_trans, last, degree })
    }

    fn backward(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
    ) -> GaussianGrads<T> {
        check_inputs(gaussians, camera, features);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let ch = features.map_or(0, |(_, c)| c);
        assert_eq!(grads.color.len(), w * h * 3, "colour gradient has the wrong size");
        if let Some(a) = grads.alpha {
            assert_eq!(a.len(), w * h, "alpha gradient has the wrong size");
        }
        if let Some(f) = grads.features {
            assert_eq!(f.len(), w * h * ch, "feature gradient has the wrong size");
        }
        let cam = Cam::<T>::new(camera);
        let bins = &saved.bins;
        let ordered_features: Option<(Vec<T>, usize)> = features.map(|(f, c)| {
            let ids = &saved.scene_ids;
            (ids.iter().flat_map(|&i| f[i as usize * c..(i as usize + 1) * c].iter().copied()).collect(), c)
        });
        let ordered = ordered_features.as_ref().map(|(f, c)| (&f[..], *c));
        let ts = TILE_SIZE as usize;
        let stride = PAIR_GRAD_FIXED + ch;
        let mut pair_grads = vec![T::zero(); bins.ids.len() * stride];
        let tx_n = bins.tiles_x as usize;
        let band_pairs = |b: usize| bins.offsets[(b + 1) * tx_n] - bins.offsets[b * tx_n];
        let jobs: Vec<_> = split_lengths(&mut pair_grads, (0..bins.tiles_y as usize).map(|b| band_pairs(b) * stride))
            .into_iter()
            .enumerate()
            .collect();
        let bg: [T; 3] = settings.background.map(lit);
        let feature_grads = grads.features.filter(|_| ch > 0);
        jobs.into_par_iter().for_each(|(ty, out)| {
            let mut sc = TileScratch::<T>::new(ch);
            let mut final_trans = vec![T::one(); TILE_PIXELS];
            let mut last = vec![0u32; TILE_PIXELS];
            let mut v_color = vec![T::zero(); TILE_PIXELS * 3];
            let mut v_alpha = [T::zero(); TILE_PIXELS];
            let mut v_feat = vec![T::zero(); TILE_PIXELS * ch];
            let band_start = bins.offsets[ty * tx_n];
            for tx in 0..bins.tiles_x {
                let r = tile_rect(camera, tx, ty as u32);
                let t = ty * tx_n + tx as usize;
                final_trans.fill(T::one());
                last.fill(0);
                for ly in 0..r.h as usize {
                    for lx in 0..r.w as usize {
                        let p = ly * ts + lx;
                        let q = (r.y0 as usize + ly) * w + r.x0 as usize + lx;
                        final_trans[p] = saved.final_trans[q];
                        last[p] = saved.last[q];
                        v_color[p * 3..p * 3 + 3].copy_from_slice(&grads.color[q * 3..q * 3 + 3]);
                        if let Some(a) = grads.alpha {
                            v_alpha[p] = a[q];
                        }
                        if let Some(f) = feature_grads {
                            v_feat[p * ch..(p + 1) * ch].copy_from_slice(&f[q * ch..(q + 1) * ch]);
                        }
                    }
                }
                let gin = TileGradIn {
                    final_trans: &final_trans,
                    last: &last,
                    v_color: &v_color,
                    v_alpha: grads.alpha.map(|_| &v_alpha[..]),
                    v_features: feature_grads.map(|_| &v_feat[..]),
                    background: bg,
                };
                let lo = (bins.offsets[t] - band_start) * stride;
                let hi = (bins.offsets[t + 1] - band_start) * stride;
                backward_tile(r, bins.tile(t), &saved.splats, ordered, &gin, &mut sc, &mut out[lo..hi]);
            }
        });

        // Fixed-order reduction: pairs in tile order, each tile front to back.
        let n = gaussians.len();
        let mut g2 = vec![Grad2d::<T>::default(); n];
        let mut feat_grads = vec![T::zero(); n * ch];
        for (pair, &id) in bins.ids.iter().enumerate() {
            let rec = &pair_grads[pair * stride..(pair + 1) * stride];
            let id = saved.scene_ids[id as usize];
            let d = &mut g2[id as usize];
            d.mean[0] = d.mean[0] + rec[0];
            d.mean[1] = d.mean[1] + rec[1];
            for k in 0..3 {
                d.conic[k] = d.conic[k] + rec[2 + k];
                d.color[k] = d.color[k] + rec[6 + k];
            }
            d.opacity = d.opacity + rec[5];
            let fg = &mut feat_grads[id as usize * ch..(id as usize + 1) * ch];
            for k in 0..ch {
                fg[k] = fg[k] + rec[PAIR_GRAD_FIXED + k];
            }
        }

        let k_all = gaussians.coeffs_per_channel();
        let mut out = GaussianGrads {
            params: Gaussians {
                sh_degree: gaussians.sh_degree,
                means: vec![[T::zero(); 3]; n],
                log_scales: vec![[T::zero(); 3]; n],
                rotations: vec![[T::zero(); 4]; n],
                opacity_logits: vec![T::zero(); n],
                sh: vec![T::zero(); n * k_all * 3],
            },
            mean2d_norm: g2.iter().map(|d| d.mean[0].hypot(d.mean[1])).collect(),
            mean2d: g2.iter().map(|d| d.mean).collect(),
            visible: saved.visible.clone(),
            radius: {
                let mut r = vec![T::zero(); n];
                for (s, &i) in saved.splats.iter().zip(&saved.scene_ids) {
                    r[i as usize] = lit(s.radius as f64);
                }
                r
            },
            features: features.map(|_| feat_grads),
        };
        let p = &mut out.params;
        p.sh.par_chunks_mut(k_all * 3)
            .zip(p.means.par_iter_mut())
            .zip(p.log_scales.par_iter_mut())
            .zip(p.rotations.par_iter_mut())
            .zip(p.opacity_logits.par_iter_mut())
            .enumerate()
            .for_each(|(i, ((((sh, mean), log_scale), rotation), logit))| {
                if !saved.visible[i] {
                    return;
                }
                let raw = project_backward(gaussians, i, &cam, saved.degree, &g2[i], sh);
                *mean = raw.mean;
                *log_scale = raw.log_scale;
                *rotation = raw.rotation;
                *logit = raw.opacity_logit;
            });
        out
    }
}
