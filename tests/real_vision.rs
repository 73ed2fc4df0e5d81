//! The built-in segmenter and descriptors on a real trained splat with ground-truth part
//! labels (../shared/data/fruit_drops, see its SOURCES.md), rendered from orbit cameras.
//! Floors are below the figures in docs/benchmarks.md ("Segmentation") by a margin.

use iceg_nodes::vision::embed::{EmbedOptions, embed};
use iceg_nodes::vision::embed_eval::matching_accuracy;
use iceg_nodes::vision::segment::{SegmentOptions, segment};
use iceg_nodes::vision::segment_eval::{front_cameras, mean_best_iou, read_point_labels, render_labelled_views};
mod support;
use support::data_dir;

fn fruit_drops_views() -> Vec<(iceg_nodes::artifact::Image, iceg_nodes::artifact::LabelMap)> {
    let dir = data_dir().join("fruit_drops");
    let (g, _) = iceg_nodes::splat::read(&dir.join("fruit_drops_minimal.ply")).unwrap();
    let labels = read_point_labels(&dir.join("fruit_drops_minimal.json")).unwrap();
    let count = labels.iter().max().unwrap() + 1;
    let cams = front_cameras(&g, 6, 200).unwrap();
    render_labelled_views(&g, &labels, count, &cams).unwrap()
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn builtin_segmenter_finds_fruit_drops_parts() {
    let views = fruit_drops_views();
    let mut total = 0.0;
    for (img, truth) in &views {
        let map = segment(img, "v", &SegmentOptions { parts: truth.count, ..Default::default() }, None).unwrap();
        total += mean_best_iou(&map, truth).unwrap();
    }
    let miou = total / views.len() as f64;
    assert!(miou >= MIOU_FLOOR, "fruit_drops builtin mIoU {miou:.3} < {MIOU_FLOOR}");
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn builtin_descriptors_match_fruit_drops_parts_across_views() {
    let views = fruit_drops_views();
    let feats: Vec<_> =
        views.iter().map(|(img, l)| embed(img, "v", Some(l), None, &EmbedOptions::default()).unwrap()).collect();
    let (mut correct, mut total) = (0, 0);
    for a in 0..views.len() {
        for b in 0..views.len() {
            if a != b {
                let (c, t) = matching_accuracy(&feats[a], &views[a].1, &feats[b], &views[b].1);
                correct += c;
                total += t;
            }
        }
    }
    let acc = correct as f64 / total as f64;
    assert!(acc >= MATCH_FLOOR, "fruit_drops part matching accuracy {acc:.3} < {MATCH_FLOOR}");
}

/// Measured 0.393 (docs/benchmarks.md, same 6 views at 200 px).
const MIOU_FLOOR: f64 = 0.33;
/// Measured 210/240 = 0.875 with ground-truth part maps as labels.
const MATCH_FLOOR: f64 = 0.8;

#[test]
#[ignore = "needs ../shared/data and ../shared/models; run by .ci/run"]
fn hed_edges_are_strong_on_fruit_drops_letter_outlines() {
    let hed_path = data_dir().join("../models/vgg16_hed.safetensors");
    let hed = iceg_nodes::vision::hed::Hed::load(&hed_path).unwrap();
    let views = fruit_drops_views();
    let (img, _) = &views[0];
    let edges = hed.edges(img, 160).unwrap();
    assert_eq!(edges.len(), img.pixel_count());
    assert!(edges.iter().all(|e| (0.0..=1.0).contains(e)));
    // Lightness steps (dark letters on the light plate) against flat areas.
    let w = img.width as usize;
    let lum = |i: usize| img.data[i * 4] + img.data[i * 4 + 1] + img.data[i * 4 + 2];
    let (mut on, mut n_on, mut off, mut n_off) = (0.0, 0, 0.0, 0);
    for y in 1..img.height as usize - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            if img.data[i * 4 + 3] < 0.5 {
                continue;
            }
            let g = (lum(i + 1) - lum(i - 1)).abs() + (lum(i + w) - lum(i - w)).abs();
            if g > 0.6 {
                (on, n_on) = (on + edges[i], n_on + 1);
            } else if g < 0.05 {
                (off, n_off) = (off + edges[i], n_off + 1);
            }
        }
    }
    let (on, off) = (on / n_on as f32, off / n_off as f32);
    assert!(n_on > 100 && on > 2.0 * off, "HED mean {on} on {n_on} outline pixels vs {off} on {n_off} flat ones");
}
