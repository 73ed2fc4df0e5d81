//! How good an edit is, measured on held-out cameras (none of them was edited or trained on).
//!
//! Every held-out camera is rendered three ways with the CPU rasteriser over black: the original
//! splat, the edited splat, and the original's Gaussians carrying one-hot part features (the
//! lifted `gaussian_parts`, and the ground truth when given), composited with the colour's own
//! blend weights (see [`crate::edit::part_render`]). A pixel *belongs* to a part when its
//! coverage is at least [`MIN_ALPHA`] and that part supplies at least half of it. Then:
//!
//! - edited area `A` (per view): pixels belonging to an edited part (one named by an assignment
//!   entry with `view: null`).
//! - `containment_psnr_db`: PSNR (peak 1) of the edited render against the original render over
//!   the pixels *outside* `A` dilated by `dilate` pixels (square neighbourhood: edges blend the two
//!   parts, and the dilation keeps that legitimate change out) that either render covers by at
//!   least [`MIN_COVERAGE`] (empty background would only inflate the number), RGB clamped to
//!   0..1, squared errors pooled over all held-out views. Identical pixels give the cap,
//!   [`PSNR_CAP_DB`].
//! - `region_iou`: with `truth`: each edited lifted part stands for the true part most of its
//!   Gaussians carry; `T` = pixels belonging (by the truth render) to one of those true parts;
//!   IoU = |A ∩ T| / |A ∪ T| with the counts pooled over all held-out views (undilated `A`).
//! - `hue_error_deg`: over the *pure* pixels of `A` (coverage at least [`MIN_ALPHA`], the pixel's
//!   part supplies at least [`PURE_SHARE`] of it), the circular distance in degrees between the
//!   edited render's hue and the target hue of the pixel's part, weighted by the pixel's
//!   saturation (the hue of a grey pixel is noise), pooled over views.
//! - `hue_spread_deg`: per edited part and view, the saturation-weighted circular-mean hue of its
//!   pure pixels (views with at least [`MIN_SPREAD_PIXELS`] of them); per part the RMS circular
//!   distance of those means from their circular mean; averaged over the parts seen in at least
//!   two views.
//! - `matched_correctly` / `parts` (with `truth`, `style_truth` and `style_labels`): a scene part
//!   stands for the true part most of its Gaussians carry; a matched style part (an id of the
//!   style image's segmentation `style_labels`) stands for the true style part most of its pixels
//!   carry in `style_truth`. `parts` = the number of true scene parts present; a true part is
//!   matched correctly when at least one entry stands for it and every such entry's style part
//!   stands for the same true part.
//!
//! Keys the node cannot compute (no truth, nothing edited) are JSON null, never made up.

use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use serde_json::{Value, json};

use crate::artifact::{GaussianLabels, LabelMap, NO_LABEL, View};
use crate::edit::part_render::{PartRender, render_parts};
use crate::imaging::hsv::rgb_to_hsv;
use crate::raster::{CpuRasterizer, Rasterizer, RenderSettings};
use crate::splat::Gaussians;

pub const MIN_ALPHA: f32 = 0.5;
pub const PURE_SHARE: f32 = 0.8;
pub const MIN_SPREAD_PIXELS: usize = 10;
pub const PSNR_CAP_DB: f64 = 100.0;
/// Pixels covered less than this in both renders are empty background, left out of containment.
pub const MIN_COVERAGE: f32 = 0.01;

/// One edited part and the colour it should get.
#[derive(Clone, Debug, PartialEq)]
pub struct EditTarget {
    pub part: u32,
    /// The style part it was matched to (None for a colour given directly).
    pub style_part: Option<u32>,
    pub hue_deg: f32,
    pub saturation: f32,
}

/// The entries of an assignment (docs/edit-pipeline.md) that hold for every view (`view` null
/// or absent). Per-view entries cannot be placed on Gaussians and are left out.
pub fn parse_assignment(a: &Value) -> Result<Vec<EditTarget>> {
    let entries = a.get("entries").and_then(Value::as_array).context("assignment has no `entries` list")?;
    let mut out: Vec<EditTarget> = Vec::new();
    for (i, e) in entries.iter().enumerate() {
        if e.get("view").is_some_and(|v| !v.is_null()) {
            continue;
        }
        let num = |k: &str| e.get(k).and_then(Value::as_f64);
        let part =
            e.get("part").and_then(Value::as_u64).with_context(|| format!("assignment entry {i} has no `part`"))?;
        let hue = num("hue").with_context(|| format!("assignment entry {i} has no `hue`"))?;
        let saturation = num("saturation").unwrap_or(1.0);
        ensure!(hue.is_finite() && saturation.is_finite(), "assignment entry {i}: hue or saturation is not finite");
        let style_part = e.get("style_part").and_then(Value::as_u64).map(|s| s as u32);
        let t = EditTarget {
            part: part as u32,
            style_part,
            hue_deg: hue.rem_euclid(360.0) as f32,
            saturation: saturation as f32,
        };
        // Merged assignments hold one entry per part; keep the first should a second slip in.
        if !out.iter().any(|o| o.part == t.part) {
            out.push(t);
        }
    }
    Ok(out)
}

pub struct MetricsInput<'a> {
    pub original: &'a Gaussians,
    pub edited: &'a Gaussians,
    pub heldout: &'a [View],
    pub gaussian_parts: &'a GaussianLabels,
    pub targets: &'a [EditTarget],
    pub truth: Option<&'a GaussianLabels>,
    /// (true style parts, the style image's segmentation), same size.
    pub style: Option<(&'a LabelMap, &'a LabelMap)>,
    pub dilate: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct EditMetrics {
    pub containment_psnr_db: Option<f64>,
    pub region_iou: Option<f64>,
    pub hue_error_deg: Option<f64>,
    pub hue_spread_deg: Option<f64>,
    pub matched_correctly: Option<usize>,
    pub parts: Option<usize>,
}

impl EditMetrics {
    /// The `metrics` JSON; `seconds` is filled with the per-node times the caller has (the engine
    /// owns the clock; an empty object when none were handed over).
    pub fn to_json(&self, seconds: Value) -> Value {
        json!({
            "containment_psnr_db": self.containment_psnr_db,
            "region_iou": self.region_iou,
            "hue_error_deg": self.hue_error_deg,
            "hue_spread_deg": self.hue_spread_deg,
            "matched_correctly": self.matched_correctly,
            "parts": self.parts,
            "seconds": seconds,
        })
    }
}

/// Circular distance between two hues, degrees in 0..=180.
pub fn hue_distance_deg(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Per-view sums, reduced in view order.
#[derive(Default)]
struct ViewStats {
    sq_err: f64,
    err_count: u64,
    inter: u64,
    union: u64,
    hue_err: f64,
    hue_weight: f64,
    /// Per target: (sum of s cos h, sum of s sin h, pixel count).
    part_hue: Vec<(f64, f64, usize)>,
}

fn majority(labels: &[u32], of: impl Iterator<Item = usize>, count: u32) -> Option<u32> {
    let mut votes = vec![0usize; count as usize];
    for i in of {
        if let Some(v) = votes.get_mut(labels[i] as usize) {
            *v += 1;
        }
    }
    let (best, n) = votes.iter().enumerate().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))?;
    (*n > 0).then_some(best as u32)
}

/// `mask` grown by `r` pixels (square neighbourhood), separably.
fn dilate(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let mut rows = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = mask[y * w + a..=y * w + b].iter().any(|&m| m);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).any(|yy| rows[yy * w + x]);
        }
    }
    out
}

/// Colour over black and coverage.
fn render_rgb(g: &Gaussians, view: &View) -> (Vec<f32>, Vec<f32>) {
    let (r, _) = CpuRasterizer.forward(g, &view.camera, &RenderSettings::default(), None);
    (r.color, r.alpha)
}

pub fn compute(m: &MetricsInput) -> Result<EditMetrics> {
    let n = m.original.len();
    ensure!(n > 0, "input 'original' has zero Gaussians");
    // The edited splat may hold more Gaussians (a densified texture stage): every area is the
    // original's, so only its renders are needed.
    ensure!(!m.edited.is_empty(), "input 'edited' has zero Gaussians");
    ensure!(
        m.gaussian_parts.labels.len() == n,
        "input 'gaussian_parts' has {} labels for {n} Gaussians",
        m.gaussian_parts.labels.len()
    );
    if let Some(t) = m.truth {
        ensure!(t.labels.len() == n, "input 'truth' has {} labels for {n} Gaussians", t.labels.len());
    }
    ensure!(!m.heldout.is_empty(), "input 'heldout' holds no cameras");
    for v in m.heldout {
        crate::kinds::render_views::check_camera(&v.name, &v.camera)?;
    }
    for t in m.targets {
        ensure!(
            t.part < m.gaussian_parts.count,
            "assignment names part {} but gaussian_parts has {} parts",
            t.part,
            m.gaussian_parts.count
        );
    }
    // Lifted part -> index into targets, or none.
    let mut target_of = vec![None; m.gaussian_parts.count as usize];
    for (k, t) in m.targets.iter().enumerate() {
        target_of[t.part as usize] = Some(k);
    }
    let true_parts: Option<Vec<u32>> = m.truth.map(|truth| {
        let mut ts: Vec<u32> = m
            .targets
            .iter()
            .filter_map(|t| {
                let of = m.gaussian_parts.labels.iter().enumerate().filter(|(_, l)| **l == t.part).map(|(i, _)| i);
                majority(&truth.labels, of, truth.count)
            })
            .collect();
        ts.sort_unstable();
        ts.dedup();
        ts
    });

    let stats: Vec<ViewStats> = m
        .heldout
        .par_iter()
        .map(|view| {
            let (w, h) = (view.camera.width as usize, view.camera.height as usize);
            let (before, alpha_before) = render_rgb(m.original, view);
            let (after, alpha_after) = render_rgb(m.edited, view);
            let parts = render_parts(m.original, &m.gaussian_parts.labels, m.gaussian_parts.count, &view.camera);
            let owner = parts.dominant(MIN_ALPHA);
            let area: Vec<bool> = owner.iter().map(|&p| p != NO_LABEL && target_of[p as usize].is_some()).collect();
            let grown = dilate(&area, w, h, m.dilate as usize);
            let mut s = ViewStats { part_hue: vec![(0.0, 0.0, 0); m.targets.len()], ..Default::default() };
            for i in 0..w * h {
                if !grown[i] && alpha_before[i].max(alpha_after[i]) >= MIN_COVERAGE {
                    for c in 0..3 {
                        let d = (after[i * 3 + c].clamp(0.0, 1.0) - before[i * 3 + c].clamp(0.0, 1.0)) as f64;
                        s.sq_err += d * d;
                    }
                    s.err_count += 3;
                }
            }
            if let (Some(truth), Some(tp)) = (m.truth, &true_parts) {
                let t_owner = render_parts(m.original, &truth.labels, truth.count, &view.camera).dominant(MIN_ALPHA);
                for i in 0..w * h {
                    let t = t_owner[i] != NO_LABEL && tp.binary_search(&t_owner[i]).is_ok();
                    s.inter += (t && area[i]) as u64;
                    s.union += (t || area[i]) as u64;
                }
            }
            hue_stats(&parts, &owner, &after, &target_of, m.targets, &mut s);
            s
        })
        .collect();

    let sq: f64 = stats.iter().map(|s| s.sq_err).sum();
    let cnt: u64 = stats.iter().map(|s| s.err_count).sum();
    let containment = (cnt > 0).then(|| {
        let mse = sq / cnt as f64;
        if mse <= 0.0 { PSNR_CAP_DB } else { (-10.0 * mse.log10()).min(PSNR_CAP_DB) }
    });
    let region_iou = m.truth.and_then(|_| {
        let (i, u): (u64, u64) = stats.iter().fold((0, 0), |a, s| (a.0 + s.inter, a.1 + s.union));
        (u > 0).then(|| i as f64 / u as f64)
    });
    let hw: f64 = stats.iter().map(|s| s.hue_weight).sum();
    let hue_error = (hw > 0.0).then(|| stats.iter().map(|s| s.hue_err).sum::<f64>() / hw);
    let spread = hue_spread(&stats, m.targets.len());
    let (matched, parts) = match (m.truth, m.style) {
        (Some(truth), Some((style_truth, style_labels))) => {
            let (a, b) = matched_correctly(m, truth, style_truth, style_labels)?;
            (Some(a), Some(b))
        }
        _ => (None, None),
    };
    Ok(EditMetrics {
        containment_psnr_db: containment,
        region_iou,
        hue_error_deg: hue_error,
        hue_spread_deg: spread,
        matched_correctly: matched,
        parts,
    })
}

fn hue_stats(
    parts: &PartRender,
    owner: &[u32],
    after: &[f32],
    target_of: &[Option<usize>],
    targets: &[EditTarget],
    s: &mut ViewStats,
) {
    for (i, &p) in owner.iter().enumerate() {
        let Some(k) = (p != NO_LABEL).then(|| target_of[p as usize]).flatten() else {
            continue;
        };
        let (_, share) = parts.top(i);
        if share < PURE_SHARE * parts.alpha[i] {
            continue;
        }
        let rgb = [0, 1, 2].map(|c| after[i * 3 + c].clamp(0.0, 1.0));
        let [hue, sat, _] = rgb_to_hsv(rgb);
        let hue_deg = hue * 360.0;
        let weight = sat as f64;
        s.hue_err += weight * hue_distance_deg(hue_deg, targets[k].hue_deg) as f64;
        s.hue_weight += weight;
        let angle = (hue_deg as f64).to_radians();
        let e = &mut s.part_hue[k];
        e.0 += weight * angle.cos();
        e.1 += weight * angle.sin();
        e.2 += 1;
    }
}

fn hue_spread(stats: &[ViewStats], targets: usize) -> Option<f64> {
    let mut per_part = Vec::new();
    for k in 0..targets {
        let means: Vec<f64> = stats
            .iter()
            .filter(|s| s.part_hue[k].2 >= MIN_SPREAD_PIXELS && (s.part_hue[k].0, s.part_hue[k].1) != (0.0, 0.0))
            .map(|s| s.part_hue[k].1.atan2(s.part_hue[k].0))
            .collect();
        if means.len() < 2 {
            continue;
        }
        let (cx, cy) = means.iter().fold((0.0, 0.0), |a, m| (a.0 + m.cos(), a.1 + m.sin()));
        let centre = cy.atan2(cx).to_degrees() as f32;
        let ms: f64 = means.iter().map(|m| (hue_distance_deg(m.to_degrees() as f32, centre) as f64).powi(2)).sum();
        per_part.push((ms / means.len() as f64).sqrt());
    }
    (!per_part.is_empty()).then(|| per_part.iter().sum::<f64>() / per_part.len() as f64)
}

fn matched_correctly(
    m: &MetricsInput,
    truth: &GaussianLabels,
    style_truth: &LabelMap,
    style_labels: &LabelMap,
) -> Result<(usize, usize)> {
    ensure!(
        (style_truth.width, style_truth.height) == (style_labels.width, style_labels.height),
        "style_truth is {}x{} but style_labels is {}x{}",
        style_truth.width,
        style_truth.height,
        style_labels.width,
        style_labels.height
    );
    let mut present = vec![false; truth.count as usize];
    for &l in &truth.labels {
        if let Some(p) = present.get_mut(l as usize) {
            *p = true;
        }
    }
    // Per true scene part: Some(true) all entries right so far, Some(false) one was wrong.
    let mut verdict: Vec<Option<bool>> = vec![None; truth.count as usize];
    for t in m.targets {
        let of = m.gaussian_parts.labels.iter().enumerate().filter(|(_, l)| **l == t.part).map(|(i, _)| i);
        let Some(scene_true) = majority(&truth.labels, of, truth.count) else {
            continue;
        };
        let style_true = t.style_part.and_then(|sp| {
            let of = style_labels.data.iter().enumerate().filter(|(_, l)| **l == sp).map(|(i, _)| i);
            majority(&style_truth.data, of, style_truth.count)
        });
        let right = style_true == Some(scene_true);
        let v = &mut verdict[scene_true as usize];
        *v = Some(v.unwrap_or(true) && right);
    }
    let parts = present.iter().filter(|&&p| p).count();
    let correct = verdict.iter().zip(&present).filter(|(v, p)| **p && **v == Some(true)).count();
    Ok((correct, parts))
}

/// The map of `maps` named `name`, or the only one.
pub fn pick_map<'a>(maps: &'a [LabelMap], name: &str, port: &str) -> Result<&'a LabelMap> {
    if let Some(m) = maps.iter().find(|m| m.name == name) {
        return Ok(m);
    }
    match maps {
        [only] => Ok(only),
        [] => bail!("input '{port}' holds no label map"),
        _ => bail!(
            "input '{port}' has no map named '{name}' (it has {})",
            maps.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(", ")
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::demo_scene::{BALL, BOX, DemoOptions, DemoScene, build};
    use crate::imaging::hsv::hsv_to_rgb;
    use crate::splat::SH_C0;

    fn scene() -> DemoScene {
        build(&DemoOptions { views: 8, width: 64, height: 48, style_width: 48, style_height: 36, seed: 0 }).unwrap()
    }

    /// The scene with the box's Gaussians set to `hue_deg` at saturation 0.6, value kept.
    fn recolour_box(s: &DemoScene, hue_deg: f32) -> Gaussians {
        let mut g = s.splat.clone();
        for (i, &l) in s.truth.labels.iter().enumerate() {
            if l == BOX {
                let rgb = [0, 1, 2].map(|c| (SH_C0 as f32) * g.sh[i * 3 + c] + 0.5);
                let v = rgb_to_hsv(rgb)[2];
                let new = hsv_to_rgb([hue_deg / 360.0, 0.6, v]);
                for (dc, c) in g.sh[i * 3..i * 3 + 3].iter_mut().zip(new) {
                    *dc = (c - 0.5) / SH_C0 as f32;
                }
            }
        }
        g
    }

    fn target(hue: f32, style_part: u32) -> EditTarget {
        EditTarget { part: BOX, style_part: Some(style_part), hue_deg: hue, saturation: 0.6 }
    }

    #[test]
    fn recolouring_one_part_is_contained_aligned_and_on_hue() {
        let s = scene();
        let edited = recolour_box(&s, 200.0);
        let targets = [target(200.0, BOX)];
        let style = (&s.style_truth, &s.style_truth);
        let input = MetricsInput {
            original: &s.splat,
            edited: &edited,
            heldout: &s.views,
            gaussian_parts: &s.truth,
            targets: &targets,
            truth: Some(&s.truth),
            style: Some(style),
            dilate: 2,
        };
        let m = compute(&input).unwrap();
        assert!(m.containment_psnr_db.unwrap() > 60.0, "{m:?}");
        assert!(m.region_iou.unwrap() > 0.999, "{m:?}");
        assert!(m.hue_error_deg.unwrap() < 3.0, "{m:?}");
        assert!(m.hue_spread_deg.unwrap() < 2.0, "{m:?}");
        assert_eq!((m.matched_correctly, m.parts), (Some(1), Some(4)));

        // A target 30 degrees off reads as a 30 degree error; the wrong style part as a miss.
        let off = [target(230.0, 0)];
        let m = compute(&MetricsInput { targets: &off, ..input }).unwrap();
        let e = m.hue_error_deg.unwrap();
        assert!((e - 30.0).abs() < 3.0, "{e}");
        assert_eq!(m.matched_correctly, Some(0));

        // Changing pixels outside the named part drags containment down.
        let none_named = [EditTarget { part: 1, ..target(200.0, BOX) }];
        let m = compute(&MetricsInput { targets: &none_named, ..input }).unwrap();
        assert!(m.containment_psnr_db.unwrap() < 40.0, "{m:?}");

        // A lifted part that also swallowed the ball: IoU drops below 1 by the ball's share.
        let mut merged = s.truth.clone();
        merged.labels.iter_mut().filter(|l| **l == BALL).for_each(|l| *l = BOX);
        let m = compute(&MetricsInput { gaussian_parts: &merged, ..input }).unwrap();
        let iou = m.region_iou.unwrap();
        assert!(iou > 0.3 && iou < 0.9, "{m:?}");

        // Nothing changed: the cap; no truth: null IoU and match counts.
        let m = compute(&MetricsInput { edited: &s.splat, truth: None, style: None, ..input }).unwrap();
        assert_eq!(m.containment_psnr_db, Some(PSNR_CAP_DB));
        assert_eq!((m.region_iou, m.matched_correctly, m.parts), (None, None, None));
        let j = m.to_json(json!({}));
        let keys: Vec<&str> = j.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "containment_psnr_db",
                "hue_error_deg",
                "hue_spread_deg",
                "matched_correctly",
                "parts",
                "region_iou",
                "seconds"
            ]
        );
    }

    #[test]
    fn assignment_entries_for_every_view_are_read_and_bad_ones_named() {
        let a = json!({"style": "style", "entries": [
            {"view": null, "part": 2, "style_part": 1, "cost": 0.1, "hue": 372.0, "saturation": 0.5},
            {"view": "v1", "part": 3, "style_part": 0, "cost": 0.1, "hue": 10.0, "saturation": 0.5},
            {"part": 1, "hue": 90.0}
        ]});
        let t = parse_assignment(&a).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0], EditTarget { part: 2, style_part: Some(1), hue_deg: 12.0, saturation: 0.5 });
        assert_eq!(t[1].style_part, None);
        let err = parse_assignment(&json!({"entries": [{"hue": 1.0}]})).unwrap_err().to_string();
        assert!(err.contains("entry 0") && err.contains("part"), "{err}");
        assert!(parse_assignment(&json!({})).is_err());
        assert_eq!(hue_distance_deg(350.0, 10.0), 20.0);
        assert_eq!(dilate(&[false, true, false, false], 4, 1, 1), [true, true, true, false]);
    }

    #[test]
    fn mismatched_inputs_are_errors_naming_the_port() {
        let s = scene();
        let short = GaussianLabels { count: 4, labels: vec![0; 3] };
        let input = MetricsInput {
            original: &s.splat,
            edited: &s.splat,
            heldout: &s.views,
            gaussian_parts: &short,
            targets: &[],
            truth: None,
            style: None,
            dilate: 2,
        };
        assert!(compute(&input).unwrap_err().to_string().contains("gaussian_parts"));
        let bad_part = [EditTarget { part: 9, ..target(1.0, 0) }];
        let e = compute(&MetricsInput { gaussian_parts: &s.truth, targets: &bad_part, ..input }).unwrap_err();
        assert!(e.to_string().contains("part 9"), "{e}");
    }
}
