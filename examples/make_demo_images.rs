//! Regenerates the small images and the small splat the example graphs ship
//! with (examples/data/). Deterministic: the same bytes every run.
//! `cargo run --example make_demo_images`

use std::path::Path;

use iceg_nodes::artifact::Image;
use iceg_nodes::imaging::hsv::hsv_to_rgb;
use iceg_nodes::imaging::io::write_image;
use iceg_nodes::splat::{Gaussians, SH_C0, SplatFormat};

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

/// A tiny splat scene: a grey floor disc, an orange box and a blue ball of
/// Gaussians (y down, as COLMAP-trained scenes are), SH degree 0.
fn blobs() -> Gaussians {
    let mut g = Gaussians::default();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut rand = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f32 / (1u64 << 53) as f32
    };
    let push = |p: [f32; 3], size: f32, rgb: [f32; 3], g: &mut Gaussians| {
        g.means.push(p);
        g.log_scales.push([size.ln(); 3]);
        g.rotations.push([1.0, 0.0, 0.0, 0.0]);
        g.opacity_logits.push(3.0);
        g.sh.extend(rgb.map(|c| (c - 0.5) / SH_C0 as f32));
    };
    for _ in 0..300 {
        let (r, a) = (1.6 * rand().sqrt(), std::f32::consts::TAU * rand());
        let shade = 0.45 + 0.1 * rand();
        push([r * a.cos(), 0.5, r * a.sin()], 0.09, [shade, shade, shade + 0.03], &mut g);
    }
    for _ in 0..250 {
        let p = [-0.9 + 0.6 * rand(), 0.5 - 0.7 * rand(), -0.3 + 0.6 * rand()];
        push(p, 0.06, hsv_to_rgb([0.08, 0.7, 0.7 + 0.2 * rand()]), &mut g);
    }
    for _ in 0..250 {
        let (u, v) = (std::f32::consts::TAU * rand(), (2.0 * rand() - 1.0).acos());
        let p = [0.6 + 0.4 * v.sin() * u.cos(), 0.1 + 0.4 * v.cos(), 0.4 * v.sin() * u.sin()];
        push(p, 0.05, hsv_to_rgb([0.6, 0.6, 0.6 + 0.3 * rand()]), &mut g);
    }
    g
}

/// A small texture for `texture_reformer`: irregular pebbles (nearest of jittered seeds)
/// in warm greys with dark grout and grain; not tileable, so a naive tiling shows its seams.
fn pebbles(size: u32) -> Image {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f32 / (1u64 << 53) as f32
    };
    let cell = 16.0;
    let n = (size as f32 / cell).ceil() as usize + 2;
    let seeds: Vec<([f32; 2], [f32; 3])> = (0..n * n)
        .map(|k| {
            let (i, j) = ((k % n) as f32 - 1.0, (k / n) as f32 - 1.0);
            let p = [(i + 0.15 + 0.7 * rand()) * cell, (j + 0.15 + 0.7 * rand()) * cell];
            (p, [0.06 + 0.05 * rand(), 0.25 + 0.25 * rand(), 0.45 + 0.35 * rand()])
        })
        .collect();
    let mut img = Image::new(size, size, 3);
    for y in 0..size {
        for x in 0..size {
            let q = [x as f32 + 0.5, y as f32 + 0.5];
            let (mut d1, mut d2, mut best) = (f32::MAX, f32::MAX, 0);
            for (k, (p, _)) in seeds.iter().enumerate() {
                let d = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
                if d < d1 {
                    (d2, d1, best) = (d1, d, k);
                } else if d < d2 {
                    d2 = d;
                }
            }
            let [h, s, v] = seeds[best].1;
            let edge = ((d2 - d1) / 3.0).clamp(0.0, 1.0);
            let grain = 0.08 * (rand() - 0.5);
            let rim = 1.0 - 0.25 * (d1 / cell).min(1.0);
            let rgb = hsv_to_rgb([h, s * edge, ((v * rim + grain) * (0.25 + 0.75 * edge)).clamp(0.0, 1.0)]);
            let i = (y * size + x) as usize * 3;
            img.data[i..i + 3].copy_from_slice(&rgb);
        }
    }
    img
}

fn main() -> anyhow::Result<()> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/data");
    write_image(&photo(320, 240), &dir.join("photo.png"), false)?;
    write_image(&palette(64, 64), &dir.join("palette.png"), false)?;
    write_image(&pebbles(96), &dir.join("texture.png"), false)?;
    iceg_nodes::splat::write(&dir.join("blobs.splat"), &blobs(), SplatFormat::Splat)?;
    println!("wrote {}", dir.display());
    Ok(())
}
