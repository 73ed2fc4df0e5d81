use anyhow::{Result, ensure};
use rand::{RngCore, SeedableRng};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, View};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum SampleMode {
    /// Evenly spaced through the input order.
    Even,
    /// Uniformly at random from `seed`.
    Random,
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
    /// Seed of `random` mode.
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

/// Indices (ascending) of `k` of `n` items; deterministic for a mode and seed. `1 <= k <= n`.
pub fn sample_indices(n: usize, k: usize, mode: SampleMode, seed: u64) -> Vec<usize> {
    match mode {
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
evenly spaced through the input order or seeded-random; the kept views stay in input order.";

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
        let kept: Vec<View> = sample_indices(n, k, p.mode, p.seed).into_iter().map(|i| views[i].clone()).collect();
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
}
