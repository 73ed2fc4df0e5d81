//! Regenerates the small images the demo graph ships with (examples/data/).
//! Deterministic: the same bytes every run. `cargo run --example make_demo_images`

use std::path::Path;

use iceg_nodes::artifact::Image;
use iceg_nodes::imaging::hsv::hsv_to_rgb;
use iceg_nodes::imaging::io::write_image;

/// A "photo": a shaded grey floor, a warm box and a ball with a soft highlight.
fn photo(width: u32, height: u32) -> Image {
    let mut img = Image::new(width, height, 3);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (x as f32 / width as f32, y as f32 / height as f32);
            let mut rgb = [0.35 + 0.3 * v, 0.35 + 0.3 * v, 0.38 + 0.3 * v];
            if (0.12..0.45).contains(&u) && (0.35..0.8).contains(&v) {
                let shade = 0.6 + 0.4 * (1.0 - (u - 0.12) / 0.33);
                rgb = hsv_to_rgb([0.08, 0.7, 0.85 * shade]);
            }
            let (dx, dy) = (u - 0.7, (v - 0.5) * height as f32 / width as f32);
            let r2 = dx * dx + dy * dy;
            if r2 < 0.03 {
                let highlight = (-((dx + 0.05).powi(2) + (dy + 0.05).powi(2)) * 200.0).exp();
                let shade = 0.5 + 0.5 * (1.0 - r2 / 0.03).sqrt();
                rgb = hsv_to_rgb([0.6, 0.6 * (1.0 - highlight), (0.7 * shade + 0.3 * highlight).min(1.0)]);
            }
            let i = (y * width + x) as usize * 3;
            img.data[i..i + 3].copy_from_slice(&rgb);
        }
    }
    img
}

/// A "style" image: green stripes, to lend its mean hue and saturation.
fn palette(width: u32, height: u32) -> Image {
    let mut img = Image::new(width, height, 3);
    for y in 0..height {
        for x in 0..width {
            let stripe = ((x / 8) % 2) as f32;
            let rgb = hsv_to_rgb([0.33 + 0.04 * stripe, 0.75, 0.5 + 0.3 * (y as f32 / height as f32)]);
            let i = (y * width + x) as usize * 3;
            img.data[i..i + 3].copy_from_slice(&rgb);
        }
    }
    img
}

fn main() -> anyhow::Result<()> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/data");
    write_image(&photo(320, 240), &dir.join("photo.png"), false)?;
    write_image(&palette(64, 64), &dir.join("palette.png"), false)?;
    println!("wrote {}", dir.display());
    Ok(())
}
