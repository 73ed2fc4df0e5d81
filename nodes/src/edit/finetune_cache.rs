//! A rasteriser for colour-only fine-tuning that replays cached blend weights.
//!
//! With means, scales, rotations and opacities frozen, every pixel's list of
//! (Gaussian, alpha * T) and its final transmittance are the same at every step; only the
//! Gaussians' colours (SH evaluated in a fixed view direction) change. So each view is
//! rasterised once, its weights are kept (pixel-major for the forward gather and
//! Gaussian-major for the backward gather, so both run in parallel without atomics and
//! give the same bits on any thread count), and a step is two sparse products.
//! Only valid while the geometry does not move: the caller freezes it.

// Index loops read like the per-channel math they implement.
#![allow(clippy::needless_range_loop)]

use anyhow::{Result, ensure};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::raster::composite::eval_alpha;
use crate::raster::consts::{TILE_SIZE, TRANSMITTANCE_MIN};
use crate::raster::{CpuRasterizer, GaussianGrads, OutputGrads, Rasterizer, RenderSettings, Rendered, sh};
use crate::splat::Gaussians;
use crate::train::adam::zeros_like;

/// Cached weights of one view.
struct ViewCache {
    camera: Camera,
    /// Scene ids of the Gaussians that touch at least one pixel; "local" ids index this.
    gids: Vec<u32>,
    /// SH basis per local Gaussian (16 slots, the splat's degree filled).
    basis: Vec<[f32; 16]>,
    /// Pixel-major: entries of pixel p are pix_off[p]..pix_off[p + 1] (local id, weight).
    pix_off: Vec<u32>,
    pix_ids: Vec<u32>,
    pix_w: Vec<f32>,
    /// Gaussian-major: entries of local Gaussian j (pixel, weight).
    g_off: Vec<u32>,
    g_pix: Vec<u32>,
    g_w: Vec<f32>,
    final_trans: Vec<f32>,
}

impl ViewCache {
    fn bytes(&self) -> usize {
        self.pix_ids.len() * 16 + self.gids.len() * 68 + self.final_trans.len() * 8
    }
}

/// The replaying rasteriser: build it once from the frozen splat and the training cameras.
pub struct CachedColorRaster {
    views: Vec<ViewCache>,
    sh_degree: u32,
    coeffs: usize,
}

/// What forward keeps for backward: the view and each local Gaussian's colour before the clamp.
pub struct CachedSaved {
    view: usize,
    raw: Vec<[f32; 3]>,
}

fn build_view(g: &Gaussians<f32>, camera: &Camera) -> ViewCache {
    let (_, saved) = CpuRasterizer.forward(g, camera, &RenderSettings::default(), None);
    let (w, h) = (camera.width as usize, camera.height as usize);
    let tx_n = saved.bins.tiles_x as usize;
    let t_min = TRANSMITTANCE_MIN as f32;
    // Per pixel, the same walk as the compositor (bit-identical alphas, same stopping rule).
    let rows: Vec<Vec<(u32, u32, f32)>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut out = Vec::new();
            for x in 0..w {
                let p = y * w + x;
                let t = (y / TILE_SIZE as usize) * tx_n + x / TILE_SIZE as usize;
                let list = saved.bins.tile(t);
                let mut trans = 1.0f32;
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                for &id in &list[..saved.last[p] as usize] {
                    let s = &saved.splats[id as usize];
                    let [bx0, bx1, by0, by1] = s.pixel_box;
                    if (x as i32) < bx0 || (x as i32) > bx1 || (y as i32) < by0 || (y as i32) > by1 {
                        continue;
                    }
                    let Some((alpha, ..)) = eval_alpha(s, px, py) else { continue };
                    let next = trans * (1.0 - alpha);
                    if next < t_min {
                        break;
                    }
                    out.push((p as u32, saved.scene_ids[id as usize], alpha * trans));
                    trans = next;
                }
            }
            out
        })
        .collect();
    let n = g.len();
    let mut local = vec![u32::MAX; n];
    let mut gids = Vec::new();
    for &(_, gid, _) in rows.iter().flatten() {
        if local[gid as usize] == u32::MAX {
            local[gid as usize] = gids.len() as u32;
            gids.push(gid);
        }
    }
    let total: usize = rows.iter().map(Vec::len).sum();
    let mut pix_off = vec![0u32; w * h + 1];
    let mut pix_ids = Vec::with_capacity(total);
    let mut pix_w = Vec::with_capacity(total);
    let mut g_count = vec![0u32; gids.len() + 1];
    for &(p, gid, wt) in rows.iter().flatten() {
        pix_off[p as usize + 1] += 1;
        let l = local[gid as usize];
        pix_ids.push(l);
        pix_w.push(wt);
        g_count[l as usize + 1] += 1;
    }
    for p in 0..w * h {
        pix_off[p + 1] += pix_off[p];
    }
    for j in 0..gids.len() {
        g_count[j + 1] += g_count[j];
    }
    let g_off = g_count.clone();
    let mut fill = g_count;
    let mut g_pix = vec![0u32; total];
    let mut g_w = vec![0f32; total];
    for p in 0..w * h {
        for e in pix_off[p] as usize..pix_off[p + 1] as usize {
            let j = pix_ids[e] as usize;
            let at = fill[j] as usize;
            g_pix[at] = p as u32;
            g_w[at] = pix_w[e];
            fill[j] += 1;
        }
    }
    let center = camera.center().map(|v| v as f32);
    let basis = gids
        .iter()
        .map(|&gid| {
            let m = g.means[gid as usize];
            let d = [m[0] - center[0], m[1] - center[1], m[2] - center[2]];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let nrm = if len > 0.0 { d.map(|v| v / len) } else { [0.0; 3] };
            let mut b = [0.0f32; 16];
            sh::basis(g.sh_degree, nrm, &mut b);
            b
        })
        .collect();
    let final_trans = saved.final_trans;
    ViewCache { camera: camera.clone(), gids, basis, pix_off, pix_ids, pix_w, g_off, g_pix, g_w, final_trans }
}

impl CachedColorRaster {
    /// Rasterises `g` once from each camera; fails when the cache would pass `limit_bytes`.
    pub fn build(g: &Gaussians<f32>, cameras: &[&Camera], limit_bytes: usize) -> Result<Self> {
        g.check_shapes()?;
        let mut views = Vec::with_capacity(cameras.len());
        let mut bytes = 0;
        for c in cameras {
            let v = build_view(g, c);
            bytes += v.bytes();
            ensure!(
                bytes <= limit_bytes,
                "the blend-weight cache needs more than {} MB after {} of {} views",
                limit_bytes >> 20,
                views.len() + 1,
                cameras.len()
            );
            views.push(v);
        }
        Ok(CachedColorRaster { views, sh_degree: g.sh_degree, coeffs: crate::splat::sh_coeffs(g.sh_degree) })
    }

    pub fn bytes(&self) -> usize {
        self.views.iter().map(ViewCache::bytes).sum()
    }

    fn view_of(&self, camera: &Camera) -> usize {
        self.views
            .iter()
            .position(|v| v.camera == *camera)
            .expect("the cached rasteriser was asked for a camera it was not built for")
    }
}

impl Rasterizer<f32> for CachedColorRaster {
    type Saved = CachedSaved;

    fn forward(
        &self,
        g: &Gaussians<f32>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[f32], usize)>,
    ) -> (Rendered<f32>, CachedSaved) {
        assert!(features.is_none(), "the cached rasteriser renders colour only");
        assert_eq!(g.sh_degree, self.sh_degree, "the splat changed its SH degree since the cache was built");
        let vi = self.view_of(camera);
        let v = &self.views[vi];
        let degree = settings.sh_degree(g.sh_degree);
        let count = sh::sh_count(degree);
        let k_all = self.coeffs;
        let raw: Vec<[f32; 3]> = v
            .gids
            .par_iter()
            .zip(&v.basis)
            .map(|(&gid, b)| {
                let base = gid as usize * k_all * 3;
                let mut c = [0.5f32; 3];
                for (k, &bk) in b.iter().enumerate().take(count) {
                    for (ch, cc) in c.iter_mut().enumerate() {
                        *cc += bk * g.sh[base + k * 3 + ch];
                    }
                }
                c
            })
            .collect();
        let colors: Vec<[f32; 3]> = raw.iter().map(|c| c.map(|x| x.max(0.0))).collect();
        let bg = settings.background.map(|b| b as f32);
        let px = v.final_trans.len();
        let mut color = vec![0.0f32; px * 3];
        color.par_chunks_mut(3).enumerate().for_each(|(p, out)| {
            let mut acc = [0.0f32; 3];
            for e in v.pix_off[p] as usize..v.pix_off[p + 1] as usize {
                let c = &colors[v.pix_ids[e] as usize];
                let w = v.pix_w[e];
                for ch in 0..3 {
                    acc[ch] += w * c[ch];
                }
            }
            let t = v.final_trans[p];
            for ch in 0..3 {
                out[ch] = acc[ch] + t * bg[ch];
            }
        });
        let rendered = Rendered {
            width: camera.width,
            height: camera.height,
            color,
            alpha: v.final_trans.iter().map(|t| 1.0 - t).collect(),
            depth: vec![0.0; px],
            features: None,
            feature_channels: 0,
        };
        (rendered, CachedSaved { view: vi, raw })
    }

    fn backward(
        &self,
        g: &Gaussians<f32>,
        _camera: &Camera,
        settings: &RenderSettings,
        _features: Option<(&[f32], usize)>,
        saved: &CachedSaved,
        grads: &OutputGrads<f32>,
    ) -> GaussianGrads<f32> {
        let v = &self.views[saved.view];
        let degree = settings.sh_degree(g.sh_degree);
        let count = sh::sh_count(degree);
        // dL/d(colour) of each local Gaussian: its weights times the pixel gradients.
        let v_color: Vec<[f32; 3]> = (0..v.gids.len())
            .into_par_iter()
            .map(|j| {
                let mut acc = [0.0f32; 3];
                for e in v.g_off[j] as usize..v.g_off[j + 1] as usize {
                    let p = v.g_pix[e] as usize;
                    let w = v.g_w[e];
                    for ch in 0..3 {
                        acc[ch] += w * grads.color[p * 3 + ch];
                    }
                }
                acc
            })
            .collect();
        let mut params = zeros_like(g);
        let k_all = self.coeffs;
        let mut visible = vec![false; g.len()];
        for (j, &gid) in v.gids.iter().enumerate() {
            visible[gid as usize] = true;
            let raw = saved.raw[j];
            let base = gid as usize * k_all * 3;
            for k in 0..count {
                for ch in 0..3 {
                    let vr = if raw[ch] > 0.0 { v_color[j][ch] } else { 0.0 };
                    params.sh[base + k * 3 + ch] = v.basis[j][k] * vr;
                }
            }
        }
        GaussianGrads {
            params,
            mean2d_norm: vec![0.0; g.len()],
            mean2d: vec![[0.0; 2]; g.len()],
            visible,
            radius: vec![0.0; g.len()],
            features: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::scene::{SceneSpec, camera, random_gaussians};

    #[test]
    fn replayed_weights_match_the_full_rasteriser() {
        let cam = camera(72, 56, 60.0);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 400, 6.0, 2), 3).map(|v| v as f32);
        let cache = CachedColorRaster::build(&g, &[&cam], usize::MAX).unwrap();
        let rs = RenderSettings { background: [0.2, 0.5, 0.9], active_sh_degree: None };
        let (full, full_saved) = CpuRasterizer.forward(&g, &cam, &rs, None);
        let (fast, fast_saved) = cache.forward(&g, &cam, &rs, None);
        let max_diff = full.color.iter().zip(&fast.color).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max_diff < 1e-5, "colour differs by {max_diff}");
        // An arbitrary upstream gradient: the SH gradients agree.
        let up: Vec<f32> = (0..full.color.len()).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let og = OutputGrads { color: &up, alpha: None, features: None };
        let a = CpuRasterizer.backward(&g, &cam, &rs, None, &full_saved, &og);
        let b = cache.backward(&g, &cam, &rs, None, &fast_saved, &og);
        let scale = a.params.sh.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        let diff = a.params.sh.iter().zip(&b.params.sh).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(scale > 0.0 && diff < 1e-4 * scale, "SH gradients differ by {diff} (scale {scale})");
        // A lower active degree evaluates fewer bands in both.
        let rs0 = RenderSettings { active_sh_degree: Some(0), ..rs };
        let (full0, _) = CpuRasterizer.forward(&g, &cam, &rs0, None);
        let (fast0, _) = cache.forward(&g, &cam, &rs0, None);
        let d0 = full0.color.iter().zip(&fast0.color).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(d0 < 1e-5, "{d0}");
        // A cache over its limit is refused.
        assert!(CachedColorRaster::build(&g, &[&cam], 1000).is_err());
    }
}
