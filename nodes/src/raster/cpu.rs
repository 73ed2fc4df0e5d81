//! The CPU reference rasteriser: projection in parallel over Gaussians, tile lists sorted
//! once (bin.rs), compositing and the per-tile backward as one work item per tile (rayon
//! balances them dynamically), and a backward reduction in parallel over Gaussians that
//! sums each one's per-tile partials in fixed tile order, so results are bit-identical
//! for any thread count.

use std::mem::MaybeUninit;
use std::time::Instant;

use rayon::prelude::*;

use super::bin::{TileBins, bin_rects, depth_order, gather_front_to_back, split_lengths};
use super::composite::{
    Aligned, PAIR_GRAD_FIXED, TILE_PIXELS, TileGradIn, TileRect, TileScratch, backward_tile, forward_tile,
};
use super::consts::TILE_SIZE;
use super::prefetch::{GATHER_AHEAD, prefetch};
use super::project::{BackwardIn, Cam, Grad2d, ProjectedMut, RawGradOut, Splat2d};
use super::simd;
use super::{ApplyGrads, GaussianGrads, OutputGrads, Rasterizer, Real, RenderSettings, Rendered, lit};
use crate::camera::Camera;
use crate::splat::Gaussians;

/// Gaussians per work item of the projection and its backward (a multiple of every lane
/// count; small enough for rayon to balance two threads).
const PROJECT_CHUNK: usize = 512;

/// The CPU rasteriser (the specification other backends are tested against).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuRasterizer;

/// What forward keeps for backward.
pub struct CpuSaved<T> {
    /// Projected visible Gaussians front to back (`bin::depth_order`); `bins` index into this.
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
    /// Wall time of this forward's stages.
    pub times: ForwardTimes,
    /// Per scene Gaussian: its index in `splats`, u32::MAX when culled.
    splat_of_scene: Vec<u32>,
}

/// Wall seconds of the forward's stages (the benchmark's per-stage split).
#[derive(Clone, Copy, Debug, Default)]
pub struct ForwardTimes {
    /// Projection and SH colour of every Gaussian.
    pub project: f64,
    /// Depth sort, gather front to back and tile lists.
    pub sort: f64,
    /// Per-tile compositing, writing the images.
    pub composite: f64,
}

/// Wall seconds of the backward's stages.
#[derive(Clone, Copy, Debug, Default)]
pub struct BackwardTimes {
    /// Per-tile back-to-front walks writing per-(tile, Gaussian) partial gradients.
    pub tiles: f64,
    /// Summing each Gaussian's partials in tile order.
    pub reduce: f64,
    /// Chain rule back through the projection and SH.
    pub project: f64,
}

impl<T: Real> CpuSaved<T> {
    /// Number of (tile, Gaussian) pairs; the work measure used by the benchmark.
    pub fn pair_count(&self) -> usize {
        self.bins.ids.len()
    }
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

fn tile_rect(camera: &Camera, t: usize, tiles_x: u32) -> TileRect {
    let (tx, ty) = (t as u32 % tiles_x, t as u32 / tiles_x);
    let (x0, y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
    TileRect { x0, y0, w: TILE_SIZE.min(camera.width - x0), h: TILE_SIZE.min(camera.height - y0) }
}

/// `v` set to `value` and handed back as initialised values (per work item, while its
/// memory is in cache, instead of a pass over a whole buffer before the work).
fn init<U: Copy>(v: &mut [MaybeUninit<U>], value: U) -> &mut [U] {
    for x in v.iter_mut() {
        x.write(value);
    }
    // SAFETY: every element was just written, and MaybeUninit<U> has the layout of U.
    unsafe { &mut *(v as *mut [MaybeUninit<U>] as *mut [U]) }
}

/// Features gathered into the order of `scene_ids`.
fn gather_features<T: Real>(features: Option<(&[T], usize)>, scene_ids: &[u32]) -> Option<(Vec<T>, usize)> {
    features.map(|(f, c)| {
        let mut out = vec![T::zero(); scene_ids.len() * c];
        if c > 0 {
            out.par_chunks_mut(c).zip(scene_ids.par_iter()).for_each(|(dst, &i)| {
                dst.copy_from_slice(&f[i as usize * c..(i as usize + 1) * c]);
            });
        }
        (out, c)
    })
}

/// A row-major per-pixel buffer that tile jobs fill at the same time: tiles own disjoint
/// pixels, and each tile is handled by exactly one job.
struct PixelSink<'a, U> {
    ptr: *mut U,
    len: usize,
    width: usize,
    channels: usize,
    _buffer: std::marker::PhantomData<&'a mut [U]>,
}

// SAFETY: the sink only hands out slices of pixels the caller owns (see `row`).
unsafe impl<U: Send> Sync for PixelSink<'_, U> {}

impl<'a, U> PixelSink<'a, U> {
    fn new(buffer: &'a mut [U], width: usize, channels: usize) -> Self {
        PixelSink { ptr: buffer.as_mut_ptr(), len: buffer.len(), width, channels, _buffer: std::marker::PhantomData }
    }

    /// The values of pixels x0..x0 + w of row y.
    ///
    /// # Safety
    /// No other live slice from this sink may cover any of these pixels: only the job that
    /// owns the tile holding them may ask, and it must drop the slice before asking again.
    #[allow(clippy::mut_from_ref)]
    unsafe fn row(&self, x0: usize, y: usize, w: usize) -> &mut [U] {
        let (start, n) = ((y * self.width + x0) * self.channels, w * self.channels);
        assert!(start + n <= self.len, "pixel row outside the image");
        // SAFETY: in bounds (checked above), and exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), n) }
    }
}

/// The forward's outputs, written tile by tile.
struct ForwardSinks<'a, T> {
    color: PixelSink<'a, T>,
    alpha: PixelSink<'a, T>,
    depth: PixelSink<'a, T>,
    features: PixelSink<'a, T>,
    final_trans: PixelSink<'a, T>,
    last: PixelSink<'a, u32>,
}

impl<T: Real> ForwardSinks<'_, T> {
    /// Copies a composited tile into the images, background behind it.
    ///
    /// # Safety
    /// The caller is the only job handling the tile at `r`.
    unsafe fn store(&self, r: TileRect, sc: &TileScratch<T>, background: [T; 3]) {
        let ts = TILE_SIZE as usize;
        let ch = self.features.channels;
        let (x0, w) = (r.x0 as usize, r.w as usize);
        for ly in 0..r.h as usize {
            let y = r.y0 as usize + ly;
            // SAFETY: row y, columns x0..x0 + w belong to this tile, which only this job handles.
            let (col, al, de, fe, tr, la) = unsafe {
                (
                    self.color.row(x0, y, w),
                    self.alpha.row(x0, y, w),
                    self.depth.row(x0, y, w),
                    self.features.row(x0, y, w),
                    self.final_trans.row(x0, y, w),
                    self.last.row(x0, y, w),
                )
            };
            for lx in 0..w {
                let p = ly * ts + lx;
                let tf = sc.trans[p];
                for c in 0..3 {
                    col[lx * 3 + c] = sc.color[c * TILE_PIXELS + p] + tf * background[c];
                }
                al[lx] = T::one() - tf;
                de[lx] = sc.depth[p];
                for k in 0..ch {
                    fe[lx * ch + k] = sc.features[k * TILE_PIXELS + p];
                }
                tr[lx] = tf;
                la[lx] = sc.last[p];
            }
        }
    }
}

/// Reused per-thread buffers of the per-tile backward.
struct BackwardScratch<T> {
    tile: TileScratch<T>,
    final_trans: Aligned<T>,
    last: Aligned<u32>,
    v_color: Aligned<T>,
    v_alpha: Aligned<T>,
    v_features: Aligned<T>,
}

impl<T: Real> BackwardScratch<T> {
    fn new(channels: usize) -> Self {
        BackwardScratch {
            tile: TileScratch::new(channels),
            final_trans: Aligned::new(TILE_PIXELS, T::one()),
            last: Aligned::new(TILE_PIXELS, 0),
            v_color: Aligned::new(TILE_PIXELS * 3, T::zero()),
            v_alpha: Aligned::new(TILE_PIXELS, T::zero()),
            v_features: Aligned::new(TILE_PIXELS * channels, T::zero()),
        }
    }

    /// Loads tile `r`'s saved state and upstream gradients into tile-local, per-channel layout; pixels
    /// outside a clipped tile get transmittance 1, nothing walked and zero gradients.
    fn load(
        &mut self,
        r: TileRect,
        width: usize,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
        v_features: Option<&[T]>,
    ) {
        let ts = TILE_SIZE as usize;
        let ch = self.v_features.len() / TILE_PIXELS;
        if r.w < TILE_SIZE || r.h < TILE_SIZE {
            self.final_trans.fill(T::one());
            self.last.fill(0);
            self.v_color.fill(T::zero());
            self.v_alpha.fill(T::zero());
            self.v_features.fill(T::zero());
        }
        let w = r.w as usize;
        for ly in 0..r.h as usize {
            let (p, q) = (ly * ts, (r.y0 as usize + ly) * width + r.x0 as usize);
            self.final_trans[p..p + w].copy_from_slice(&saved.final_trans[q..q + w]);
            self.last[p..p + w].copy_from_slice(&saved.last[q..q + w]);
            for lx in 0..w {
                for c in 0..3 {
                    self.v_color[c * TILE_PIXELS + p + lx] = grads.color[(q + lx) * 3 + c];
                }
            }
            if let Some(a) = grads.alpha {
                self.v_alpha[p..p + w].copy_from_slice(&a[q..q + w]);
            }
            if let Some(f) = v_features {
                for lx in 0..w {
                    for k in 0..ch {
                        self.v_features[k * TILE_PIXELS + p + lx] = f[(q + lx) * ch + k];
                    }
                }
            }
        }
    }
}

/// Adds one (tile, Gaussian) partial-gradient record to a Gaussian's sums.
#[inline(always)]
fn add_record<T: Real>(d: &mut Grad2d<T>, features: &mut [T], rec: &[T]) {
    d.mean[0] = d.mean[0] + rec[0];
    d.mean[1] = d.mean[1] + rec[1];
    for k in 0..3 {
        d.conic[k] = d.conic[k] + rec[2 + k];
        d.color[k] = d.color[k] + rec[6 + k];
    }
    d.opacity = d.opacity + rec[5];
    for (f, &r) in features.iter_mut().zip(&rec[PAIR_GRAD_FIXED..]) {
        *f = *f + r;
    }
}

/// One splat's reduced 2D gradient beside the two things the pass back to scene order also
/// reads from the splat, on one cache line in f32 (two in f64): that pass reads them at random,
/// and reading the gradient (36 bytes, straddling lines) and the splat apart cost it two or
/// three lines.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct Reduced<T> {
    d: Grad2d<T>,
    color: [T; 3],
    radius: u32,
}

/// Per splat (the order of `splats`, which `bins` binned), the sum of its per-(tile, Gaussian)
/// records (stride PAIR_GRAD_FIXED + channels, laid out like `bins.ids`) in ascending tile
/// order, with its colour and radius (`Reduced`), and the feature sums (n x channels): the same
/// additions in the same order as one sequential pass over the pairs, so the same bits. Splat
/// order is the order the pairs were emitted in, so the reads advance through each tile's
/// records.
fn reduce_pairs<T: Real>(
    bins: &TileBins,
    splats: &[Splat2d<T>],
    pair_grads: &[T],
    channels: usize,
) -> (Vec<Reduced<T>>, Vec<T>) {
    let stride = PAIR_GRAD_FIXED + channels;
    let n = splats.len();
    let mut reduced = Vec::with_capacity(n);
    let mut feature_grads = vec![T::zero(); n * channels];
    let sum = |i: usize, out: &mut MaybeUninit<Reduced<T>>, f: &mut [T]| {
        let mut d = Grad2d::default();
        for &pos in bins.pairs_of(i) {
            let at = pos as usize * stride;
            add_record(&mut d, f, &pair_grads[at..at + stride]);
        }
        out.write(Reduced { d, color: splats[i].color, radius: splats[i].radius });
    };
    let out = &mut reduced.spare_capacity_mut()[..n];
    if channels == 0 {
        out.par_iter_mut().enumerate().for_each(|(i, r)| sum(i, r, &mut []));
    } else {
        out.par_iter_mut().zip(feature_grads.par_chunks_mut(channels)).enumerate().for_each(|(i, (r, f))| sum(i, r, f));
    }
    // SAFETY: every entry 0..n was written above.
    unsafe { reduced.set_len(n) };
    (reduced, feature_grads)
}

/// What the backward's tile and reduction stages hand to the projection backward, in scene order.
struct ScreenGrads<T> {
    g2: Vec<Grad2d<T>>,
    /// Projected colours (the projection backward needs them with the 2D gradients).
    colors: Vec<[T; 3]>,
    /// Screen radius and |dL/d(mean2d)|, for density control.
    radius: Vec<T>,
    mean2d_norm: Vec<T>,
    /// dL/d(features), n * channels.
    feat_grads: Vec<T>,
    /// Wall seconds of the tiles and of the reduction.
    tiles: f64,
    reduce: f64,
}

impl CpuRasterizer {
    /// [`Rasterizer::backward`], also returning the wall time of each stage.
    pub fn backward_timed<T: Real>(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
    ) -> (GaussianGrads<T>, BackwardTimes) {
        let screen = self.backward_screen(gaussians, camera, settings, features, saved, grads);
        let t_reduce = Instant::now();
        let cam = Cam::<T>::new(camera);
        let isa = simd::active();
        let n = gaussians.len();
        let row = gaussians.coeffs_per_channel() * 3;
        let mut params = Gaussians {
            sh_degree: gaussians.sh_degree,
            means: Vec::with_capacity(n),
            log_scales: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            opacity_logits: Vec::with_capacity(n),
            sh: Vec::with_capacity(n * row),
        };
        let inp = BackwardIn { g2: &screen.g2, colors: &screen.colors, visible: &saved.visible };
        params.sh.spare_capacity_mut()[..n * row]
            .par_chunks_mut(PROJECT_CHUNK * row)
            .zip(params.means.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(params.log_scales.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(params.rotations.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(params.opacity_logits.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .enumerate()
            .for_each(|(c, ((((sh, means), log_scales), rotations), logits))| {
                let out = RawGradOut { means, log_scales, rotations, logits, sh };
                T::project_backward_kernel(isa, &gaussians.view(), c * PROJECT_CHUNK, &cam, saved.degree, &inp, out);
            });
        // SAFETY: the chunks cover entries 0..n of every buffer, and a projection backward writes
        // every entry of its run (RawGradOut's contract; the project_lanes tests check it).
        unsafe {
            params.means.set_len(n);
            params.log_scales.set_len(n);
            params.rotations.set_len(n);
            params.opacity_logits.set_len(n);
            params.sh.set_len(n * row);
        }
        let (tiles, reduce) = (screen.tiles, screen.reduce);
        let out = Self::finish(saved, features.is_some(), params, screen);
        (out, BackwardTimes { tiles, reduce, project: t_reduce.elapsed().as_secs_f64() })
    }

    /// [`Rasterizer::backward_apply`], also returning the wall time of each stage (`project`
    /// includes `apply`). Each work item of the projection backward writes its run's gradients
    /// into a scratch run that stays in cache and hands them to `apply` at once, so the
    /// gradients never travel to memory and back, and the parameters `apply` updates are the
    /// ones the work item has just read.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_apply_timed<T: Real>(
        &self,
        gaussians: &mut Gaussians<T>,
        state: [&mut Gaussians<T>; 2],
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
        apply: &ApplyGrads<T>,
    ) -> (GaussianGrads<T>, BackwardTimes) {
        let n = gaussians.len();
        assert!(
            state.iter().all(|s| s.len() == n && s.sh_degree == gaussians.sh_degree),
            "optimiser state of another shape"
        );
        let screen = self.backward_screen(gaussians, camera, settings, features, saved, grads);
        let t_reduce = Instant::now();
        let cam = Cam::<T>::new(camera);
        let isa = simd::active();
        let degree = gaussians.sh_degree;
        let scratch = || Gaussians::<T>::zeros(degree, PROJECT_CHUNK);
        let [m, v] = state;
        let runs = gaussians.view_mut().chunks(PROJECT_CHUNK);
        let runs = runs.into_par_iter().zip(m.view_mut().chunks(PROJECT_CHUNK)).zip(v.view_mut().chunks(PROJECT_CHUNK));
        runs.enumerate().for_each_init(scratch, |run_grads, (c, ((params, m), v))| {
            let (first, len) = (c * PROJECT_CHUNK, params.len());
            let at = first..first + len;
            let inp = BackwardIn {
                g2: &screen.g2[at.clone()],
                colors: &screen.colors[at.clone()],
                visible: &saved.visible[at],
            };
            let (mut run, _) = run_grads.view_mut().split_at(len);
            // SAFETY: the projection backward writes only values (RawGradOut::put, put_zero).
            let out = unsafe { RawGradOut::over(run.reborrow()) };
            T::project_backward_kernel(isa, &params.as_ref(), 0, &cam, saved.degree, &inp, out);
            apply(first, run, params, [m, v]);
        });
        let (tiles, reduce) = (screen.tiles, screen.reduce);
        let out = Self::finish(saved, features.is_some(), Gaussians::default(), screen);
        (out, BackwardTimes { tiles, reduce, project: t_reduce.elapsed().as_secs_f64() })
    }

    /// The per-tile backward and the reduction, back in scene order.
    fn backward_screen<T: Real>(
        &self,
        gaussians: &Gaussians<T>,
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
    ) -> ScreenGrads<T> {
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
        let t_start = Instant::now();
        let bins = &saved.bins;
        let ordered_features = gather_features(features, &saved.scene_ids);
        let ordered = ordered_features.as_ref().map(|(f, c)| (&f[..], *c));
        let stride = PAIR_GRAD_FIXED + ch;
        let n_tiles = bins.offsets.len() - 1;
        let pair_len = bins.ids.len() * stride;
        let mut pair_grads: Vec<T> = Vec::with_capacity(pair_len);
        let bg: [T; 3] = settings.background.map(lit);
        let feature_grads = grads.features.filter(|_| ch > 0);
        let isa = simd::active();
        let records = &mut pair_grads.spare_capacity_mut()[..pair_len];
        split_lengths(records, (0..n_tiles).map(|t| (bins.offsets[t + 1] - bins.offsets[t]) * stride))
            .into_par_iter()
            .enumerate()
            .filter(|(t, _)| !bins.tile(*t).is_empty())
            .for_each_init(
                || BackwardScratch::<T>::new(ch),
                |bs, (t, out)| {
                    let out = init(out, T::zero());
                    let r = tile_rect(camera, t, bins.tiles_x);
                    bs.load(r, w, saved, grads, feature_grads);
                    let gin = TileGradIn {
                        final_trans: &bs.final_trans,
                        last: &bs.last,
                        v_color: &bs.v_color,
                        v_alpha: grads.alpha.map(|_| &bs.v_alpha[..]),
                        v_features: feature_grads.map(|_| &bs.v_features[..]),
                        background: bg,
                    };
                    backward_tile(isa, r, bins.tile(t), &saved.splats, ordered, &gin, &mut bs.tile, out);
                },
            );
        // SAFETY: every tile with records ran above and initialised all of them (`init`); the
        // tiles filtered out have none, so all pair_len entries are initialised.
        unsafe { pair_grads.set_len(pair_len) };
        let t_tiles = Instant::now();

        let (reduced, feat_splat) = reduce_pairs(bins, &saved.splats, &pair_grads, ch);
        drop(pair_grads);
        // Back to scene order (zero for culled Gaussians), with what else comes from the splat
        // (`Reduced`): the projected colour (the projection's backward needs it), the radius and
        // the 2D gradient's norm (density control's).
        let n = saved.splat_of_scene.len();
        let mut g2 = Vec::with_capacity(n);
        let mut colors = Vec::with_capacity(n);
        let mut radius = Vec::with_capacity(n);
        let mut mean2d_norm = Vec::with_capacity(n);
        g2.spare_capacity_mut()[..n]
            .par_chunks_mut(PROJECT_CHUNK)
            .zip(colors.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(radius.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(mean2d_norm.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .zip(saved.splat_of_scene.par_chunks(PROJECT_CHUNK))
            .for_each(|((((g2, colors), radius), norms), ids)| {
                for (k, &i) in ids.iter().enumerate() {
                    // A culled entry (u32::MAX) lies past the end, where prefetch does nothing.
                    if let Some(&ahead) = ids.get(k + GATHER_AHEAD) {
                        prefetch(&reduced, ahead as usize);
                    }
                    let (d, c, r) = if i == u32::MAX {
                        (Grad2d::default(), [T::zero(); 3], T::zero())
                    } else {
                        let s = &reduced[i as usize];
                        (s.d, s.color, lit(s.radius as f64))
                    };
                    g2[k].write(d);
                    colors[k].write(c);
                    radius[k].write(r);
                    norms[k].write(d.mean[0].hypot_fast(d.mean[1]));
                }
            });
        // SAFETY: the chunks cover entries 0..n of each buffer, and every entry was written.
        unsafe {
            g2.set_len(n);
            colors.set_len(n);
            radius.set_len(n);
            mean2d_norm.set_len(n);
        }
        let mut feat_grads = vec![T::zero(); gaussians.len() * ch];
        if ch > 0 {
            feat_grads.par_chunks_mut(ch).zip(saved.splat_of_scene.par_iter()).for_each(|(dst, &i)| {
                if i != u32::MAX {
                    dst.copy_from_slice(&feat_splat[i as usize * ch..(i as usize + 1) * ch]);
                }
            });
        }

        let t_reduce = Instant::now();
        ScreenGrads {
            g2,
            colors,
            radius,
            mean2d_norm,
            feat_grads,
            tiles: (t_tiles - t_start).as_secs_f64(),
            reduce: (t_reduce - t_tiles).as_secs_f64(),
        }
    }

    /// The gradients of a backward around its parameter gradients `params`.
    fn finish<T: Real>(
        saved: &CpuSaved<T>,
        features: bool,
        params: Gaussians<T>,
        screen: ScreenGrads<T>,
    ) -> GaussianGrads<T> {
        GaussianGrads {
            params,
            mean2d: screen.g2.par_iter().map(|d| d.mean).collect(),
            mean2d_norm: screen.mean2d_norm,
            visible: saved.visible.clone(),
            radius: screen.radius,
            features: features.then_some(screen.feat_grads),
        }
    }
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
        let t_start = Instant::now();
        let cam = Cam::<T>::new(camera);
        let degree = settings.sh_degree(gaussians.sh_degree);
        let isa = simd::active();
        let n = gaussians.len();
        let (mut projected, mut visible): (Vec<Splat2d<T>>, Vec<bool>) = (Vec::with_capacity(n), Vec::with_capacity(n));
        projected.spare_capacity_mut()[..n]
            .par_chunks_mut(PROJECT_CHUNK)
            .zip(visible.spare_capacity_mut()[..n].par_chunks_mut(PROJECT_CHUNK))
            .enumerate()
            .for_each(|(c, (splats, flags))| {
                let out = ProjectedMut::new(init(splats, Splat2d::default()), init(flags, false));
                T::project_kernel(isa, &gaussians.view(), c * PROJECT_CHUNK, &cam, degree, out);
            });
        // SAFETY: the chunks cover entries 0..n of both, each initialised by `init`.
        unsafe {
            projected.set_len(n);
            visible.set_len(n);
        }
        let t_project = Instant::now();
        let scene_ids = depth_order(&projected, &visible);
        let (splats, rects) = gather_front_to_back(&projected, &scene_ids, camera.width, camera.height);
        drop(projected);
        let mut splat_of_scene = vec![u32::MAX; gaussians.len()];
        for (i, &s) in scene_ids.iter().enumerate() {
            splat_of_scene[s as usize] = i as u32;
        }
        let bins = bin_rects(&rects, camera.width, camera.height);
        drop(rects);
        let t_sort = Instant::now();
        let ordered_features = gather_features(features, &scene_ids);
        let features = ordered_features.as_ref().map(|(f, c)| (&f[..], *c));

        let (w, h) = (camera.width as usize, camera.height as usize);
        let ch = features.map_or(0, |(_, c)| c);
        let mut color = vec![T::zero(); w * h * 3];
        let mut alpha = vec![T::zero(); w * h];
        let mut depth = vec![T::zero(); w * h];
        let mut feats = vec![T::zero(); w * h * ch];
        let mut final_trans = vec![T::one(); w * h];
        let mut last = vec![0u32; w * h];
        let sinks = ForwardSinks {
            color: PixelSink::new(&mut color, w, 3),
            alpha: PixelSink::new(&mut alpha, w, 1),
            depth: PixelSink::new(&mut depth, w, 1),
            features: PixelSink::new(&mut feats, w, ch),
            final_trans: PixelSink::new(&mut final_trans, w, 1),
            last: PixelSink::new(&mut last, w, 1),
        };
        let bg: [T; 3] = settings.background.map(lit);
        (0..bins.offsets.len() - 1).into_par_iter().for_each_init(
            || TileScratch::<T>::new(ch),
            |sc, t| {
                let r = tile_rect(camera, t, bins.tiles_x);
                forward_tile(isa, r, bins.tile(t), &splats, features, sc);
                // SAFETY: rayon hands each tile index to one call only, and tiles own disjoint pixels.
                unsafe { sinks.store(r, sc, bg) };
            },
        );
        let t_composite = Instant::now();
        let times = ForwardTimes {
            project: (t_project - t_start).as_secs_f64(),
            sort: (t_sort - t_project).as_secs_f64(),
            composite: (t_composite - t_sort).as_secs_f64(),
        };
        let rendered = Rendered {
            width: camera.width,
            height: camera.height,
            color,
            alpha,
            depth,
            features: features.map(|_| feats),
            feature_channels: ch,
        };
        (rendered, CpuSaved { splats, scene_ids, visible, bins, final_trans, last, degree, times, splat_of_scene })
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
        self.backward_timed(gaussians, camera, settings, features, saved, grads).0
    }

    fn backward_apply(
        &self,
        gaussians: &mut Gaussians<T>,
        state: [&mut Gaussians<T>; 2],
        camera: &Camera,
        settings: &RenderSettings,
        features: Option<(&[T], usize)>,
        saved: &CpuSaved<T>,
        grads: &OutputGrads<T>,
        apply: &ApplyGrads<T>,
    ) -> GaussianGrads<T> {
        self.backward_apply_timed(gaussians, state, camera, settings, features, saved, grads, apply).0
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;
    use crate::raster::scene::{SceneSpec, camera, random_gaussians};

    /// The reduction this module replaced: one sequential pass over all pairs in tile order.
    fn reduce_sequentially(saved: &CpuSaved<f32>, pair_grads: &[f32], ch: usize) -> (Vec<Grad2d<f32>>, Vec<f32>) {
        let n = saved.splats.len();
        let stride = PAIR_GRAD_FIXED + ch;
        let mut g2 = vec![Grad2d::<f32>::default(); n];
        let mut feats = vec![0.0f32; n * ch];
        for (pair, &id) in saved.bins.ids.iter().enumerate() {
            let id = id as usize;
            add_record(
                &mut g2[id],
                &mut feats[id * ch..(id + 1) * ch],
                &pair_grads[pair * stride..(pair + 1) * stride],
            );
        }
        (g2, feats)
    }

    fn bits(g: &[Grad2d<f32>]) -> Vec<u32> {
        g.iter()
            .flat_map(|d| d.mean.into_iter().chain(d.conic).chain([d.opacity]).chain(d.color))
            .map(f32::to_bits)
            .collect()
    }

    fn scene(n: usize) -> (Camera, Gaussians<f32>) {
        let cam = camera(100, 70, 80.0);
        (cam.clone(), random_gaussians(&cam, &SceneSpec::covering(&cam, n, 12.0, 2), 3).map(|v| v as f32))
    }

    #[test]
    fn parallel_reduction_has_the_bits_of_the_sequential_one() {
        let (cam, g) = scene(1500);
        let (_, saved) = CpuRasterizer.forward(&g, &cam, &RenderSettings::default(), None);
        let mut rng = Pcg64::seed_from_u64(5);
        assert!(saved.pair_count() > 2 * saved.splats.len(), "Gaussians should span several tiles");
        // Without features and with (the two branches of reduce_pairs).
        for ch in [0, 2] {
            // Values of mixed magnitude so that a different summation order would show.
            let pair_grads: Vec<f32> = (0..saved.pair_count() * (PAIR_GRAD_FIXED + ch))
                .map(|_| rng.random_range(-1.0f32..1.0) * 10f32.powi(rng.random_range(-6..4)))
                .collect();
            let (want, want_f) = reduce_sequentially(&saved, &pair_grads, ch);
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let (got, got_f) = pool.install(|| reduce_pairs(&saved.bins, &saved.splats, &pair_grads, ch));
                let got_d: Vec<Grad2d<f32>> = got.iter().map(|r| r.d).collect();
                assert_eq!(bits(&got_d), bits(&want), "{ch} channels, {threads} threads");
                for (r, s) in got.iter().zip(&saved.splats) {
                    assert!(
                        r.color == s.color && r.radius == s.radius,
                        "each splat's colour and radius beside its sum"
                    );
                }
                let fbits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(fbits(&got_f), fbits(&want_f), "{ch} channels, {threads} threads");
            }
        }
    }

    #[test]
    fn forward_and_backward_are_bit_identical_for_1_2_and_3_threads() {
        let (cam, g) = scene(2500);
        let ch = 3;
        let feats: Vec<f32> = (0..g.len() * ch).map(|i| ((i * 37) % 11) as f32 / 11.0).collect();
        let px = (cam.width * cam.height) as usize;
        let v_color: Vec<f32> = (0..px * 3).map(|i| ((i * 7919) % 13) as f32 / 13.0 - 0.5).collect();
        let v_alpha: Vec<f32> = (0..px).map(|i| ((i * 31) % 5) as f32 * 0.1 - 0.2).collect();
        let v_feat: Vec<f32> = (0..px * ch).map(|i| ((i * 17) % 7) as f32 * 0.05 - 0.15).collect();
        let s = RenderSettings { background: [0.2, 0.4, 0.6], active_sh_degree: None };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let (img, saved) = CpuRasterizer.forward(&g, &cam, &s, Some((&feats, ch)));
                let grads = OutputGrads { color: &v_color, alpha: Some(&v_alpha), features: Some(&v_feat) };
                let out = CpuRasterizer.backward(&g, &cam, &s, Some((&feats, ch)), &saved, &grads);
                let mut all: Vec<f32> = img.color.clone();
                all.extend(&img.alpha);
                all.extend(&img.depth);
                all.extend(img.features.as_ref().unwrap());
                let p = &out.params;
                all.extend(
                    p.means.iter().flatten().chain(p.log_scales.iter().flatten()).chain(p.rotations.iter().flatten()),
                );
                all.extend(
                    p.opacity_logits.iter().chain(&p.sh).chain(&out.mean2d_norm).chain(out.features.as_ref().unwrap()),
                );
                (all.into_iter().map(f32::to_bits).collect::<Vec<_>>(), saved.last)
            })
        };
        let one = run(1);
        assert!(one.1.iter().any(|&l| l > 0), "the scene should cover pixels");
        assert_eq!(run(2), one, "2 threads");
        assert_eq!(run(3), one, "3 threads");
        // Every tile-kernel build this CPU runs, end to end (the only test that switches; all
        // builds give the same bytes, so tests running meanwhile are unaffected).
        let chosen = simd::active();
        for isa in simd::Isa::ALL.into_iter().filter(|i| i.supported()) {
            simd::force(isa).unwrap();
            assert_eq!(run(2), one, "{} kernels", isa.name());
        }
        simd::force(chosen).unwrap();
    }
}
