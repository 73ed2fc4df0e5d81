//! Consistent scene parts from independent per-view segmentations. Each view's part ids
//! mean nothing in another view, so every (view, part) pair is lifted onto the Gaussians
//! on its own; two pairs of different views that claim mostly the same Gaussians (by
//! blend-weight mass, counting only Gaussians both views label) are the same scene part.
//! Union-find over those links gives the scene parts, and each Gaussian takes the scene
//! part with the most weight summed over all views.

// Index loops read like the per-channel math they implement.
#![allow(clippy::needless_range_loop)]

use crate::raster::backend::AnyRasterizer;
use anyhow::{Result, ensure};

use crate::artifact::{GaussianLabels, NO_LABEL};
use crate::edit::lift::{AssignOptions, LabelWeights, LiftView, assign, lift_view};
use crate::splat::Gaussians;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScenePartOptions {
    pub assign: AssignOptions,
    /// Two (view, part) pairs of different views join when, over the Gaussians both views
    /// label, at least this fraction of each one's weight lies in the other (0.5..1).
    pub merge_overlap: f64,
    /// Scene parts holding less than this fraction of all the assigned weight are fragments
    /// (a leg's foot that one view's segmentation gave to the floor): their Gaussians go to
    /// their next-best part instead, so every part left is one a matcher can name.
    pub min_part_fraction: f64,
}

impl Default for ScenePartOptions {
    fn default() -> Self {
        ScenePartOptions { assign: AssignOptions::default(), merge_overlap: 0.6, min_part_fraction: 0.02 }
    }
}

struct UnionFind(Vec<usize>);
impl UnionFind {
    fn find(&mut self, mut a: usize) -> usize {
        while self.0[a] != a {
            self.0[a] = self.0[self.0[a]];
            a = self.0[a];
        }
        a
    }
    /// Joins the sets; the smaller root wins, so results do not depend on link order.
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        let (lo, hi) = (ra.min(rb), ra.max(rb));
        self.0[hi] = lo;
    }
}

/// Scene parts of `g` from the part maps of `views`: one label per Gaussian, ids ordered by
/// decreasing weight mass, and how many (view, part) pairs went into each.
pub fn scene_parts(
    raster: &AnyRasterizer,
    g: &Gaussians<f32>,
    views: &[LiftView],
    opts: &ScenePartOptions,
) -> Result<GaussianLabels> {
    ensure!(!views.is_empty(), "no views to build scene parts from");
    let n = g.len();
    let lifted: Vec<LabelWeights> = views.iter().map(|v| lift_view(raster, g, v)).collect::<Result<_>>()?;
    let per_view: Vec<GaussianLabels> = lifted.iter().map(|w| assign(w, &opts.assign)).collect();
    // Node index of (view, part).
    let mut first = Vec::with_capacity(views.len() + 1);
    first.push(0usize);
    for w in &lifted {
        first.push(first.last().unwrap() + w.count as usize);
    }
    let nodes = *first.last().unwrap();
    let mass = |v: usize, i: usize| {
        let l = per_view[v].labels[i];
        if l == NO_LABEL { 0.0 } else { lifted[v].row(i)[l as usize] as f64 }
    };
    let mut uf = UnionFind((0..nodes).collect());
    for a in 0..views.len() {
        for b in a + 1..views.len() {
            let (ca, cb) = (lifted[a].count as usize, lifted[b].count as usize);
            // Over Gaussians both views label: part i's mass in view a that view b calls j
            // (and the same from b's side). Both fractions high: the same set of Gaussians.
            let mut shared_a = vec![0.0f64; ca * cb];
            let mut shared_b = vec![0.0f64; ca * cb];
            let mut in_a = vec![0.0f64; ca];
            let mut in_b = vec![0.0f64; cb];
            for i in 0..n {
                let (la, lb) = (per_view[a].labels[i], per_view[b].labels[i]);
                if la == NO_LABEL || lb == NO_LABEL {
                    continue;
                }
                let (ma, mb) = (mass(a, i), mass(b, i));
                let k = la as usize * cb + lb as usize;
                shared_a[k] += ma;
                shared_b[k] += mb;
                in_a[la as usize] += ma;
                in_b[lb as usize] += mb;
            }
            for i in 0..ca {
                for j in 0..cb {
                    let k = i * cb + j;
                    let (fa, fb) = (shared_a[k] / in_a[i].max(1e-12), shared_b[k] / in_b[j].max(1e-12));
                    if shared_a[k] > 0.0 && fa >= opts.merge_overlap && fb >= opts.merge_overlap {
                        uf.union(first[a] + i, first[b] + j);
                    }
                }
            }
        }
    }
    let root: Vec<usize> = (0..nodes).map(|k| uf.find(k)).collect();
    let mut roots: Vec<usize> = root.clone();
    roots.sort_unstable();
    roots.dedup();
    let comp_of = |k: usize| roots.binary_search(&root[k]).expect("every root is listed");
    let comps = roots.len();
    // Weights per Gaussian and scene part, summed over the views.
    let mut total = LabelWeights::zeros(n, comps as u32);
    let stride = total.stride();
    for (v, w) in lifted.iter().enumerate() {
        let c = w.count as usize;
        for i in 0..n {
            let row = w.row(i);
            let out = &mut total.data[i * stride..(i + 1) * stride];
            for (k, &x) in row[..c].iter().enumerate() {
                out[comp_of(first[v] + k)] += x;
            }
            out[comps] += row[c];
        }
    }
    let mut raw = assign(&total, &opts.assign);
    let mass_of = |raw: &GaussianLabels, total: &LabelWeights| {
        let mut m = vec![0.0f64; comps];
        for (i, &l) in raw.labels.iter().enumerate() {
            if l != NO_LABEL {
                m[l as usize] += total.row(i)[l as usize] as f64;
            }
        }
        m
    };
    let first_mass = mass_of(&raw, &total);
    let all: f64 = first_mass.iter().sum();
    let fragments: Vec<usize> =
        (0..comps).filter(|&k| first_mass[k] > 0.0 && first_mass[k] < opts.min_part_fraction * all).collect();
    if !fragments.is_empty() {
        for i in 0..n {
            for &k in &fragments {
                total.data[i * stride + k] = 0.0;
            }
        }
        raw = assign(&total, &opts.assign);
    }
    // Compact ids: scene parts that won Gaussians, by decreasing weight mass (ties by id).
    let part_mass = mass_of(&raw, &total);
    let mut order: Vec<usize> = (0..comps).filter(|&k| part_mass[k] > 0.0).collect();
    order.sort_by(|&x, &y| part_mass[y].total_cmp(&part_mass[x]).then(x.cmp(&y)));
    let mut new_id = vec![NO_LABEL; comps];
    for (id, &k) in order.iter().enumerate() {
        new_id[k] = id as u32;
    }
    let labels = raw.labels.iter().map(|&l| if l == NO_LABEL { NO_LABEL } else { new_id[l as usize] }).collect();
    Ok(GaussianLabels { count: order.len() as u32, labels })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::LabelMap;
    use crate::edit::lift::{part_iou, render_labels};
    use crate::edit::parts_scene::PartsScene;

    #[test]
    fn independent_view_ids_become_one_set_of_scene_parts() {
        let s = PartsScene::new(3, 64);
        // Each view numbers its parts differently (a rotation of the true ids).
        let maps: Vec<LabelMap> = s
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mut m = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, c, 0.5, &format!("v{i}")).unwrap();
                for l in m.data.iter_mut().filter(|l| **l != NO_LABEL) {
                    *l = (*l + i as u32) % 3;
                }
                m
            })
            .collect();
        let views: Vec<LiftView> =
            s.cameras.iter().zip(&maps).map(|(c, m)| LiftView { camera: c, labels: m, coverage: None }).collect();
        let parts = scene_parts(&AnyRasterizer::CPU, &s.splat, &views, &ScenePartOptions::default()).unwrap();
        assert_eq!(parts.count, 3, "three scene parts");
        // Each scene part is one true part, and it renders as that part in every view.
        for k in 0..3u32 {
            let members: Vec<u32> =
                parts.labels.iter().zip(&s.truth.labels).filter(|(l, _)| **l == k).map(|(_, t)| *t).collect();
            let t = members[0];
            let pure = members.iter().filter(|&&m| m == t).count() as f64 / members.len() as f64;
            assert!(pure > 0.95, "scene part {k}: {pure}");
            for (i, c) in s.cameras.iter().enumerate() {
                let truth_map = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, c, 0.5, "t").unwrap();
                let back = render_labels(&AnyRasterizer::CPU, &s.splat, &parts, c, 0.5, "b").unwrap();
                let iou = part_iou(&back, k, &truth_map, t);
                assert!(iou > 0.95, "view {i} scene part {k}: IoU {iou}");
            }
        }
    }

    #[test]
    fn one_view_that_merges_two_parts_does_not_merge_them_in_the_scene() {
        let s = PartsScene::new(3, 64);
        let maps: Vec<LabelMap> = s
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mut m = render_labels(&AnyRasterizer::CPU, &s.splat, &s.truth, c, 0.5, &format!("v{i}")).unwrap();
                if i == 3 {
                    // Under-segmented: parts 1 and 2 are one part here.
                    for l in m.data.iter_mut().filter(|l| **l == 2) {
                        *l = 1;
                    }
                    m.count = 2;
                }
                m
            })
            .collect();
        let views: Vec<LiftView> =
            s.cameras.iter().zip(&maps).map(|(c, m)| LiftView { camera: c, labels: m, coverage: None }).collect();
        let parts = scene_parts(&AnyRasterizer::CPU, &s.splat, &views, &ScenePartOptions::default()).unwrap();
        assert!(parts.count >= 3, "{} scene parts", parts.count);
        let purity = |k: u32| {
            let m: Vec<u32> =
                parts.labels.iter().zip(&s.truth.labels).filter(|(l, _)| **l == k).map(|(_, t)| *t).collect();
            (0..3).map(|t| m.iter().filter(|&&x| x == t).count()).max().unwrap() as f64 / m.len().max(1) as f64
        };
        for k in 0..3 {
            assert!(purity(k) > 0.9, "scene part {k}: purity {}", purity(k));
        }
    }
}
