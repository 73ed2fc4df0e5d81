//! Texture synthesis benchmark: seam energy of image quilting (minimum-error cuts) against a
//! naive tiling and a random-patch placement without cuts, its speed, and a contact sheet.
//!
//!   ICEG_SHARED_DATA=/work/shared/data cargo run --release --example bench_texture -- \
//!       [--source PX] [--canvas PX] [--patch PX] [--repeats N] [--sheet FILE]
//!
//! Each texture of `styles/` is scaled to `source` x `source` (default 256) and expanded to a
//! `canvas` x `canvas` (default 512) canvas. Seam figures (edit/texture/seam.rs): the mean RGB
//! step across pairs of neighbouring canvas pixels that were not neighbours in the source,
//! over the source's own mean neighbour step (1 = as smooth as the texture), and the share of
//! seam steps above the source's 95th percentile step (0.05 = like the texture).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use iceg_nodes::artifact::Image;
use iceg_nodes::edit::texture::quilt::{QuiltOptions, Synthesis, naive_tiling, quilt};
use iceg_nodes::edit::texture::seam::{SeamStats, seam_stats};
use iceg_nodes::edit::texture::source::TextureSource;
use iceg_nodes::imaging::io::{read_image, write_image};
use iceg_nodes::imaging::resample::resize;

fn arg<T: std::str::FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn to_rgb(img: &Image) -> Image {
    let c = img.channels as usize;
    let mut out = Image::new(img.width, img.height, 3);
    for (o, p) in out.data.chunks_exact_mut(3).zip(img.data.chunks_exact(c)) {
        o.copy_from_slice(&[p[0], p[1.min(c - 1)], p[2.min(c - 1)]]);
    }
    out
}

/// Pastes `img` (RGB) into `sheet` at (x0, y0).
fn blit(sheet: &mut Image, img: &Image, x0: usize, y0: usize) {
    let sw = sheet.width as usize;
    for y in 0..img.height as usize {
        for x in 0..img.width as usize {
            let s = (y * img.width as usize + x) * 3;
            let d = ((y0 + y) * sw + x0 + x) * 3;
            sheet.data[d..d + 3].copy_from_slice(&img.data[s..s + 3]);
        }
    }
}

fn row(name: &str, method: &str, s: &SeamStats, ms: Option<f64>) {
    let ms = ms.map_or("-".to_string(), |m| format!("{m:.0}"));
    println!(
        "| {name} | {method} | {:.2} | {:.3} | {} | {:.2} | {ms} |",
        s.ratio, s.above_p95, s.seam_pairs, s.distinct_sources
    );
}

fn main() -> Result<()> {
    let data = PathBuf::from(std::env::var("ICEG_SHARED_DATA").unwrap_or_else(|_| "/work/shared/data".into()));
    let side: u32 = arg("--source", 256);
    let canvas: usize = arg("--canvas", 512);
    let patch: usize = arg("--patch", 32);
    let repeats: usize = arg("--repeats", 3);
    let sheet_path: PathBuf = arg("--sheet", PathBuf::from("target/bench_texture/contact_sheet.png"));
    let names = ["wood_worn.jpg", "rock.jpg", "bricks.jpg", "grass.png", "water.jpg", "bark.jpg"];
    let opts = QuiltOptions { patch, overlap: patch / 4, seed: 1, ..QuiltOptions::default() };
    let random = QuiltOptions { tolerance: f32::INFINITY, cut: false, ..opts };
    println!(
        "{side}x{side} sources -> {canvas}x{canvas} canvases, patch {patch}, overlap {}, tolerance {}, \
         max {} candidates, {} threads",
        opts.overlap,
        opts.tolerance,
        opts.max_candidates,
        rayon::current_num_threads()
    );
    println!(
        "| texture | method | seam / texture step | seam steps > p95 | seam pairs | distinct src px | ms (min of {repeats}) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let gap = 8usize;
    let cols = [side as usize, canvas, canvas, canvas];
    let sheet_w = cols.iter().sum::<usize>() + gap * 5;
    let sheet_rows = 3usize;
    let mut sheet = Image::new(sheet_w as u32, (sheet_rows * (canvas + gap) + gap) as u32, 3);
    sheet.data.fill(1.0);
    for (k, name) in names.iter().enumerate() {
        let path = data.join("styles").join(name);
        let img = match read_image(&path) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("skipping {}: {e:#}", path.display());
                continue;
            }
        };
        let small = to_rgb(&resize(&img, side, side, image::imageops::FilterType::Lanczos3)?);
        let src = TextureSource::from_texture(name, &small)?;
        let mut best = f64::INFINITY;
        let mut quilted: Option<Synthesis> = None;
        for _ in 0..repeats.max(1) {
            let t = Instant::now();
            let q = quilt(&src, canvas, canvas, &opts)?;
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            quilted = Some(q);
        }
        let quilted = quilted.expect("at least one run");
        let tiled = naive_tiling(&src, canvas, canvas)?;
        let t = Instant::now();
        let rand = quilt(&src, canvas, canvas, &random)?;
        let rand_ms = t.elapsed().as_secs_f64() * 1e3;
        let label = format!("{name} (energy {:.3})", src.texture_energy());
        row(&label, "naive tiling", &seam_stats(&src, &tiled), None);
        row(&label, "random patches, no cut", &seam_stats(&src, &rand), Some(rand_ms));
        row(&label, "quilting, min-error cut", &seam_stats(&src, &quilted), Some(best));
        if k < sheet_rows {
            let y0 = gap + k * (canvas + gap);
            let mut x0 = gap;
            for (img, w) in [&small, &tiled.image, &rand.image, &quilted.image].into_iter().zip(cols) {
                blit(&mut sheet, img, x0, y0);
                x0 += w + gap;
            }
        }
    }
    if let Some(dir) = sheet_path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    write_image(&sheet, &sheet_path, false)?;
    println!(
        "contact sheet (rows: textures; columns: source, naive tiling, random patches, quilted): {}",
        sheet_path.display()
    );
    Ok(())
}
