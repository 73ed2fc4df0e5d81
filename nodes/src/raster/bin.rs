//! Tile binning, sorted once. The visible splats are radix-sorted front to back on an
//! order-preserving integer image of their depth (ties by scene index) and stored in that
//! order; then every (tile, splat) overlap is placed by a stable counting sort on the tile id.
//! Together that is one LSD radix sort of the (tile, depth, index) key, as GPU rasterisers do,
//! except that the depth digits are sorted before the splats are duplicated per tile (fewer
//! items per pass): tile lists come out sorted and no per-tile sort runs. Counting and filling
//! run in parallel over chunks of items; a stable sort has exactly one answer, so nothing
//! depends on the thread count.
//!
//! Storing the splats front to back (rather than grouped by screen region) costs no sort of
//! its own, makes every tile list ascend through the splat array, and lets the backward's
//! reduction walk the splats in the order their pairs were emitted.

use rayon::prelude::*;

use super::consts::TILE_SIZE;
use super::fastmath::{ceil_f64, floor_f64};
use super::prefetch::{GATHER_AHEAD, prefetch};
use super::project::Splat2d;
use super::{Real, simd};

/// Per-tile lists of splat indices in one flat array; tile t owns
/// `ids[offsets[t]..offsets[t + 1]]`, ascending (front to back). Also the transpose the
/// backward reduction needs: where each splat's pairs sit.
#[derive(Clone, Debug, Default)]
pub struct TileBins {
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub offsets: Vec<usize>,
    pub ids: Vec<u32>,
    /// Splat i's pair positions are `pair_pos[pair_offsets[i]..pair_offsets[i + 1]]`.
    pair_offsets: Vec<usize>,
    /// Positions in `ids` of each splat's pairs, in ascending tile order.
    pair_pos: Vec<u32>,
}

impl TileBins {
    pub fn tile(&self, t: usize) -> &[u32] {
        &self.ids[self.offsets[t]..self.offsets[t + 1]]
    }

    /// Positions in `ids` of splat `splat`'s (tile, splat) pairs, tiles ascending.
    pub fn pairs_of(&self, splat: usize) -> &[u32] {
        &self.pair_pos[self.pair_offsets[splat]..self.pair_offsets[splat + 1]]
    }
}

/// Tile range [x0, x1) x [y0, y1) of a splat: the tiles its radius box (gsplat's rule) covers,
/// less those its pixel box (alpha >= 1/255) misses, where it could add nothing (12% of a
/// random scene's pairs, 17% of a trained lego's). Empty for an empty pixel box.
#[inline(always)]
pub fn tile_rect<T: Real>(s: &Splat2d<T>, tiles_x: u32, tiles_y: u32) -> [u32; 4] {
    let r = radius_tile_rect(s, tiles_x, tiles_y);
    let [bx0, bx1, by0, by1] = s.pixel_box;
    if bx0 > bx1 || by0 > by1 {
        return [0; 4];
    }
    let (px, py) = (tile_span(bx0, bx1, tiles_x), tile_span(by0, by1, tiles_y));
    let (x0, y0) = (r[0].max(px[0]), r[2].max(py[0]));
    [x0, r[1].min(px[1]).max(x0), y0, r[3].min(py[1]).max(y0)]
}

/// `out[k] = tile_rect(&splats[k], ..)` for every k: the scalar path of `Real::tile_rects_kernel`
/// (bin_x86.rs computes the same four splats at a time).
pub fn tile_rects_scalar<T: Real>(
    splats: &[Splat2d<T>],
    tiles_x: u32,
    tiles_y: u32,
    out: &mut [std::mem::MaybeUninit<[u32; 4]>],
) {
    assert_eq!(splats.len(), out.len(), "one rectangle per splat");
    for (dst, s) in out.iter_mut().zip(splats) {
        dst.write(tile_rect(s, tiles_x, tiles_y));
    }
}

/// Tiles [first, last + 1) holding pixels lo..=hi, clamped to 0..=n: floor division by the
/// tile size as an arithmetic shift. (As `div_euclid` in a closure it was left out of line with
/// the divisor an argument: four `idiv`s per splat; without them a late lego step's gather on
/// one thread went from 7.0 to 6.4 ms.)
#[inline(always)]
fn tile_span(lo: i32, hi: i32, n: u32) -> [u32; 2] {
    const SHIFT: u32 = TILE_SIZE.trailing_zeros();
    const _: () = assert!(TILE_SIZE.is_power_of_two());
    [(lo >> SHIFT).clamp(0, n as i32) as u32, ((hi >> SHIFT) + 1).clamp(0, n as i32) as u32]
}

/// The tiles of a splat's radius box, [floor((m - r) / 16), ceil((m + r) / 16)) per axis.
#[inline(always)]
pub fn radius_tile_rect<T: Real>(s: &Splat2d<T>, tiles_x: u32, tiles_y: u32) -> [u32; 4] {
    // Times 1/16 is division by 16 exactly (a power of two), without a division.
    const PER_TILE: f64 = 1.0 / TILE_SIZE as f64;
    let (mx, my) = (s.mean[0].to_f64().unwrap_or(f64::NAN), s.mean[1].to_f64().unwrap_or(f64::NAN));
    let r = s.radius as f64;
    let clampi = |v: f64, hi: u32| {
        if v.is_nan() { 0 } else { v.clamp(0.0, hi as f64) as u32 }
    };
    [
        clampi(floor_f64((mx - r) * PER_TILE), tiles_x),
        clampi(ceil_f64((mx + r) * PER_TILE), tiles_x),
        clampi(floor_f64((my - r) * PER_TILE), tiles_y),
        clampi(ceil_f64((my + r) * PER_TILE), tiles_y),
    ]
}

/// Unsigned integer whose order is the float order of `d` (-0 and +0 map together).
pub fn depth_key(d: f64) -> u64 {
    let bits = (d + 0.0).to_bits();
    if bits >> 63 == 1 { !bits } else { bits | 1 << 63 }
}

/// [`depth_key`] in 32 bits for an f32 depth: the same order and the same ties as
/// `depth_key(d as f64)`. Widening is exact and monotone; `+ 0.0` merges the zeros and quiets a
/// signalling NaN as the widening does, so NaNs tie and order as their f64 images do. An f32
/// key always fits the packed sort of [`depth_order`], where the f64 key of depths on both sides
/// of 2.0 varies in 34 bits (every exponent bit flips) and took the general sort.
pub fn depth_key_f32(d: f32) -> u32 {
    let bits = (d + 0.0).to_bits();
    if bits >> 31 == 1 { !bits } else { bits | 1 << 31 }
}

/// Scene indices of the `visible` entries of `projected` (scene order), front to back: by
/// depth, ties by scene index. Gathered in this order, the splats are what [`bin`] takes.
pub fn depth_order<T: Real>(projected: &[Splat2d<T>], visible: &[bool]) -> Vec<u32> {
    assert_eq!(projected.len(), visible.len(), "one visibility flag per splat");
    assert!(projected.len() <= u32::MAX as usize, "more than 2^32 splats to sort");
    // Compacted per chunk, with the depth keys and their OR and AND (the bits where keys differ
    // are OR & !AND), then packed: an unindexed parallel collect (filter_map, unzip) took 1.4 ms
    // of a lego view here, compacting per chunk and concatenating about 0.9.
    const CHUNK: usize = 4096;
    let chunks: Vec<VisibleKeys> = visible
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, flags)| {
            let mut out = VisibleKeys { ids: Vec::new(), keys: Vec::new(), any: 0, all: u64::MAX };
            for (k, _) in flags.iter().enumerate().filter(|&(_, &v)| v) {
                let i = c * CHUNK + k;
                let key = projected[i].depth.depth_sort_key();
                (out.any, out.all) = (out.any | key, out.all & key);
                out.ids.push(i as u32);
                out.keys.push(key);
            }
            out
        })
        .collect();
    let varying = chunks.iter().fold(0, |a, c| a | c.any) & !chunks.iter().fold(u64::MAX, |a, c| a & c.all);
    let low = varying.trailing_zeros().min(63);
    let span = if varying == 0 { 0 } else { 64 - varying.leading_zeros() - low };
    if span > 32 {
        let ids: Vec<u32> = chunks.iter().flat_map(|c| c.ids.iter().copied()).collect();
        let keys: Vec<u64> = chunks.iter().flat_map(|c| c.keys.iter().copied()).collect();
        return front_to_back(&keys, &ids, |&i| i);
    }
    // The key bits that vary (at most 32 here, always for f32 keys) in the high half, the scene
    // index in the low. The indices ascend and the radix sort is stable, so equal keys keep
    // scene order, the tie-break, without a sort of their own.
    let n = chunks.iter().map(|c| c.ids.len()).sum();
    let mut packed: Vec<u64> = Vec::with_capacity(n);
    let pieces = split_lengths(&mut packed.spare_capacity_mut()[..n], chunks.iter().map(|c| c.ids.len()));
    pieces.into_par_iter().zip(&chunks).for_each(|(dst, c)| {
        for (d, (&i, &k)) in dst.iter_mut().zip(c.ids.iter().zip(&c.keys)) {
            d.write(((k >> low) & 0xffff_ffff) << 32 | i as u64);
        }
    });
    // SAFETY: the pieces cover entries 0..n, and every entry was written.
    unsafe { packed.set_len(n) };
    radix_sort_by(packed, |p| p >> 32, (varying >> low) & 0xffff_ffff).into_par_iter().map(|p| p as u32).collect()
}

/// One chunk's visible scene indices (ascending), their depth keys, and the keys' OR and AND.
struct VisibleKeys {
    ids: Vec<u32>,
    keys: Vec<u64>,
    any: u64,
    all: u64,
}

/// Bins `splats` (all visible), which lie front to back as [`depth_order`] orders them: each
/// tile list keeps their order, which is (depth, scene index), the order of the former
/// per-tile sort.
pub fn bin<T: Real>(splats: &[Splat2d<T>], width: u32, height: u32) -> TileBins {
    let (tiles_x, tiles_y) = tile_grid(width, height);
    let rects: Vec<[u32; 4]> = splats.par_iter().map(|s| tile_rect(s, tiles_x, tiles_y)).collect();
    bin_rects(&rects, width, height)
}

/// [`bin`] from the splats' [`tile_rect`]s.
pub fn bin_rects(rects: &[[u32; 4]], width: u32, height: u32) -> TileBins {
    let (tiles_x, tiles_y) = tile_grid(width, height);
    let placed = bucket_sort(rects, tiles_x, (tiles_x * tiles_y) as usize);
    TileBins {
        tiles_x,
        tiles_y,
        offsets: placed.offsets,
        ids: placed.values,
        pair_offsets: placed.item_offsets,
        pair_pos: placed.positions,
    }
}

fn tile_grid(width: u32, height: u32) -> (u32, u32) {
    (width.div_ceil(TILE_SIZE), height.div_ceil(TILE_SIZE))
}

/// Splats per block of [`gather_front_to_back`].
const GATHER_BLOCK: usize = 256;

/// The splats `projected[order[k]]` (`order` from [`depth_order`]) and their [`tile_rect`]s,
/// ready for [`bin_rects`]. Block by block: a block's scattered loads go out together (a
/// gather whose loop also computed the rectangle ran 4 ms slower on a lego view: fewer loads
/// in flight), then its rectangles are computed while it is in cache (a pass of their own
/// over the gathered array took 1.8 ms), four at a time in SIMD where the CPU has it
/// (bin_x86.rs: a late lego step's gather 4.2 -> 1.7 to 2.0 ms on two threads).
pub fn gather_front_to_back<T: Real>(
    projected: &[Splat2d<T>],
    order: &[u32],
    width: u32,
    height: u32,
) -> (Vec<Splat2d<T>>, Vec<[u32; 4]>) {
    let (tiles_x, tiles_y) = tile_grid(width, height);
    let n = order.len();
    let isa = simd::active();
    let (mut splats, mut rects) = (Vec::with_capacity(n), Vec::with_capacity(n));
    splats.spare_capacity_mut()[..n]
        .par_chunks_mut(GATHER_BLOCK)
        .zip(rects.spare_capacity_mut()[..n].par_chunks_mut(GATHER_BLOCK))
        .zip(order.par_chunks(GATHER_BLOCK))
        .for_each(|((splats, rects), ids)| {
            for (k, (dst, &i)) in splats.iter_mut().zip(ids).enumerate() {
                if let Some(&ahead) = ids.get(k + GATHER_AHEAD) {
                    prefetch(projected, ahead as usize);
                }
                dst.write(projected[i as usize]);
            }
            // SAFETY: the loop above wrote every splat of this block.
            let splats = unsafe { splats.assume_init_ref() };
            T::tile_rects_kernel(isa, splats, tiles_x, tiles_y, rects);
        });
    // SAFETY: the blocks cover entries 0..n of both, and every entry was written.
    unsafe {
        splats.set_len(n);
        rects.set_len(n);
    }
    (splats, rects)
}

/// `items` ordered by (depth key, tie): a stable radix sort of (key, slice position) on the
/// keys' varying bits (equal keys keep slice order), then each run of equal keys is sorted by
/// its ties (runs are rare and short, and this keeps the scene-index tie-break without sorting
/// on it), then one gather. The general sort: [`depth_order`] packs keys that vary in at most
/// 32 bits with the scene index itself and comes here only for wider f64 keys.
pub fn front_to_back<V: Copy + Send + Sync>(depths: &[u64], items: &[V], tie: impl Fn(&V) -> u32 + Sync) -> Vec<V> {
    assert_eq!(depths.len(), items.len(), "one depth per item");
    assert!(items.len() <= u32::MAX as usize, "more than 2^32 items to sort");
    let varying = depths.first().map_or(0, |&k0| depths.par_iter().map(|&k| k ^ k0).reduce(|| 0, |a, b| a | b));
    let keyed: Vec<(u64, u32)> = depths.par_iter().enumerate().map(|(i, &d)| (d, i as u32)).collect();
    let (mut order, keys): (Vec<u32>, Vec<u64>) =
        radix_sort_by(keyed, |(d, _)| d, varying).into_par_iter().map(|(d, i)| (i, d)).unzip();
    let mut at = 0;
    for run in keys.chunk_by(|a, b| a == b) {
        if run.len() > 1 {
            order[at..at + run.len()].sort_by_key(|&i| tie(&items[i as usize]));
        }
        at += run.len();
    }
    order.par_iter().map(|&i| items[i as usize]).collect()
}

/// Stable LSD radix sort of `items` on `key`, 12-bit digits, skipping the digits on which
/// `varying` (the bits where keys differ) says all keys agree. (A lego view's depths vary in 24
/// bits: two passes, where 11-bit digits took three, 0.3 ms more.) Each pass counts and scatters
/// fixed chunks in parallel; chunk k's items of digit d go after every smaller digit and after
/// the earlier chunks' items of digit d, so the result is the one stable order whatever the
/// thread count. Hand-written: the radix crates' parallel sorts are unstable.
fn radix_sort_by<I: Copy + Send + Sync>(mut items: Vec<I>, key: impl Fn(I) -> u64 + Sync, varying: u64) -> Vec<I> {
    const BITS: u32 = 12;
    const RADIX: usize = 1 << BITS;
    let shifts: Vec<u32> =
        (0..64).step_by(BITS as usize).filter(|&s| (varying >> s) & (RADIX as u64 - 1) != 0).collect();
    if shifts.is_empty() {
        return items;
    }
    // Few chunks: the prefix over (digit, chunk) costs RADIX x chunks per pass.
    let chunk = items.len().div_ceil(8).max(8192);
    let mut spare = items.clone();
    for shift in shifts {
        let digit = |it: I| ((key(it) >> shift) as usize) & (RADIX - 1);
        let counts: Vec<Vec<u32>> = items
            .par_chunks(chunk)
            .map(|c| {
                let mut h = vec![0u32; RADIX];
                for &it in c {
                    h[digit(it)] += 1;
                }
                h
            })
            .collect();
        let mut starts = vec![vec![0usize; RADIX]; counts.len()];
        let mut sum = 0;
        for d in 0..RADIX {
            for (k, c) in counts.iter().enumerate() {
                starts[k][d] = sum;
                sum += c[d] as usize;
            }
        }
        let out = Scatter(spare.as_mut_ptr(), spare.len());
        items.par_chunks(chunk).zip(starts).for_each(|(c, mut at)| {
            for &it in c {
                let d = digit(it);
                // SAFETY: the starts give every item its own position below items.len().
                unsafe { out.write(at[d], it) };
                at[d] += 1;
            }
        });
        std::mem::swap(&mut items, &mut spare);
    }
    items
}

/// The destination of a parallel scatter in which every index is written once.
struct Scatter<I>(*mut I, usize);
// SAFETY: writers touch disjoint indices (see radix_sort_by), and I is Send.
unsafe impl<I: Send> Sync for Scatter<I> {}
unsafe impl<I: Send> Send for Scatter<I> {}

impl<I> Scatter<I> {
    /// # Safety
    /// No other writer may use index `i`.
    unsafe fn write(&self, i: usize, v: I) {
        assert!(i < self.1, "scatter index {i} out of {}", self.1);
        unsafe { self.0.add(i).write(v) }
    }
}

/// Result of [`bucket_sort`].
struct Bucketed {
    /// Bucket b holds `values[offsets[b]..offsets[b + 1]]`.
    offsets: Vec<usize>,
    values: Vec<u32>,
    /// Item k's entry positions in `values` are `positions[item_offsets[k]..item_offsets[k + 1]]`.
    item_offsets: Vec<usize>,
    positions: Vec<u32>,
}

/// Stable parallel counting sort: item k (in slice order) enters every bucket
/// `ty * tiles_x + tx` of its rectangle `rects[k]` = [x0, x1, y0, y1), row by row.
/// Two passes over fixed chunks of items: count per (chunk, bucket), then, from each chunk's
/// first position in every bucket (the bucket's start plus the earlier chunks' entries),
/// scatter the items and note where each entry went. Chunk order within a bucket keeps item
/// order, so the result does not depend on the thread count.
fn bucket_sort(rects: &[[u32; 4]], tiles_x: u32, n_buckets: usize) -> Bucketed {
    let area = |r: &[u32; 4]| (r[1] - r[0]) as usize * (r[3] - r[2]) as usize;
    let buckets =
        |r: [u32; 4]| (r[2]..r[3]).flat_map(move |ty| (r[0]..r[1]).map(move |tx| (ty * tiles_x + tx) as usize));
    // More chunks than threads so uneven chunks balance; few enough that per-chunk counts stay small.
    let chunk = rects.len().div_ceil(64).max(2048);
    let counts: Vec<Vec<u32>> = rects
        .par_chunks(chunk)
        .map(|rects| {
            let mut count = vec![0u32; n_buckets];
            for &r in rects {
                for b in buckets(r) {
                    count[b] += 1;
                }
            }
            count
        })
        .collect();
    let mut offsets = vec![0usize; n_buckets + 1];
    let mut cursors = vec![vec![0u32; n_buckets]; counts.len()];
    let mut at = 0usize;
    for b in 0..n_buckets {
        offsets[b] = at;
        for (cursor, count) in cursors.iter_mut().zip(&counts) {
            cursor[b] = at as u32;
            at += count[b] as usize;
        }
    }
    offsets[n_buckets] = at;
    assert!(at <= u32::MAX as usize, "more than 2^32 (tile, Gaussian) pairs");
    // Where each item's entries start among all entries (items in order, tiles row by row).
    let chunk_pairs: Vec<usize> = counts.iter().map(|c| c.iter().map(|&k| k as usize).sum()).collect();
    let bases: Vec<usize> = chunk_pairs.iter().scan(0, |at, &p| Some(std::mem::replace(at, *at + p))).collect();
    let mut item_offsets = vec![0usize; rects.len() + 1];
    let mut positions = vec![0u32; at];
    let item_pieces = split_lengths(&mut item_offsets[1..], rects.chunks(chunk).map(<[_]>::len));
    let position_pieces = split_lengths(&mut positions, chunk_pairs.iter().copied());
    let mut values = vec![0u32; at];
    let out = Scatter(values.as_mut_ptr(), values.len());
    let pieces = item_pieces.into_par_iter().zip(position_pieces).zip(bases);
    rects.par_chunks(chunk).zip(cursors).zip(pieces).enumerate().for_each(
        |(c, ((rects, mut cursor), ((item_offsets, positions), base)))| {
            let mut e = 0;
            for (k, &r) in rects.iter().enumerate() {
                let item = (c * chunk + k) as u32;
                for b in buckets(r) {
                    // SAFETY: the cursors give every entry its own position below `at`.
                    unsafe { out.write(cursor[b] as usize, item) };
                    positions[e] = cursor[b];
                    cursor[b] += 1;
                    e += 1;
                }
                item_offsets[k] = base + e;
            }
            debug_assert_eq!(e, positions.len());
        },
    );
    debug_assert!(rects.iter().zip(item_offsets.windows(2)).all(|(r, o)| o[1] - o[0] == area(r)));
    Bucketed { offsets, values, item_offsets, positions }
}

/// Splits `v` into consecutive chunks of the given lengths.
pub fn split_lengths<U>(mut v: &mut [U], lengths: impl Iterator<Item = usize>) -> Vec<&mut [U]> {
    let mut out = Vec::new();
    for n in lengths {
        let (head, tail) = v.split_at_mut(n);
        out.push(head);
        v = tail;
    }
    out
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;

    /// The binning this module replaced (per-tile comparison sort), kept as the reference.
    fn bin_by_tile_sort(splats: &[Splat2d<f32>], orig_ids: &[u32], width: u32, height: u32) -> (Vec<usize>, Vec<u32>) {
        let tiles_x = width.div_ceil(TILE_SIZE);
        let tiles_y = height.div_ceil(TILE_SIZE);
        let n_tiles = (tiles_x * tiles_y) as usize;
        let mut lists = vec![Vec::new(); n_tiles];
        for (i, s) in splats.iter().enumerate() {
            let r = tile_rect(s, tiles_x, tiles_y);
            for ty in r[2]..r[3] {
                for tx in r[0]..r[1] {
                    lists[(ty * tiles_x + tx) as usize].push(i as u32);
                }
            }
        }
        for list in &mut lists {
            list.sort_unstable_by(|&a, &b| {
                let (da, db) = (splats[a as usize].depth, splats[b as usize].depth);
                da.partial_cmp(&db)
                    .unwrap_or(std::cmp::Ordering::Equal)
                    .then(orig_ids[a as usize].cmp(&orig_ids[b as usize]))
            });
        }
        let mut offsets = vec![0];
        for l in &lists {
            offsets.push(offsets.last().unwrap() + l.len());
        }
        (offsets, lists.concat())
    }

    /// Splats with few distinct depths (many ties) and scene indices in shuffled order.
    fn splats(n: usize, width: u32, height: u32, seed: u64) -> (Vec<Splat2d<f32>>, Vec<u32>) {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut ids: Vec<u32> = (0..n as u32).map(|i| i * 3 + 1).collect();
        for i in (1..n).rev() {
            ids.swap(i, rng.random_range(0..=i));
        }
        let s = (0..n)
            .map(|_| {
                let mean =
                    [rng.random_range(-40.0..width as f32 + 40.0), rng.random_range(-40.0..height as f32 + 40.0)];
                let radius = rng.random_range(0..48);
                // Pixel boxes inside, around or (one in eight) without any pixel.
                let reach = |m: f32, rng: &mut Pcg64| {
                    let e = rng.random_range(0..radius as i32 + 12);
                    [m as i32 - e, m as i32 + e]
                };
                let ([x0, x1], [y0, y1]) = (reach(mean[0], &mut rng), reach(mean[1], &mut rng));
                let pixel_box = if rng.random_range(0..8) == 0 { [0, -1, 0, -1] } else { [x0, x1, y0, y1] };
                Splat2d {
                    mean,
                    depth: rng.random_range(0..6) as f32 * 0.5 + 0.25,
                    radius,
                    pixel_box,
                    ..Default::default()
                }
            })
            .collect();
        (s, ids)
    }

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
    }

    /// The splats gathered front to back as the rasteriser does (`depth_order`, then
    /// `gather_front_to_back`): `projected` holds splat k at scene index ids[k] and nothing
    /// elsewhere. Returns them, their tile rectangles and each one's k.
    fn gathered_front_to_back(
        s: &[Splat2d<f32>],
        ids: &[u32],
        w: u32,
        h: u32,
    ) -> (Vec<Splat2d<f32>>, Vec<[u32; 4]>, Vec<u32>) {
        let len = ids.iter().max().map_or(0, |&m| m as usize + 1);
        let (mut projected, mut visible) = (vec![Splat2d::default(); len], vec![false; len]);
        let mut k_of = vec![u32::MAX; len];
        for (k, &i) in ids.iter().enumerate() {
            (projected[i as usize], visible[i as usize], k_of[i as usize]) = (s[k], true, k as u32);
        }
        let order = depth_order(&projected, &visible);
        assert_eq!(order.len(), s.len(), "every splat, and nothing for the empty entries");
        let (sorted, rects) = gather_front_to_back(&projected, &order, w, h);
        (sorted, rects, order.iter().map(|&i| k_of[i as usize]).collect())
    }

    #[test]
    fn tile_lists_equal_the_per_tile_sort_including_ties_for_any_thread_count() {
        for (n, w, h, seed) in [(0, 40, 40, 1), (1, 16, 16, 2), (3000, 200, 120, 3), (20_000, 333, 97, 4)] {
            let (s, ids) = splats(n, w, h, seed);
            let (offsets, want) = bin_by_tile_sort(&s, &ids, w, h);
            for threads in [1, 2, 3] {
                let (sorted, rects, k_of) = pool(threads).install(|| gathered_front_to_back(&s, &ids, w, h));
                let got = pool(threads).install(|| bin_rects(&rects, w, h));
                assert_eq!(bin(&sorted, w, h).ids, got.ids, "the gather's rectangles are the splats'");
                let got_ids: Vec<u32> = got.ids.iter().map(|&i| k_of[i as usize]).collect();
                assert_eq!(got.offsets, offsets, "n {n}, {threads} threads");
                assert_eq!(got_ids, want, "n {n}, {threads} threads");
                assert!(got.offsets.windows(2).all(|t| got.ids[t[0]..t[1]].is_sorted()), "lists ascend");
            }
        }
    }

    #[test]
    fn depth_order_is_a_stable_sort_by_depth_then_scene_index_for_any_thread_count() {
        let mut rng = Pcg64::seed_from_u64(17);
        let odd = [0.0, -0.0, -2.5, 1e-30, 1e30, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        let few = [3.25f32, 3.5, 4.0, 7.75, 12.0];
        // Few values (so many ties), a narrow range, a wide one with special values whose f64
        // keys vary in more than 32 bits (the general sort for f64 splats; every f32 key packs),
        // and all equal.
        let kinds: [&dyn Fn(&mut Pcg64) -> f32; 4] = [
            &|r| few[r.random_range(0..few.len())],
            &|r| r.random_range(2.0..6.0),
            &|r| if r.random_range(0..4) == 0 { odd[r.random_range(0..odd.len())] } else { r.random_range(0.1..1e4) },
            &|_| 5.0,
        ];
        for (kind, depth) in kinds.iter().enumerate() {
            for n in [0, 1, 4097, 30_000] {
                let mut projected = vec![Splat2d::<f32>::default(); n];
                let visible: Vec<bool> = (0..n).map(|_| rng.random_range(0..10) < 7).collect();
                for s in &mut projected {
                    s.depth = depth(&mut rng);
                }
                let mut want: Vec<u32> = (0..n as u32).filter(|&i| visible[i as usize]).collect();
                want.sort_by_key(|&i| (depth_key(projected[i as usize].depth as f64), i));
                // f64 splats key in 64 bits, so depths of kind 2 take the general sort there.
                let projected64: Vec<Splat2d<f64>> =
                    projected.iter().map(|s| Splat2d { depth: s.depth as f64, ..Default::default() }).collect();
                for threads in [1, 2, 3] {
                    let got = pool(threads).install(|| depth_order(&projected, &visible));
                    assert_eq!(got, want, "depths of kind {kind}, n {n}, {threads} threads");
                    let got = pool(threads).install(|| depth_order(&projected64, &visible));
                    assert_eq!(got, want, "f64 depths of kind {kind}, n {n}, {threads} threads");
                }
            }
        }
    }

    #[test]
    fn the_f32_depth_key_orders_and_ties_as_the_f64_key_of_the_widened_depth() {
        let mut rng = Pcg64::seed_from_u64(23);
        // Bit patterns of every class: zeros, subnormals, normals on both sides of 2.0,
        // infinities, quiet and signalling NaNs of both signs with random payloads.
        let special =
            [0x0000_0000u32, 0x8000_0000, 0x0000_0001, 0x807f_ffff, 0x3fff_ffff, 0x4000_0000, 0x7f80_0000, 0xff80_0000];
        let value = |r: &mut Pcg64| -> f32 {
            let bits = match r.random_range(0..4) {
                0 => special[r.random_range(0..special.len())],
                1 => (r.random::<u32>() & 0x803f_ffff) | 0x7f80_0001, // signalling NaN
                2 => r.random::<u32>() | 0x7fc0_0000,                 // quiet NaN
                _ => r.random::<u32>(),
            };
            f32::from_bits(bits)
        };
        let mut ties = 0;
        for _ in 0..200_000 {
            let (a, b) = (value(&mut rng), value(&mut rng));
            let want = depth_key(a as f64).cmp(&depth_key(b as f64));
            assert_eq!(depth_key_f32(a).cmp(&depth_key_f32(b)), want, "{:#x} against {:#x}", a.to_bits(), b.to_bits());
            ties += want.is_eq() as usize;
        }
        assert!(ties > 1000, "{ties} ties");
        // Pairs that tie with different bits: the zeros, and a signalling NaN with its quiet
        // twin (a key without `+ 0.0` splits those).
        for (a, b) in [(0x0000_0000, 0x8000_0000), (0x7f80_0001, 0x7fc0_0001), (0xffa0_0003, 0xffe0_0003)] {
            let (a, b) = (f32::from_bits(a), f32::from_bits(b));
            assert_eq!(depth_key(a as f64), depth_key(b as f64));
            assert_eq!(depth_key_f32(a), depth_key_f32(b), "{a:?} {b:?}");
        }
    }

    #[test]
    fn tile_rect_is_the_radius_tiles_that_the_pixel_box_reaches() {
        let (w, h) = (150u32, 90u32);
        let (tiles_x, tiles_y) = (w.div_ceil(16), h.div_ceil(16));
        let (s, _) = splats(3000, w, h, 12);
        let (mut kept, mut dropped) = (0, 0);
        for splat in &s {
            let (t, r, b) =
                (tile_rect(splat, tiles_x, tiles_y), radius_tile_rect(splat, tiles_x, tiles_y), splat.pixel_box);
            for ty in 0..tiles_y {
                for tx in 0..tiles_x {
                    let inside = |q: [u32; 4]| (q[0]..q[1]).contains(&tx) && (q[2]..q[3]).contains(&ty);
                    let (x0, y0) = (tx as i32 * 16, ty as i32 * 16);
                    let reaches =
                        b[0] <= x0 + 15 && b[1] >= x0 && b[2] <= y0 + 15 && b[3] >= y0 && b[0] <= b[1] && b[2] <= b[3];
                    assert_eq!(inside(t), inside(r) && reaches, "{splat:?} tile {tx},{ty}");
                    kept += inside(t) as usize;
                    dropped += (inside(r) && !reaches) as usize;
                }
            }
        }
        assert!(kept > 1000 && dropped > 1000, "{kept} pairs kept, {dropped} dropped");
    }

    #[test]
    fn pairs_of_lists_every_pair_of_a_splat_in_tile_order() {
        let (w, h) = (150, 90);
        let (s, _) = splats(5000, w, h, 9);
        let b = bin(&s, w, h);
        let mut seen = vec![false; b.ids.len()];
        for (i, splat) in s.iter().enumerate() {
            let r = tile_rect(splat, b.tiles_x, b.tiles_y);
            let pos = b.pairs_of(i);
            assert_eq!(pos.len(), ((r[1] - r[0]) * (r[3] - r[2])) as usize);
            let tile_of = |p: usize| b.offsets.partition_point(|&o| o <= p) - 1;
            for k in 0..pos.len() {
                let p = pos[k] as usize;
                assert_eq!(b.ids[p], i as u32);
                assert!(!std::mem::replace(&mut seen[p], true));
                if k > 0 {
                    assert!(tile_of(pos[k - 1] as usize) < tile_of(p));
                }
            }
        }
        assert!(seen.iter().all(|&v| v), "every pair belongs to one splat");
    }

    #[test]
    fn front_to_back_matches_a_stable_comparison_sort_with_or_without_distinct_ties() {
        let mut rng = Pcg64::seed_from_u64(11);
        let depths = [-3.5f64, -0.0, 0.0, 1e-30, 0.01, 2.0, 2.0000001, 5.9, 1e300, f64::INFINITY];
        for (n, few_depths, tie_range) in [(50_000, true, 300), (20_000, false, 1 << 30), (0, true, 1), (1, true, 1)] {
            let keys: Vec<u64> = (0..n)
                .map(|_| {
                    let d = if few_depths {
                        depths[rng.random_range(0..depths.len())]
                    } else {
                        rng.random_range(0.01..7.0f32) as f64
                    };
                    depth_key(d)
                })
                .collect();
            let distinct: Vec<u32> = {
                let mut v: Vec<u32> = (0..n as u32).collect();
                for i in (1..v.len()).rev() {
                    v.swap(i, rng.random_range(0..=i));
                }
                v
            };
            let repeated: Vec<u32> = (0..n).map(|_| rng.random_range(0..tie_range)).collect();
            let items: Vec<u32> = (0..n as u32).collect();
            for ties in [&distinct, &repeated] {
                let mut want = items.clone();
                want.sort_by_key(|&i| (keys[i as usize], ties[i as usize]));
                for threads in [1, 2, 3] {
                    let got = pool(threads).install(|| front_to_back(&keys, &items, |&i| ties[i as usize]));
                    assert_eq!(got, want, "n {n}, {threads} threads");
                }
            }
        }
        assert!(
            depth_key(-0.0) == depth_key(0.0)
                && depth_key(-3.5) < depth_key(-0.0)
                && depth_key(2.0) < depth_key(2.0000001)
        );
    }
}
