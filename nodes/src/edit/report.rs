//! The exporter's pictures and page: a before/after contact sheet, a turntable GIF and a small
//! self-contained report.html (inline CSS, no scripts, images by relative path in its folder).

use std::io::Write;

use anyhow::{Context, Result, ensure};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use serde_json::Value;

use crate::artifact::Image;

/// Gap between the tiles of the contact sheet, pixels.
const GAP: u32 = 4;
const SHEET_BACKGROUND: [f32; 3] = [0.15, 0.15, 0.15];

/// Rows of `before | after` (3-channel images of one size each row may differ), the rows
/// stacked top to bottom, left-aligned, on a dark background.
pub fn contact_sheet(rows: &[(&Image, &Image)]) -> Result<Image> {
    ensure!(!rows.is_empty(), "a contact sheet needs at least one row");
    for (a, b) in rows {
        ensure!(a.channels == 3 && b.channels == 3, "contact sheet tiles must be RGB");
    }
    let width = rows.iter().map(|(a, b)| a.width + b.width + 3 * GAP).max().unwrap_or(0);
    let height = rows.iter().map(|(a, b)| a.height.max(b.height) + GAP).sum::<u32>() + GAP;
    let mut sheet = Image::new(width, height, 3);
    for px in sheet.data.chunks_exact_mut(3) {
        px.copy_from_slice(&SHEET_BACKGROUND);
    }
    let mut y = GAP;
    for (a, b) in rows {
        paste(&mut sheet, a, GAP, y);
        paste(&mut sheet, b, 2 * GAP + a.width, y);
        y += a.height.max(b.height) + GAP;
    }
    Ok(sheet)
}

fn paste(dst: &mut Image, src: &Image, x0: u32, y0: u32) {
    let (dw, sw) = (dst.width as usize, src.width as usize);
    for y in 0..src.height as usize {
        let d = ((y0 as usize + y) * dw + x0 as usize) * 3;
        dst.data[d..d + sw * 3].copy_from_slice(&src.data[y * sw * 3..(y + 1) * sw * 3]);
    }
}

fn to_rgba8(img: &Image) -> Result<RgbaImage> {
    ensure!(img.channels == 3, "GIF frames must be RGB");
    let raw: Vec<u8> = img
        .data
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 1.0].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
        .collect();
    RgbaImage::from_raw(img.width, img.height, raw).context("GIF frame has the wrong size")
}

/// An endlessly looping GIF of `frames` (RGB), `delay_ms` each.
pub fn write_gif(frames: &[Image], delay_ms: u32, w: &mut dyn Write) -> Result<()> {
    ensure!(!frames.is_empty(), "a GIF needs at least one frame");
    let mut enc = GifEncoder::new_with_speed(w, 10);
    enc.set_repeat(Repeat::Infinite)?;
    for f in frames {
        enc.encode_frame(Frame::from_parts(to_rgba8(f)?, 0, 0, Delay::from_numer_denom_ms(delay_ms, 1)))?;
    }
    Ok(())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn number(v: &Value) -> String {
    match v {
        Value::Null => "n/a".into(),
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{f:.3}"),
            _ => n.to_string(),
        },
        other => escape(&other.to_string()),
    }
}

/// What the page links to, by path relative to the report folder.
pub struct ReportFiles<'a> {
    pub splat: &'a str,
    pub contact_sheet: &'a str,
    pub turntable: &'a str,
    pub metrics: &'a str,
    /// (view name, before png, after png).
    pub views: &'a [(String, String, String)],
}

/// The page: the metrics table, the turntable, the contact sheet and every held-out view side by side.
pub fn report_html(metrics: &Value, files: &ReportFiles) -> String {
    let mut rows = String::new();
    if let Value::Object(map) = metrics {
        for (k, v) in map {
            let shown = match v {
                Value::Object(o) if o.is_empty() => "n/a".to_string(),
                Value::Object(o) => {
                    o.iter().map(|(n, s)| format!("{}: {}", escape(n), number(s))).collect::<Vec<_>>().join(", ")
                }
                _ => number(v),
            };
            rows.push_str(&format!("<tr><th>{}</th><td>{shown}</td></tr>\n", escape(k)));
        }
    }
    let mut views = String::new();
    for (name, before, after) in files.views {
        views.push_str(&format!(
            "<figure><img src=\"{}\" alt=\"before\"><img src=\"{}\" alt=\"after\"><figcaption>{}</figcaption></figure>\n",
            escape(before),
            escape(after),
            escape(name)
        ));
    }
    format!(
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>iceg edit report</title>
<style>
body {{ font-family: sans-serif; background: #1b1b1b; color: #ddd; margin: 2em; }}
table {{ border-collapse: collapse; }} th, td {{ padding: 0.2em 1em; border-bottom: 1px solid #444; text-align: left; }}
figure {{ display: inline-block; margin: 0.5em; }} figure img {{ image-rendering: pixelated; margin-right: 2px; }}
figcaption {{ font-size: 0.8em; color: #aaa; }} a {{ color: #8cf; }}
</style></head><body>
<h1>Edit report</h1>
<p>Edited splat: <a href="{splat}">{splat}</a> · <a href="{metrics_file}">metrics.json</a></p>
<h2>Metrics (held-out cameras)</h2>
<table>
{rows}</table>
<h2>Turntable (edited)</h2>
<img src="{turntable}" alt="turntable of the edited splat">
<h2>Before | after</h2>
<img src="{sheet}" alt="contact sheet: before and after">
<h2>Every held-out view (before, after)</h2>
{views}</body></html>
"#,
        splat = escape(files.splat),
        metrics_file = escape(files.metrics),
        turntable = escape(files.turntable),
        sheet = escape(files.contact_sheet),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contact_sheet_places_before_left_and_after_right() {
        let mut a = Image::new(3, 2, 3);
        a.data.fill(1.0);
        let b = Image::new(3, 2, 3);
        let sheet = contact_sheet(&[(&a, &b), (&a, &b)]).unwrap();
        assert_eq!((sheet.width, sheet.height), (3 + 3 + 3 * GAP, 2 * (2 + GAP) + GAP));
        assert_eq!(sheet.pixel(GAP, GAP), [1.0, 1.0, 1.0]);
        assert_eq!(sheet.pixel(2 * GAP + 3, GAP), [0.0, 0.0, 0.0]);
        assert_eq!(sheet.pixel(0, 0), SHEET_BACKGROUND);
    }

    #[test]
    fn gif_decodes_to_the_frames() {
        let frames: Vec<Image> = (0..3)
            .map(|k| {
                let mut f = Image::new(4, 4, 3);
                f.data.iter_mut().for_each(|v| *v = k as f32 / 2.0);
                f
            })
            .collect();
        let mut buf = Vec::new();
        write_gif(&frames, 50, &mut buf).unwrap();
        use image::AnimationDecoder;
        let dec = image::codecs::gif::GifDecoder::new(std::io::Cursor::new(buf)).unwrap();
        let back = dec.into_frames().collect_frames().unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[2].buffer().get_pixel(1, 1).0[0], 255);
    }

    #[test]
    fn html_escapes_names_and_shows_numbers() {
        let m = serde_json::json!({"region_iou": 0.91234, "parts": 4, "seconds": {}});
        let views = vec![("<x>".to_string(), "before/a.png".to_string(), "after/a.png".to_string())];
        let files = ReportFiles {
            splat: "../e.ply",
            contact_sheet: "c.png",
            turntable: "t.gif",
            metrics: "metrics.json",
            views: &views,
        };
        let html = report_html(&m, &files);
        assert!(html.contains("0.912") && html.contains("&lt;x&gt;") && !html.contains("<x>"));
        assert!(html.contains("<th>parts</th><td>4</td>"));
    }
}
