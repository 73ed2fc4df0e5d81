//! Dataset image preparation: alpha compositing onto a background and integer box
//! downscaling (area average), matching [`super::Camera::scaled`].

use anyhow::{Result, ensure};
use rayon::prelude::*;

use crate::artifact::Image;

/// The downscale factors datasets accept.
pub const DOWNSCALE_FACTORS: [u32; 4] = [1, 2, 4, 8];

/// A 3-channel image: grey is replicated, alpha (2 or 4 channels) composites the colour
/// over `background` as c a + b (1 - a), in the image's own (display) encoding, as the
/// NeRF-synthetic convention does.
pub fn to_rgb(img: Image, background: [f32; 3]) -> Image {
    let c = img.channels as usize;
    if c == 3 {
        return img;
    }
    let mut out = Image::new(img.width, img.height, 3);
    let w = img.width as usize;
    out.data.par_chunks_mut(3 * w.max(1)).zip(img.data.par_chunks(c * w.max(1))).for_each(|(dst, src)| {
        for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(c)) {
            let (rgb, a) = match c {
                1 => ([s[0]; 3], 1.0),
                2 => ([s[0]; 3], s[1]),
                _ => ([s[0], s[1], s[2]], s[3]),
            };
            for k in 0..3 {
                d[k] = rgb[k] * a + background[k] * (1.0 - a);
            }
        }
    });
    out
}

/// Average each `factor` x `factor` block. The output is floor(W / f) x floor(H / f); the
/// right and bottom remainders are dropped so that intrinsics scale exactly by 1 / f.
/// Sums run in a fixed order, so the result is deterministic.
pub fn downscale_image(img: &Image, factor: u32) -> Result<Image> {
    ensure!(factor >= 1, "downscale factor must be at least 1");
    if factor == 1 {
        return Ok(img.clone());
    }
    let (w, h) = (img.width / factor, img.height / factor);
    ensure!(w > 0 && h > 0, "a {}x{} image is too small to downscale by {factor}", img.width, img.height);
    let mut out = Image::new(w, h, img.channels);
    // One monomorphised loop per channel count keeps the inner loop unrolled.
    match img.channels {
        1 => box_average::<1>(img, factor as usize, &mut out),
        2 => box_average::<2>(img, factor as usize, &mut out),
        3 => box_average::<3>(img, factor as usize, &mut out),
        _ => {
            // Straight alpha is averaged premultiplied, so the colour of transparent
            // pixels never bleeds into the edge; compositing the result later equals
            // downscaling the composited image.
            let pre = premultiplied(img);
            box_average::<4>(&pre, factor as usize, &mut out);
            unpremultiply(&mut out);
        }
    }
    Ok(out)
}

fn premultiplied(img: &Image) -> Image {
    let mut pre = img.clone();
    pre.data.par_chunks_mut(4).for_each(|p| {
        for k in 0..3 {
            p[k] *= p[3];
        }
    });
    pre
}

fn unpremultiply(img: &mut Image) {
    img.data.par_chunks_mut(4).for_each(|p| {
        let inv = if p[3] > 0.0 { 1.0 / p[3] } else { 0.0 };
        for v in &mut p[..3] {
            *v = (*v * inv).min(1.0);
        }
    });
}

fn box_average<const C: usize>(img: &Image, f: usize, out: &mut Image) {
    let src_row = img.width as usize * C;
    let w = out.width as usize;
    let norm = 1.0 / (f * f) as f32;
    out.data.par_chunks_mut(w * C).enumerate().for_each(|(y, dst)| {
        for sy in y * f..(y + 1) * f {
            let row = &img.data[sy * src_row..(sy + 1) * src_row];
            for (d, block) in dst.chunks_exact_mut(C).zip(row.chunks_exact(f * C)) {
                let mut acc = [0.0f32; C];
                for px in block.chunks_exact(C) {
                    for k in 0..C {
                        acc[k] += px[k];
                    }
                }
                for k in 0..C {
                    d[k] += acc[k];
                }
            }
        }
        for v in dst.iter_mut() {
            *v *= norm;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composites_rgba_and_grey_alpha_exactly() {
        let img = Image { width: 2, height: 1, channels: 4, data: vec![1.0, 0.0, 0.0, 0.25, 0.2, 0.4, 0.6, 1.0] };
        let out = to_rgb(img, [0.0, 0.0, 1.0]);
        assert_eq!(out.channels, 3);
        assert_eq!(out.data, vec![0.25, 0.0, 0.75, 0.2, 0.4, 0.6]);
        let la = Image { width: 1, height: 1, channels: 2, data: vec![0.5, 0.5] };
        assert_eq!(to_rgb(la, [1.0, 1.0, 1.0]).data, vec![0.75, 0.75, 0.75]);
    }

    #[test]
    fn box_downscale_averages_blocks_and_drops_remainders() {
        let mut img = Image::new(5, 3, 1);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = i as f32;
        }
        let out = downscale_image(&img, 2).unwrap();
        assert_eq!((out.width, out.height), (2, 1));
        // Blocks {0,1,5,6} and {2,3,7,8}.
        assert_eq!(out.data, vec![3.0, 5.0]);
        assert!(downscale_image(&img, 4).is_err());
    }

    #[test]
    fn straight_alpha_downscales_like_the_composited_image() {
        // A red opaque pixel beside transparent ones whose colour must not bleed in.
        let mut img = Image::new(4, 2, 4);
        for (i, p) in img.data.chunks_exact_mut(4).enumerate() {
            p.copy_from_slice(&if i % 4 == 0 { [1.0, 0.0, 0.0, 1.0] } else { [0.0, 1.0, 0.3, 0.0] });
        }
        img.data[4..8].copy_from_slice(&[0.2, 0.6, 1.0, 0.5]);
        let bg = [0.1, 0.7, 0.9];
        let small = downscale_image(&img, 2).unwrap();
        assert_eq!(small.channels, 4);
        let via_alpha = to_rgb(small, bg);
        let via_rgb = downscale_image(&to_rgb(img, bg), 2).unwrap();
        for (a, b) in via_alpha.data.iter().zip(&via_rgb.data) {
            assert!((a - b).abs() < 1e-6, "{:?} vs {:?}", via_alpha.data, via_rgb.data);
        }
        // A fully transparent block keeps zero coverage and no colour.
        let clear = Image::new(2, 2, 4);
        assert_eq!(downscale_image(&clear, 2).unwrap().data, vec![0.0; 4]);
    }
}
