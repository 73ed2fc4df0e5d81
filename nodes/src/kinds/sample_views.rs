use anyhow::{Result, ensure};
use rand::{RngCore, SeedableRng};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, View};
use crate::camera::Camera;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum SampleMode {
    /// Evenly spaced through the input order.
    Even,
    /// Uniformly at random from `seed`.
    Random,
    /// Spread over the cameras: farthest-point sampling on camera centres and view
    /// directions, starting from a camera chosen by `seed`.
    Spread,
}

/// Params of `sample_views`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SampleViewsParams {
    /// Fraction of the views to keep, rounded, at least one (the paper samples 20%).
    #[schemars(range(max = 1.0), extend("exclusiveMinimum" = 0.0))]
    #[serde(default = "fifth")]
    pub fraction: f64,
    /// Keep exactly this many views instead (capped at the number of views).
    #[schemars(range(min = 1))]
    #[serde(default)]
    pub count: Option<usize>,
    /// How to pick them.
    #[serde(default = "even")]
    pub mode: SampleMode,
    /// Seed of `random` and `spread` modes.
    #[serde(default)]
    pub seed: u64,
}

fn fifth() -> f64 {
    0.2
}
fn even() -> SampleMode {
    SampleMode::Even
}

pub struct SampleViews;

/// Indices (ascending) of `k` of the views; deterministic for a mode and seed. `1 <= k <= n`.
pub fn pick_views(views: &[View], k: usize, mode: SampleMode, seed: u64) -> Vec<usize> {
    match mode {
        SampleMode::Spread => {
            let cameras: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
            spread_indices(&cameras, k, seed)
        }
        _ => sample_indices(views.len(), k, mode, seed),
    }
}

/// A uniform index below `n` from one PCG draw (multiply-high, independent of rand's range code).
fn seeded_index(seed: u64, n: usize) -> usize {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

/// Farthest-point sampling of `k` cameras (indices ascending). A camera is its centre, scaled
/// by the RMS distance of all centres from their mean (so the result does not depend on scene
/// units), plus its unit view direction; the distance between two cameras is the sum of the
/// two Euclidean distances. The first pick comes from `seed`, each next one is the camera
/// farthest from every pick so far (ties: lowest index). Sequential f64: deterministic.
pub fn spread_indices(cameras: &[&Camera], k: usize, seed: u64) -> Vec<usize> {
    spread_indices_including(cameras, k, seed, &[])
}

/// [`spread_indices`] that starts from the cameras `include` (distinct indices below n)
/// instead of a seeded pick: they are in the result and count toward `k` (which grows to
/// hold them all), and the sampling continues from them.
pub fn spread_indices_including(cameras: &[&Camera], k: usize, seed: u64, include: &[usize]) -> Vec<usize> {
    let n = cameras.len();
    let k = k.max(include.len()).min(n);
    if k == 0 {
        return Vec::new();
    }
    let centres: Vec<[f64; 3]> = cameras.iter().map(|c| c.center()).collect();
    let mean = centres.iter().fold([0.0; 3], |a, c| [a[0] + c[0], a[1] + c[1], a[2] + c[2]]).map(|v| v / n as f64);
    let rms =
        (centres.iter().map(|c| (0..3).map(|i| (c[i] - mean[i]).powi(2)).sum::<f64>()).sum::<f64>() / n as f64).sqrt();
    let unit = if rms > 1e-12 { 1.0 / rms } else { 0.0 };
    let points: Vec<([f64; 3], [f64; 3])> = cameras
        .iter()
        .zip(&centres)
        .map(|(cam, c)| ([0, 1, 2].map(|i| (c[i] - mean[i]) * unit), cam.rotation[2]))
        .collect();
    let dist = |a: usize, b: usize| {
        let (pa, da) = points[a];
        let (pb, db) = points[b];
        let d =
            |x: [f64; 3], y: [f64; 3]| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt();
        d(pa, pb) + d(da, db)
    };
    let mut taken = vec![false; n];
    let mut picked = Vec::with_capacity(k);
    let mut nearest = vec![f64::INFINITY; n];
    let firsts = if include.is_empty() { vec![seeded_index(seed, n)] } else { include.to_vec() };
    for first in firsts {
        if !taken[first] {
            taken[first] = true;
            picked.push(first);
            for (i, d) in nearest.iter_mut().enumerate() {
                *d = d.min(dist(i, first));
            }
        }
    }
    while picked.len() < k {
        // Unpicked camera farthest from the picks; strict > keeps the lowest index on ties.
        let mut best = None;
        for i in (0..n).filter(|&i| !taken[i]) {
            if best.is_none_or(|b: usize| nearest[i] > nearest[b]) {
                best = Some(i);
            }
        }
        let best = best.expect("k <= n leaves an unpicked camera");
        taken[best] = true;
        picked.push(best);
        for (i, d) in nearest.iter_mut().enumerate() {
            *d = d.min(dist(i, best));
        }
    }
    picked.sort_unstable();
    picked
}

/// Indices (ascending) of `k` of `n` items for the modes that need no cameras (`spread` falls
/// back to `even`); deterministic for a mode and seed. `1 <= k <= n`.
pub fn sample_indices(n: usize, k: usize, mode: SampleMode, seed: u64) -> Vec<usize> {
    match mode {
        SampleMode::Spread => sample_indices(n, k, SampleMode::Even, seed),
        // Centres of k equal slices: spacing n / k >= 1, so the indices are distinct.
        SampleMode::Even => (0..k).map(|j| ((2 * j + 1) * n) / (2 * k)).collect(),
        SampleMode::Random => {
            // Partial Fisher-Yates on PCG output, written out so the choice never depends on
            // how a rand version maps random bits to ranges.
            let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
            let mut idx: Vec<usize> = (0..n).collect();
            for i in 0..k {
                let span = (n - i) as u128;
                let j = i + ((rng.next_u64() as u128 * span) >> 64) as usize;
                idx.swap(i, j);
            }
            idx.truncate(k);
            idx.sort_unstable();
            idx
        }
    }
}

impl Node for SampleViews {
    type Params = SampleViewsParams;
    const NAME: &'static str = "sample_views";
    const DOC: &'static str = "Keep a subset of views: a `fraction` (default 0.2, the paper's 20%) or a `count`, \
evenly spaced through the input order, seeded-random, or spread over the cameras (farthest-point sampling on \
centres and view directions); the kept views stay in input order.";

    fn inputs() -> Vec<Port> {
        vec![Port::required("views", ArtifactType::ViewSet, "views to sample from")]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("views", ArtifactType::ViewSet, "the kept views, in input order")]
    }
    fn run(p: &SampleViewsParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let views = inputs.get::<Vec<View>>("views")?;
        let n = views.len();
        ensure!(n > 0, "sample_views got no views");
        let wanted = p.count.unwrap_or_else(|| (p.fraction * n as f64).round() as usize).max(1);
        if wanted > n {
            ctx.progress.log(&format!("count {wanted} is more than the {n} views; keeping all"));
        }
        let k = wanted.min(n);
        let kept: Vec<View> = pick_views(views, k, p.mode, p.seed).into_iter().map(|i| views[i].clone()).collect();
        ctx.progress.log(&format!("kept {k} of {n} views"));
        Ok(Outputs::new().with("views", kept))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Keep a seeded-random fifth of ten orbit views and render them.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "orbit": (kind: "orbit_views", inputs: { "splat": "scene.splat" }, params: (count: 10, width: 32, height: 32)),
    "some": (kind: "sample_views", inputs: { "views": "orbit.views" }, params: (fraction: 0.2, mode: "random", seed: 7)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "some.views" }),
    "save": (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/sampled")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn even_and_random_indices_are_distinct_sorted_and_reproducible() {
        assert_eq!(sample_indices(25, 5, SampleMode::Even, 0), [2, 7, 12, 17, 22]);
        assert_eq!(sample_indices(3, 3, SampleMode::Even, 0), [0, 1, 2]);
        for (n, k) in [(100, 20), (7, 7), (1, 1), (10, 1)] {
            let r = sample_indices(n, k, SampleMode::Random, 42);
            assert_eq!(r.len(), k);
            assert!(r.windows(2).all(|w| w[0] < w[1]) && r.iter().all(|&i| i < n));
            assert_eq!(r, sample_indices(n, k, SampleMode::Random, 42));
        }
        assert_ne!(sample_indices(100, 20, SampleMode::Random, 1), sample_indices(100, 20, SampleMode::Random, 2));
    }

    #[test]
    fn spread_picks_cameras_far_apart_on_a_ring() {
        let spec = crate::camera::orbit::OrbitSpec {
            center: [0.0; 3],
            up: [0.0, 0.0, 1.0],
            distance: 2.0,
            count: 24,
            elevation_deg: 10.0,
            elevation_max_deg: None,
            start_azimuth_deg: 0.0,
            width: 8,
            height: 8,
            fov_x: 1.0,
        };
        let cams = crate::camera::orbit::orbit_cameras(&spec).unwrap();
        let refs: Vec<&Camera> = cams.iter().collect();
        for seed in 0..5 {
            let picked = spread_indices(&refs, 6, seed);
            assert_eq!(picked.len(), 6);
            assert_eq!(picked, spread_indices(&refs, 6, seed));
            // Cyclic gaps between neighbours on the ring: 4 is perfect, first-k would give 1.
            let gaps: Vec<usize> = (0..6).map(|j| (picked[(j + 1) % 6] + 24 - picked[j]) % 24).collect();
            assert!(gaps.iter().all(|&g| g >= 3), "seed {seed}: {picked:?}");
        }
        assert_eq!(spread_indices(&refs, 30, 0).len(), 24);
    }
}
