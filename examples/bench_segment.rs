//! Segmentation benchmark: the built-in segmenter (with and without HED edges) against
//! ground-truth parts, and its speed.
//!
//!   ICEG_SHARED_DATA=/work/shared/data cargo run --release --example bench_segment -- [--views N] [--size PX] [--dump DIR]
//!
//! Real data: fruit_drops (a trained splat with per-Gaussian part labels) rendered from
//! orbit cameras; ground-truth maps come from one-hot labels rendered through the
//! rasteriser's feature channels. Synthetic: textured rectangles and discs.
//! Score: mean over ground-truth parts of the best-matching predicted part's IoU.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use iceg_nodes::artifact::{Image, LabelMap, NO_LABEL};
use iceg_nodes::vision::embed::{EmbedOptions, embed};
use iceg_nodes::vision::embed_eval::matching_accuracy;
use iceg_nodes::vision::hed::Hed;
use iceg_nodes::vision::segment::{SegmentOptions, segment};
use iceg_nodes::vision::segment_eval::{
    front_cameras, mean_best_iou, read_point_labels, render_labelled_views, synthetic_scene,
};
use iceg_nodes::vision::vgg::Vgg16;

fn arg<T: std::str::FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn data_dir() -> PathBuf {
    std::env::var_os("ICEG_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/work/shared/data"))
}

/// fruit_drops with its ground-truth part per Gaussian.
pub fn fruit_drops(dir: &Path) -> Result<(iceg_nodes::splat::Gaussians, Vec<u32>)> {
    let (g, _) = iceg_nodes::splat::read(&dir.join("fruit_drops/fruit_drops_minimal.ply"))?;
    Ok((g, read_point_labels(&dir.join("fruit_drops/fruit_drops_minimal.json"))?))
}

fn label_png(map: &LabelMap, path: &Path) -> Result<()> {
    let mut img = Image::new(map.width, map.height, 3);
    for (i, &l) in map.data.iter().enumerate() {
        let c = if l == NO_LABEL {
            [0.0; 3]
        } else {
            let h = ((l + 1).wrapping_mul(2_654_435_761) >> 8) as f32;
            [(h % 251.0) / 251.0, (h % 241.0) / 241.0, (h % 239.0) / 239.0]
        };
        img.data[i * 3..i * 3 + 3].copy_from_slice(&c);
    }
    iceg_nodes::imaging::io::write_image(&img, path, false)
}

fn main() -> Result<()> {
    let views: usize = arg("--views", 6);
    let size: u32 = arg("--size", 200);
    let dump: Option<PathBuf> =
        arg::<String>("--dump", String::new()).parse().ok().filter(|p: &PathBuf| !p.as_os_str().is_empty());
    let dir = data_dir();
    let hed_path = dir.join("../models/vgg16_hed.safetensors");
    let hed = Hed::load(&hed_path).ok();
    if hed.is_none() {
        eprintln!("no HED weights at {} (HED rows skipped)", hed_path.display());
    }
    println!("threads: {}", rayon::current_num_threads());

    // Synthetic.
    let mut syn = Vec::new();
    for shapes in [2, 3, 4, 5] {
        let (img, truth) = synthetic_scene(size, size, shapes, false);
        let map = segment(&img, "syn", &SegmentOptions { parts: shapes as u32 + 1, ..Default::default() }, None)?;
        syn.push(mean_best_iou(&map, &truth)?);
    }
    println!(
        "synthetic (2..5 shapes + background), builtin: mIoU {:?}",
        syn.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>()
    );

    // fruit_drops.
    let (g, labels) = fruit_drops(&dir)?;
    let count = labels.iter().max().map_or(0, |m| m + 1);
    let cams = front_cameras(&g, views, size)?;
    let rendered = render_labelled_views(&g, &labels, count, &cams)?;
    let parts_wanted = arg("--parts", 0u32);
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    let mut hed_ms = Vec::new();
    for with_hed in [false, true] {
        if with_hed && hed.is_none() {
            continue;
        }
        let (mut ious, mut ms) = (Vec::new(), Vec::new());
        for (v, (img, truth)) in rendered.iter().enumerate() {
            let present = {
                let mut seen = vec![false; count as usize];
                truth.data.iter().filter(|&&l| l != NO_LABEL).for_each(|&l| seen[l as usize] = true);
                seen.iter().filter(|&&s| s).count() as u32
            };
            let parts = if parts_wanted > 0 { parts_wanted } else { present };
            let t0 = Instant::now();
            let edges = if with_hed {
                let t = Instant::now();
                let e = hed.as_ref().unwrap().edges(img, 160)?;
                hed_ms.push(t.elapsed().as_secs_f64() * 1e3);
                Some(e)
            } else {
                None
            };
            let map = segment(img, "v", &SegmentOptions { parts, ..Default::default() }, edges.as_deref())?;
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
            ious.push(mean_best_iou(&map, truth)?);
            if let Some(d) = &dump {
                std::fs::create_dir_all(d)?;
                iceg_nodes::imaging::io::write_image(img, &d.join(format!("view{v}.png")), false)?;
                label_png(truth, &d.join(format!("view{v}_truth.png")))?;
                label_png(&map, &d.join(format!("view{v}_{}.png", if with_hed { "hed" } else { "builtin" })))?;
            }
        }
        let mean = ious.iter().sum::<f64>() / ious.len() as f64;
        let t = ms.iter().sum::<f64>() / ms.len() as f64;
        println!(
            "fruit_drops {views} views {size}px, builtin{}: mIoU {mean:.3} (per view {:?}), {t:.0} ms/view",
            if with_hed { "+HED" } else { "" },
            ious.iter().map(|v| format!("{v:.2}")).collect::<Vec<_>>()
        );
        rows.push((if with_hed { "builtin+HED".into() } else { "builtin".into() }, mean, t));
    }
    if !hed_ms.is_empty() {
        println!("HED at 160 px longest side: {:.0} ms/view", hed_ms.iter().sum::<f64>() / hed_ms.len() as f64);
    }
    let _ = rows;

    // Descriptors: part matching across views (ground-truth parts in both views; each part
    // of view a matched to the nearest part mean of view b).
    let vgg = Vgg16::load(&hed_path).ok();
    for (label, with_labels, with_vgg) in [
        ("colour+texture+place", false, false),
        ("+ part geometry (labels)", true, false),
        ("+ part geometry + VGG", true, true),
    ] {
        if with_vgg && vgg.is_none() {
            continue;
        }
        let t0 = Instant::now();
        let feats: Vec<_> = rendered
            .iter()
            .map(|(img, l)| {
                embed(
                    img,
                    "v",
                    with_labels.then_some(l),
                    if with_vgg { vgg.as_ref() } else { None },
                    &EmbedOptions::default(),
                )
            })
            .collect::<Result<_>>()?;
        let ms = t0.elapsed().as_secs_f64() * 1e3 / rendered.len() as f64;
        let (mut correct, mut total) = (0, 0);
        for a in 0..rendered.len() {
            for b in 0..rendered.len() {
                if a != b {
                    let (c, t) = matching_accuracy(&feats[a], &rendered[a].1, &feats[b], &rendered[b].1);
                    correct += c;
                    total += t;
                }
            }
        }
        println!(
            "fruit_drops part matching across views, {label}: {correct}/{total} = {:.3}, embed {ms:.0} ms/view",
            correct as f64 / total as f64
        );
    }
    Ok(())
}
