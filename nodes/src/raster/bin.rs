//! Tile binning: for each 16x16 tile, the Gaussians whose screen radius box
//! overlaps it, sorted front to back by camera depth (ties by index).

use rayon::prelude::*;

use super::Real;
use super::consts::TILE_SIZE;
use super::project::Splat2d;

/// Per-tile Gaussian lists in one flat array; tile t owns `ids[offsets[t]..offsets[t + 1]]`.
#[derive(Clone, Debug, Default)]
pub struct TileBins {
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub offsets: Vec<usize>,
    pub ids: Vec<u32>,
}

impl TileBins {
    pub fn tile(&self, t: usize) -> &[u32] {
        &self.ids[self.offsets[t]..self.offsets[t + 1]]
    }
}

/// Tile range [x0, x1) x [y0, y1) covered by a splat's radius box (gsplat's rule).
pub fn tile_rect<T: Real>(s: &Splat2d<T>, tiles_x: u32, tiles_y: u32) -> [u32; 4] {
    let ts = TILE_SIZE as f64;
    let (mx, my) = (s.mean[0].to_f64().unwrap_or(f64::NAN), s.mean[1].to_f64().unwrap_or(f64::NAN));
    let r = s.radius as f64;
    let clampi = |v: f64, hi: u32| {
        if v.is_nan() { 0 } else { v.clamp(0.0, hi as f64) as u32 }
    };
    [
        clampi(((mx - r) / ts).floor(), tiles_x),
        clampi(((mx + r) / ts).ceil(), tiles_x),
        clampi(((my - r) / ts).floor(), tiles_y),
        clampi(((my + r) / ts).ceil(), tiles_y),
    ]
}

/// Bins `splats` (all visible); `orig_ids[i]` is splat i's index in the scene, the depth tie-break.
pub fn bin<T: Real>(splats: &[Splat2d<T>], orig_ids: &[u32], width: u32, height: u32) -> TileBins {
    let tiles_x = width.div_ceil(TILE_SIZE);
    let tiles_y = height.div_ceil(TILE_SIZE);
    let n_tiles = (tiles_x * tiles_y) as usize;
    let rects: Vec<[u32; 4]> = splats.par_iter().map(|s| tile_rect(s, tiles_x, tiles_y)).collect();
    let mut offsets = vec![0usize; n_tiles + 1];
    for r in &rects {
        for ty in r[2]..r[3] {
            for tx in r[0]..r[1] {
                offsets[(ty * tiles_x + tx) as usize + 1] += 1;
            }
        }
    }
    for t in 0..n_tiles {
        offsets[t + 1] += offsets[t];
    }
    let mut cursor = offsets.clone();
    let mut ids = vec![0u32; offsets[n_tiles]];
    for (i, r) in rects.iter().enumerate() {
        for ty in r[2]..r[3] {
            for tx in r[0]..r[1] {
                let t = (ty * tiles_x + tx) as usize;
                ids[cursor[t]] = i as u32;
                cursor[t] += 1;
            }
        }
    }
    // Split the flat array into per-tile slices and sort each by (depth, index).
    let mut slices: Vec<&mut [u32]> = Vec::with_capacity(n_tiles);
    let mut rest: &mut [u32] = &mut ids;
    for t in 0..n_tiles {
        let (head, tail) = rest.split_at_mut(offsets[t + 1] - offsets[t]);
        slices.push(head);
        rest = tail;
    }
    slices.into_par_iter().for_each(|list| {
        list.sort_unstable_by(|&a, &b| {
            let (da, db) = (splats[a as usize].depth, splats[b as usize].depth);
            da.partial_cmp(&db)
                .unwrap_or(std::cmp::Ordering::Equal)
                .then(orig_ids[a as usize].cmp(&orig_ids[b as usize]))
        })
    });
    TileBins { tiles_x, tiles_y, offsets, ids }
}

/// Visible Gaussians in the order of the tile holding their centre (then by index): tile
/// lists then read a small region of the splat array instead of all of it (cache locality).
/// Returns the scene indices in that order.
pub fn spatial_order<T: Real>(projected: &[Option<Splat2d<T>>], width: u32, height: u32) -> Vec<u32> {
    let tiles_x = width.div_ceil(TILE_SIZE);
    let tiles_y = height.div_ceil(TILE_SIZE);
    let ts = TILE_SIZE as f64;
    let key = |s: &Splat2d<T>| {
        let tx = (s.mean[0].to_f64().unwrap_or(0.0) / ts).floor().clamp(0.0, (tiles_x - 1) as f64) as usize;
        let ty = (s.mean[1].to_f64().unwrap_or(0.0) / ts).floor().clamp(0.0, (tiles_y - 1) as f64) as usize;
        ty * tiles_x as usize + tx
    };
    let keys: Vec<usize> = projected.par_iter().map(|p| p.as_ref().map_or(usize::MAX, key)).collect();
    let n_tiles = (tiles_x * tiles_y) as usize;
    let mut start = vec![0usize; n_tiles + 1];
    for &k in keys.iter().filter(|&&k| k != usize::MAX) {
        start[k + 1] += 1;
    }
    for t in 0..n_tiles {
        start[t + 1] += start[t];
    }
    let mut order = vec![0u32; start[n_tiles]];
    for (i, &k) in keys.iter().enumerate() {
        if k != usize::MAX {
            order[start[k]] = i as u32;
            start[k] += 1;
        }
    }
    order
}
