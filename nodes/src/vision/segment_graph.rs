//! Graph-based segmentation (Felzenszwalb and Huttenlocher 2004) on Lab pixels: an
//! 8-connected pixel graph weighted by Lab distance, edges taken in increasing weight,
//! two components joined when the edge is no heavier than either's internal variation
//! plus `k / size`. Background pixels (outside the silhouette) take no part.

use super::lab::LabImage;

/// Union-find with the per-component data the FH criterion needs.
pub struct Forest {
    parent: Vec<u32>,
    size: Vec<u32>,
    /// Largest edge weight inside the component (its "internal difference").
    internal: Vec<f32>,
}

impl Forest {
    pub fn new(n: usize) -> Forest {
        Forest { parent: (0..n as u32).collect(), size: vec![1; n], internal: vec![0.0; n] }
    }

    pub fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }

    pub fn size(&self, root: u32) -> u32 {
        self.size[root as usize]
    }

    /// Joins two roots; the larger keeps its id (ties: the lower id), so results do not
    /// depend on anything but the edge order.
    pub fn union(&mut self, a: u32, b: u32, weight: f32) -> u32 {
        let (big, small) = if (self.size[a as usize], b) > (self.size[b as usize], a) { (a, b) } else { (b, a) };
        self.parent[small as usize] = big;
        self.size[big as usize] += self.size[small as usize];
        self.internal[big as usize] = self.internal[big as usize].max(self.internal[small as usize]).max(weight);
        big
    }
}

/// A graph edge between pixels `a` and `b`.
#[derive(Clone, Copy)]
struct Edge {
    w: f32,
    a: u32,
    b: u32,
}

fn pixel_edges(img: &LabImage) -> Vec<Edge> {
    let (w, h) = (img.width, img.height);
    let mut edges = Vec::with_capacity(img.len() * 4);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !img.is_foreground(i) {
                continue;
            }
            let mut push = |j: usize| {
                if img.is_foreground(j) {
                    edges.push(Edge { w: img.dist2(i, j).sqrt(), a: i as u32, b: j as u32 });
                }
            };
            if x + 1 < w {
                push(i + 1);
            }
            if y + 1 < h {
                push(i + w);
                if x + 1 < w {
                    push(i + w + 1);
                }
                if x > 0 {
                    push(i + w - 1);
                }
            }
        }
    }
    edges
}

/// FH components of the foreground: returns the forest (background pixels stay singletons
/// and must be ignored by the caller). `k` sets the scale (larger = bigger components);
/// components under `min_size` pixels are then merged into a neighbour along the lightest edges.
pub fn felzenszwalb(img: &LabImage, k: f32, min_size: u32) -> Forest {
    let mut edges = pixel_edges(img);
    // Weight, then pixel ids: a total order, so the sort is the same on every run.
    edges.sort_unstable_by(|e, f| e.w.total_cmp(&f.w).then(e.a.cmp(&f.a)).then(e.b.cmp(&f.b)));
    let mut forest = Forest::new(img.len());
    for e in &edges {
        let (ra, rb) = (forest.find(e.a), forest.find(e.b));
        if ra == rb {
            continue;
        }
        let ta = forest.internal[ra as usize] + k / forest.size(ra) as f32;
        let tb = forest.internal[rb as usize] + k / forest.size(rb) as f32;
        if e.w <= ta.min(tb) {
            forest.union(ra, rb, e.w);
        }
    }
    for e in &edges {
        let (ra, rb) = (forest.find(e.a), forest.find(e.b));
        if ra != rb && (forest.size(ra) < min_size || forest.size(rb) < min_size) {
            forest.union(ra, rb, e.w);
        }
    }
    forest
}
