//! Matching scene parts to style parts: per-part descriptor statistics from dense
//! features, the paper's cost, a one-to-one assignment, and the assignment JSON.

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use crate::artifact::{FeatureMap, Image, LabelMap, NO_LABEL};
use crate::imaging::hsv::mean_hue_saturation;

/// Sums over a part's pixels of the (optionally unit-normalised) feature vectors:
/// enough for the mean and for the paper's squared-distance cost in closed form.
#[derive(Clone, Debug, PartialEq)]
pub struct PartStats {
    pub pixels: f64,
    pub sum: Vec<f64>,
    /// Sum of squared norms.
    pub sum_sq: f64,
}

impl PartStats {
    pub fn new(dim: usize) -> Self {
        PartStats { pixels: 0.0, sum: vec![0.0; dim], sum_sq: 0.0 }
    }
    pub fn mean(&self) -> Vec<f64> {
        let n = self.pixels.max(1.0);
        self.sum.iter().map(|s| s / n).collect()
    }
}

/// The feature vector of `features` under image pixel (x, y) of a `w` x `h` image: the
/// grid spans the whole image, so a coarse grid is sampled at scaled coordinates.
pub fn feature_at(features: &FeatureMap, x: u32, y: u32, w: u32, h: u32) -> &[f32] {
    let fx = ((x as u64 * 2 + 1) * features.width as u64 / (2 * w as u64)).min(features.width as u64 - 1);
    let fy = ((y as u64 * 2 + 1) * features.height as u64 / (2 * h as u64)).min(features.height as u64 - 1);
    let d = features.dim as usize;
    let i = (fy as usize * features.width as usize + fx as usize) * d;
    &features.data[i..i + d]
}

/// Adds every labelled pixel of `labels` (with coverage >= 0.5 where given) to
/// `stats[part_of(label)]`. With `normalize`, each feature vector is scaled to unit
/// length first, so descriptors of different backends and brightnesses compare.
pub fn accumulate(
    labels: &LabelMap,
    features: &FeatureMap,
    coverage: Option<&[f32]>,
    normalize: bool,
    part_of: impl Fn(u32) -> Option<usize>,
    stats: &mut [PartStats],
) -> Result<()> {
    ensure!(
        features.width > 0 && features.height > 0 && features.dim > 0,
        "feature map '{}' is empty ({}x{}x{})",
        features.name,
        features.width,
        features.height,
        features.dim
    );
    let (w, h) = (labels.width, labels.height);
    let d = features.dim as usize;
    let mut v = vec![0f64; d];
    for y in 0..h {
        for x in 0..w {
            let p = (y * w + x) as usize;
            let l = labels.data[p];
            if l == NO_LABEL || coverage.is_some_and(|c| c[p] < 0.5) {
                continue;
            }
            let Some(k) = part_of(l) else { continue };
            let f = feature_at(features, x, y, w, h);
            let norm = if normalize { f.iter().map(|&a| (a as f64).powi(2)).sum::<f64>().sqrt() } else { 1.0 };
            let inv = if norm > 1e-12 { 1.0 / norm } else { 0.0 };
            for (o, &a) in v.iter_mut().zip(f) {
                *o = a as f64 * inv;
            }
            let s = &mut stats[k];
            s.pixels += 1.0;
            s.sum_sq += v.iter().map(|a| a * a).sum::<f64>();
            for (acc, a) in s.sum.iter_mut().zip(&v) {
                *acc += a;
            }
        }
    }
    Ok(())
}

/// How a scene part P and a style part E are compared.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// sum_{i in P} |D(i) - D(E)|^2 / N_P: the mean squared distance of P's pixels to E's mean.
    SquaredScene,
    /// The paper's form, sum_{i in P} |D(i) - D(E)|^2 / N_E (favours large style parts).
    SquaredStyle,
    /// 1 - cos(D(P), D(E)) of the two mean descriptors.
    Cosine,
}

pub fn cost(p: &PartStats, e: &PartStats, metric: Metric) -> f64 {
    let me = e.mean();
    match metric {
        Metric::SquaredScene | Metric::SquaredStyle => {
            // sum |d_i - m|^2 = sum |d_i|^2 - 2 m . sum d_i + N |m|^2
            let dot: f64 = me.iter().zip(&p.sum).map(|(a, b)| a * b).sum();
            let mm: f64 = me.iter().map(|a| a * a).sum();
            let total = (p.sum_sq - 2.0 * dot + p.pixels * mm).max(0.0);
            let n = if metric == Metric::SquaredScene { p.pixels } else { e.pixels };
            total / n.max(1.0)
        }
        Metric::Cosine => {
            let mp = p.mean();
            let dot: f64 = mp.iter().zip(&me).map(|(a, b)| a * b).sum();
            let na = mp.iter().map(|a| a * a).sum::<f64>().sqrt();
            let nb = me.iter().map(|a| a * a).sum::<f64>().sqrt();
            if na * nb > 1e-12 { 1.0 - dot / (na * nb) } else { 1.0 }
        }
    }
}

/// Minimum-cost one-to-one assignment (Hungarian method with potentials, O(n^2 m)) of
/// rows to columns; with more rows than columns the extra rows get None. Written here
/// rather than taken from `pathfinding` because its kuhn_munkres needs integer weights
/// and our costs are small floats; the matrices are tiny (parts, not pixels).
pub fn assign_one_to_one(cost: &[Vec<f64>]) -> Vec<Option<usize>> {
    let rows = cost.len();
    let cols = cost.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    if rows > cols {
        let t: Vec<Vec<f64>> = (0..cols).map(|j| (0..rows).map(|i| cost[i][j]).collect()).collect();
        let col_of_row = assign_one_to_one(&t);
        let mut out = vec![None; rows];
        for (j, r) in col_of_row.iter().enumerate() {
            if let Some(i) = r {
                out[*i] = Some(j);
            }
        }
        return out;
    }
    // 1-based arrays as in the textbook formulation; p[j] = row matched to column j.
    let (n, m) = (rows, cols);
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; n];
    for j in 1..=m {
        if p[j] != 0 {
            out[p[j] - 1] = Some(j - 1);
        }
    }
    out
}

/// Circular-mean hue (degrees) and mean saturation of each part of a style image,
/// over pixels weighted by the image's alpha (when it has one). None for empty parts.
pub fn part_colors(image: &Image, labels: &LabelMap) -> Result<Vec<Option<(f64, f64)>>> {
    ensure!(
        (image.width, image.height) == (labels.width, labels.height),
        "style labels '{}' are {}x{} but the style image is {}x{}",
        labels.name,
        labels.width,
        labels.height,
        image.width,
        image.height
    );
    ensure!(image.channels >= 3, "the style image has {} channels, needs RGB or RGBA", image.channels);
    let c = image.channels as usize;
    let colors = (0..labels.count)
        .map(|k| {
            let px = labels.data.iter().enumerate().filter(|(_, l)| **l == k).map(|(i, _)| {
                let p = &image.data[i * c..i * c + c];
                ([p[0], p[1], p[2]], if c == 4 { p[3] } else { 1.0 })
            });
            mean_hue_saturation(px).map(|(h, s)| (h as f64 * 360.0, s as f64))
        })
        .collect();
    Ok(colors)
}

/// Whether an image (its covered pixels) is one flat colour: nothing to take parts from.
pub fn is_flat(image: &Image) -> bool {
    let c = image.channels as usize;
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in image.data.chunks_exact(c) {
        if c == 4 && p[3] < 0.5 {
            continue;
        }
        for k in 0..3 {
            let v = p[k.min(c - 1)];
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
    }
    (0..3).all(|k| hi[k] - lo[k] <= 2.0 / 255.0)
}

/// One decision of the matcher: scene part `part` (of view `view`, or of the lifted scene
/// when None) takes the colour of style part `style_part`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    pub view: Option<String>,
    pub part: u32,
    pub style_part: u32,
    pub cost: f64,
    pub hue: f64,
    pub saturation: f64,
    /// The style image the entry came from (set by merges).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// The texture the part takes (a name in `texture_reformer`'s `textures`); the entry's
    /// hue and saturation are then the texture's mean, and colour-only steps leave it alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<String>,
}

/// The assignment JSON of docs/edit-pipeline.md.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
    pub style: String,
    pub entries: Vec<Entry>,
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl Assignment {
    pub fn from_json(v: &serde_json::Value, what: &str) -> Result<Assignment> {
        serde_json::from_value(v.clone())
            .with_context(|| format!("{what} is not an assignment (style, entries, warnings)"))
    }
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("an assignment serialises")
    }
    /// The entry for part `part` of view `view`: the view's own entry first, then the scene's.
    pub fn lookup(&self, view: &str, part: u32) -> Option<&Entry> {
        let own = self.entries.iter().find(|e| e.part == part && e.view.as_deref() == Some(view));
        own.or_else(|| self.entries.iter().find(|e| e.part == part && e.view.is_none()))
    }
}

/// Keeps, for each (view, part), the entry of lower cost (`a` on ties); entries record
/// which style they came from. Warnings of both are kept.
pub fn merge(a: &Assignment, b: &Assignment) -> Assignment {
    let tag = |x: &Assignment| {
        x.entries
            .iter()
            .map(|e| Entry { source: Some(e.source.clone().unwrap_or_else(|| x.style.clone())), ..e.clone() })
            .collect::<Vec<_>>()
    };
    let mut out: Vec<Entry> = tag(a);
    for e in tag(b) {
        match out.iter_mut().find(|o| o.view == e.view && o.part == e.part) {
            Some(o) if e.cost < o.cost => *o = e,
            Some(_) => {}
            None => out.push(e),
        }
    }
    out.sort_by(|x, y| (x.view.as_deref(), x.part).cmp(&(y.view.as_deref(), y.part)));
    let warnings = a.warnings.iter().chain(&b.warnings).cloned().collect();
    Assignment { style: format!("{}+{}", a.style, b.style), entries: out, warnings }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hungarian_finds_the_cheapest_one_to_one_assignment() {
        // Greedy row-by-row would take column 0 for row 0 (cost 1) and pay 100 for row 1.
        let c = vec![vec![1.0, 2.0], vec![1.5, 100.0]];
        assert_eq!(assign_one_to_one(&c), vec![Some(1), Some(0)]);
        // Brute force over all permutations of a 4x4.
        let c: Vec<Vec<f64>> =
            (0..4).map(|i| (0..4).map(|j| ((i * 7 + j * 13) % 11) as f64 + 0.1 * j as f64).collect()).collect();
        let got = assign_one_to_one(&c);
        let got_cost: f64 = got.iter().enumerate().map(|(i, j)| c[i][j.unwrap()]).sum();
        let mut best = f64::INFINITY;
        for a in 0..4 {
            for b in 0..4 {
                for d in 0..4 {
                    for e in 0..4 {
                        let s = [a, b, d, e];
                        if (0..4).all(|x| (0..4).filter(|&y| s[y] == x).count() == 1) {
                            best = best.min((0..4).map(|i| c[i][s[i]]).sum());
                        }
                    }
                }
            }
        }
        assert!((got_cost - best).abs() < 1e-12, "{got_cost} vs {best}");
        // More rows than columns: one row is left out, the others are one-to-one.
        let got = assign_one_to_one(&[vec![0.0], vec![5.0], vec![1.0]]);
        assert_eq!(got, vec![Some(0), None, None]);
    }

    #[test]
    fn squared_cost_in_closed_form_matches_the_pixel_sum() {
        let mut p = PartStats::new(2);
        let px = [[1.0, 0.0], [0.5, 0.5], [0.0, 2.0]];
        for v in px {
            p.pixels += 1.0;
            p.sum_sq += v[0] * v[0] + v[1] * v[1];
            p.sum[0] += v[0];
            p.sum[1] += v[1];
        }
        let e = PartStats { pixels: 2.0, sum: vec![0.4, 0.2], sum_sq: 0.0 };
        let m = [0.2, 0.1];
        let direct: f64 = px.iter().map(|v| (v[0] - m[0]).powi(2) + (v[1] - m[1]).powi(2)).sum();
        assert!((cost(&p, &e, Metric::SquaredScene) - direct / 3.0).abs() < 1e-12);
        assert!((cost(&p, &e, Metric::SquaredStyle) - direct / 2.0).abs() < 1e-12);
        assert!(cost(&p, &p, Metric::Cosine).abs() < 1e-12);
    }

    #[test]
    fn coarse_features_are_sampled_at_scaled_coordinates() {
        // A 2x1 grid over a 4x2 image: pixels x < 2 read cell 0, x >= 2 cell 1.
        let f = FeatureMap { name: "f".into(), width: 2, height: 1, dim: 1, data: vec![3.0, 7.0] };
        let row: Vec<f32> = (0..4).map(|x| feature_at(&f, x, 1, 4, 2)[0]).collect();
        assert_eq!(row, vec![3.0, 3.0, 7.0, 7.0]);
    }

    #[test]
    fn merge_keeps_the_cheaper_entry_and_records_its_style() {
        let e = |part, cost, hue| Entry {
            view: None,
            part,
            style_part: 0,
            cost,
            hue,
            saturation: 0.5,
            source: None,
            texture: None,
        };
        let a = Assignment {
            style: "a".into(),
            entries: vec![e(0, 0.1, 10.0), e(1, 0.9, 20.0)],
            warnings: vec!["w".into()],
        };
        let b = Assignment {
            style: "b".into(),
            entries: vec![e(0, 0.5, 30.0), e(1, 0.2, 40.0), e(2, 1.0, 50.0)],
            warnings: vec![],
        };
        let m = merge(&a, &b);
        let got: Vec<(u32, f64, &str)> =
            m.entries.iter().map(|e| (e.part, e.hue, e.source.as_deref().unwrap())).collect();
        assert_eq!(got, vec![(0, 10.0, "a"), (1, 40.0, "b"), (2, 50.0, "b")]);
        assert_eq!(m.warnings, vec!["w".to_string()]);
        let back = Assignment::from_json(&m.to_json(), "x").unwrap();
        assert_eq!(back, m);
        assert!(Assignment::from_json(&serde_json::json!({"entries": 3}), "input 'a'").is_err());
    }

    #[test]
    fn lookup_prefers_the_views_own_entry_and_flat_images_are_found() {
        let mk = |view: Option<&str>, hue| Entry {
            view: view.map(Into::into),
            part: 1,
            style_part: 0,
            cost: 0.0,
            hue,
            saturation: 1.0,
            source: None,
            texture: None,
        };
        let a = Assignment { style: "s".into(), entries: vec![mk(None, 1.0), mk(Some("v2"), 2.0)], warnings: vec![] };
        assert_eq!(a.lookup("v2", 1).unwrap().hue, 2.0);
        assert_eq!(a.lookup("v0", 1).unwrap().hue, 1.0);
        assert!(a.lookup("v0", 0).is_none());
        let mut img = Image::new(4, 4, 3);
        img.data.fill(0.3);
        assert!(is_flat(&img));
        img.data[5] = 0.9;
        assert!(!is_flat(&img));
    }
}
