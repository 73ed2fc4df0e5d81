//! Greedy region merging from the graph segmenter's many small components down to the
//! parts a person would name. The pair merged next is the adjacent pair of lowest
//!
//! cost = dE^2 * h^SIZE_EXPONENT * (EDGE_FLOOR + s)
//!
//! with dE the Lab distance of the region means, h = n_a n_b / (n_a + n_b) (Ward's size
//! term: slivers and specks go first, two big regions last) and s the mean boundary
//! strength in 0..1 along their shared boundary (HED edges when given, else the Lab step
//! across the boundary / 25, clipped): a weak boundary merges sooner than a sharp one.
//! Pairs closer than `SAME_COLOUR_DE` merge even below the target count, so an image with
//! fewer distinct regions than asked for gets fewer parts.

use std::collections::BTreeMap;

/// Lab distance below which two touching regions are one colour, whatever the target.
pub const SAME_COLOUR_DE: f32 = 4.0;
const SIZE_EXPONENT: f32 = 0.75;
const EDGE_FLOOR: f32 = 0.15;

/// Running statistics of one region.
#[derive(Clone, Copy, Debug, Default)]
pub struct Region {
    pub size: f64,
    pub sum: [f64; 3],
    /// Sum of pixel coordinates (x, y), for the centroid.
    pub pos: [f64; 2],
}

impl Region {
    pub fn mean(&self) -> [f64; 3] {
        self.sum.map(|s| s / self.size.max(1.0))
    }
    pub fn centroid(&self) -> [f64; 2] {
        self.pos.map(|s| s / self.size.max(1.0))
    }
}

/// Shared boundary of two regions: its length in pixel pairs and summed strength.
#[derive(Clone, Copy, Debug, Default)]
pub struct Boundary {
    pub length: f64,
    pub strength: f64,
}

fn colour_dist2(a: &Region, b: &Region) -> f64 {
    let (ma, mb) = (a.mean(), b.mean());
    (0..3).map(|c| (ma[c] - mb[c]).powi(2)).sum()
}

fn cost(a: &Region, b: &Region, bd: &Boundary) -> f64 {
    let h = a.size * b.size / (a.size + b.size);
    let s = bd.strength / bd.length.max(1.0);
    colour_dist2(a, b) * h.powf(SIZE_EXPONENT as f64) * (EDGE_FLOOR as f64 + s)
}

/// Merges regions until at most `target` remain (and no touching pair is closer than
/// [`SAME_COLOUR_DE`]). Returns for each input region the index of the region it ended in
/// (a surviving input index). Deterministic: ties are broken by region ids.
pub fn merge_regions(
    mut regions: Vec<Region>,
    mut edges: BTreeMap<(u32, u32), Boundary>,
    target: usize,
    diagonal: f64,
) -> Vec<u32> {
    let n = regions.len();
    let mut into: Vec<u32> = (0..n as u32).collect();
    let mut alive = n;
    let same2 = (SAME_COLOUR_DE as f64).powi(2);
    loop {
        let best = edges
            .iter()
            .map(|(&(a, b), bd)| {
                let (ra, rb) = (&regions[a as usize], &regions[b as usize]);
                ((cost(ra, rb, bd), colour_dist2(ra, rb)), (a, b))
            })
            .min_by(|x, y| x.0.0.total_cmp(&y.0.0).then(x.1.cmp(&y.1)));
        let (a, b) = match best {
            Some(((_, d2), pair)) if alive > target || d2 < same2 => pair,
            Some(_) => break,
            None if alive > target => match nearest_unconnected(&regions, &into, diagonal) {
                Some(pair) => pair,
                None => break,
            },
            None => break,
        };
        // Keep the larger region's id (ties: the lower id).
        let (keep, gone) = if regions[a as usize].size >= regions[b as usize].size { (a, b) } else { (b, a) };
        let g = regions[gone as usize];
        let k = &mut regions[keep as usize];
        k.size += g.size;
        for c in 0..3 {
            k.sum[c] += g.sum[c];
        }
        k.pos[0] += g.pos[0];
        k.pos[1] += g.pos[1];
        regions[gone as usize] = Region::default();
        for t in into.iter_mut() {
            if *t == gone {
                *t = keep;
            }
        }
        alive -= 1;
        let touched: Vec<((u32, u32), Boundary)> =
            edges.iter().filter(|(p, _)| p.0 == gone || p.1 == gone).map(|(&p, &bd)| (p, bd)).collect();
        for (pair, bd) in touched {
            edges.remove(&pair);
            let other = if pair.0 == gone { pair.1 } else { pair.0 };
            if other == keep {
                continue;
            }
            let key = (keep.min(other), keep.max(other));
            let e = edges.entry(key).or_default();
            e.length += bd.length;
            e.strength += bd.strength;
        }
    }
    into
}

/// When the silhouette falls apart into pieces that touch no other region (letters of a
/// word, scattered objects): the live pair of lowest Ward-weighted distance in colour and
/// place, the place term counting a centroid gap of the image diagonal as dE 100, so
/// nearby pieces of one colour join first.
fn nearest_unconnected(regions: &[Region], into: &[u32], diagonal: f64) -> Option<(u32, u32)> {
    let live: Vec<u32> =
        (0..regions.len() as u32).filter(|&r| into[r as usize] == r && regions[r as usize].size > 0.0).collect();
    let mut best: Option<(f64, (u32, u32))> = None;
    for (i, &a) in live.iter().enumerate() {
        for &b in &live[i + 1..] {
            let (ra, rb) = (&regions[a as usize], &regions[b as usize]);
            let (ca, cb) = (ra.centroid(), rb.centroid());
            let place = ((ca[0] - cb[0]).powi(2) + (ca[1] - cb[1]).powi(2)) / (diagonal * diagonal) * 1e4;
            let h = ra.size * rb.size / (ra.size + rb.size);
            let c = (colour_dist2(ra, rb) + place) * h.powf(SIZE_EXPONENT as f64);
            if best.is_none_or(|(bc, _)| c < bc) {
                best = Some((c, (a, b)));
            }
        }
    }
    best.map(|(_, p)| p)
}
