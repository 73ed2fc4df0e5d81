//! The built-in segmenter: parts of an image without any model download.
//!
//! Steps: Lab planes and silhouette ([`super::lab`]), bilateral smoothing
//! ([`super::segment_smooth`]), Felzenszwalb-Huttenlocher graph segmentation
//! ([`super::segment_graph`]), greedy region merging down to `parts`
//! ([`super::segment_merge`]) with boundary strength from HED edges when given.
//!
//! Output rules (what downstream nodes can rely on):
//! - Pixels outside the silhouette (alpha < 0.5 in an RGBA or grey+alpha image) get
//!   [`NO_LABEL`]; `parts` counts object parts only. Images without alpha are all object.
//! - Part ids are `0..count` in decreasing area order (ties: first pixel in raster order).
//! - `count` is `parts`, or fewer when the image has fewer distinct regions: a flat
//!   one-colour image gives one part (count 1). That is a result, not an error; a matcher
//!   that needs several style parts decides whether one is enough.
//! - An image with no foreground pixel at all is an error naming the image.

use std::collections::BTreeMap;

use anyhow::{Result, ensure};

use super::lab::to_lab;
use super::segment_graph::felzenszwalb;
use super::segment_merge::{Boundary, Region, merge_regions};
use super::segment_smooth::bilateral;
use crate::artifact::{Image, LabelMap, NO_LABEL};

/// Settings of the built-in segmenter.
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentOptions {
    /// Parts wanted (object parts; background is not counted).
    pub parts: u32,
    /// FH scale at 200x200 pixels; scaled with the square root of the foreground area so
    /// other sizes give similar parts.
    pub graph_k: f32,
    /// Bilateral smoothing passes before the graph.
    pub smoothing_passes: u32,
    /// Smallest FH component, as a fraction of the foreground (tiny specks are merged first).
    pub min_region_fraction: f32,
}

impl Default for SegmentOptions {
    fn default() -> Self {
        SegmentOptions { parts: 6, graph_k: 300.0, smoothing_passes: 2, min_region_fraction: 0.002 }
    }
}

/// Lab step across a boundary that counts as fully sharp when no HED edges are given.
const SHARP_LAB_STEP: f32 = 25.0;

/// Parts of `img` as a label map named `name`. `edges`, when given, is an edge strength in
/// 0..1 per pixel at the image's size (HED), used as the boundary strength in merging.
pub fn segment(img: &Image, name: &str, opts: &SegmentOptions, edges: Option<&[f32]>) -> Result<LabelMap> {
    ensure!(opts.parts >= 1, "parts must be at least 1 (got {})", opts.parts);
    let lab = to_lab(img, name)?;
    let n = lab.len();
    if let Some(e) = edges {
        ensure!(e.len() == n, "edge map for '{name}' has {} values for {} pixels", e.len(), n);
    }
    let fg_count = (0..n).filter(|&i| lab.is_foreground(i)).count();
    ensure!(fg_count > 0, "image '{name}' has no foreground pixel (alpha >= 0.5): nothing to segment");
    let smooth = bilateral(&lab, opts.smoothing_passes);
    let scale = (fg_count as f32 / 40_000.0).sqrt();
    let min_size = ((opts.min_region_fraction * fg_count as f32) as u32).max(4);
    let mut forest = felzenszwalb(&smooth, opts.graph_k * scale.max(0.1), min_size);

    // Dense region ids over FH roots, in raster order of first pixel.
    let mut region_of = vec![u32::MAX; n];
    let mut root_region: BTreeMap<u32, u32> = BTreeMap::new();
    let mut regions: Vec<Region> = Vec::new();
    for (i, region) in region_of.iter_mut().enumerate() {
        if !lab.is_foreground(i) {
            continue;
        }
        let root = forest.find(i as u32);
        let next = root_region.len() as u32;
        let r = *root_region.entry(root).or_insert(next);
        if r as usize == regions.len() {
            regions.push(Region::default());
        }
        *region = r;
        let reg = &mut regions[r as usize];
        reg.size += 1.0;
        // Means of the unsmoothed colours: smoothing is for finding edges only.
        for (sum, v) in reg.sum.iter_mut().zip(lab.lab(i)) {
            *sum += v as f64;
        }
        reg.pos[0] += (i % lab.width) as f64;
        reg.pos[1] += (i / lab.width) as f64;
    }
    let (w, h) = (lab.width, lab.height);
    let mut boundaries: BTreeMap<(u32, u32), Boundary> = BTreeMap::new();
    let mut add = |i: usize, j: usize| {
        let (ra, rb) = (region_of[i], region_of[j]);
        if ra == u32::MAX || rb == u32::MAX || ra == rb {
            return;
        }
        let s = match edges {
            Some(e) => e[i].max(e[j]).clamp(0.0, 1.0),
            None => (smooth.dist2(i, j).sqrt() / SHARP_LAB_STEP).min(1.0),
        };
        let b = boundaries.entry((ra.min(rb), ra.max(rb))).or_default();
        b.length += 1.0;
        b.strength += s as f64;
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                add(i, i + 1);
            }
            if y + 1 < h {
                add(i, i + w);
            }
        }
    }
    let diagonal = ((w * w + h * h) as f64).sqrt();
    let into = merge_regions(regions, boundaries, opts.parts as usize, diagonal);

    // Final parts by decreasing area, ties by first pixel.
    let mut area: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
    for (i, &r) in region_of.iter().enumerate() {
        if r != u32::MAX {
            let e = area.entry(into[r as usize]).or_insert((0.0, i));
            e.0 += 1.0;
        }
    }
    let mut order: Vec<(u32, f64, usize)> = area.into_iter().map(|(r, (a, first))| (r, a, first)).collect();
    order.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.2.cmp(&y.2)));
    let mut part_of: BTreeMap<u32, u32> = BTreeMap::new();
    for (id, (r, _, _)) in order.iter().enumerate() {
        part_of.insert(*r, id as u32);
    }
    let mut map = LabelMap::new(name, img.width, img.height, order.len() as u32);
    for (d, &r) in map.data.iter_mut().zip(&region_of) {
        *d = if r == u32::MAX { NO_LABEL } else { part_of[&into[r as usize]] };
    }
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::segment_eval::{best_match_iou, mean_best_iou, synthetic_scene};

    fn opts(parts: u32) -> SegmentOptions {
        SegmentOptions { parts, ..SegmentOptions::default() }
    }

    #[test]
    fn textured_shapes_give_their_parts() {
        for shapes in [2, 4, 5] {
            let (img, truth) = synthetic_scene(160, 120, shapes, false);
            let map = segment(&img, "synthetic", &opts(shapes as u32 + 1), None).unwrap();
            assert_eq!(map.count, shapes as u32 + 1, "{shapes} shapes");
            let ious = best_match_iou(&map, &truth).unwrap();
            let worst = ious.iter().flatten().fold(1.0f64, |a, &b| a.min(b));
            // Floor: every true part is found with IoU >= 0.9 (edges are antialias-free here).
            assert!(worst >= 0.9, "{shapes} shapes: per-part IoU {ious:?}");
        }
    }

    #[test]
    fn rgba_background_is_no_label_and_not_counted() {
        let (img, truth) = synthetic_scene(120, 120, 3, true);
        let map = segment(&img, "view", &opts(3), None).unwrap();
        assert_eq!(map.count, 3);
        for (p, t) in map.data.iter().zip(&truth.data) {
            assert_eq!(*p == NO_LABEL, *t == NO_LABEL);
        }
        assert!(mean_best_iou(&map, &truth).unwrap() >= 0.9);
        // Decreasing area order.
        let area = |k: u32| map.data.iter().filter(|&&l| l == k).count();
        assert!(area(0) >= area(1) && area(1) >= area(2));
    }

    #[test]
    fn fewer_distinct_regions_than_asked_gives_fewer_parts() {
        let (img, _) = synthetic_scene(100, 100, 2, false);
        let map = segment(&img, "few", &opts(8), None).unwrap();
        assert!(map.count <= 4, "3 true regions, asked 8, got {}", map.count);
        let mut flat = Image::new(64, 48, 3);
        flat.data.iter_mut().for_each(|v| *v = 0.4);
        let map = segment(&flat, "style", &opts(6), None).unwrap();
        assert_eq!(map.count, 1);
        assert!(map.data.iter().all(|&l| l == 0));
    }

    #[test]
    fn bad_images_are_errors_naming_them() {
        let empty = Image::new(8, 8, 4);
        let e = segment(&empty, "cam3", &opts(4), None).unwrap_err().to_string();
        assert!(e.contains("cam3") && e.contains("foreground"), "{e}");
        let mut nan = Image::new(4, 4, 3);
        nan.data[5] = f32::NAN;
        assert!(segment(&nan, "nan_img", &opts(4), None).unwrap_err().to_string().contains("nan_img"));
        assert!(segment(&Image::new(4, 4, 3), "x", &opts(0), None).is_err());
    }

    #[test]
    fn deterministic() {
        let (img, _) = synthetic_scene(90, 70, 4, false);
        let a = segment(&img, "d", &opts(5), None).unwrap();
        let b = segment(&img, "d", &opts(5), None).unwrap();
        assert_eq!(a, b);
    }
}
