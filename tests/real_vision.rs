//! The built-in segmenter and descriptors on a real trained splat with ground-truth part
//! labels (../shared/data/fruit_drops, see its SOURCES.md), rendered from orbit cameras.
//! Floors are below the figures in docs/benchmarks.md ("Segmentation") by a margin.

use std::path::PathBuf;

use iceg_nodes::vision::embed::{EmbedOptions, embed};
use iceg_nodes::vision::embed_eval::matching_accuracy;
use iceg_nodes::vision::segment::{SegmentOptions, segment};
use iceg_nodes::vision::segment_eval::{front_cameras, mean_best_iou, read_point_labels, render_labelled_views};

fn data_dir() -> PathBuf {
    let dir = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    assert!(dir.is_dir(), "shared data folder {} is missing (set ICEG_SHARED_DATA)", dir.display());
    dir
}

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
