//! Decoding a dataset image straight to composited f32 RGB. Going from the decoder's 8- or
//! 16-bit buffer in one pass avoids the f32 RGBA intermediate (and a copy) that
//! `imaging::io::read_image` followed by [`to_rgb`] would make; the values are identical.

use std::path::Path;

use anyhow::{Context, Result};
use image::DynamicImage;
use rayon::prelude::*;

use super::downscale::to_rgb;
use crate::artifact::Image;

/// Decode `path` and composite it onto `background` as 3-channel RGB (see [`to_rgb`]). EXIF
/// orientation is not applied: COLMAP and instant-ngp do not apply it either, so camera sizes
/// refer to the stored pixel grid.
pub fn read_rgb(path: &Path, background: [f32; 3]) -> Result<Image> {
    let dynimg = image::ImageReader::open(path)
        .with_context(|| format!("cannot open image {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?
        .decode()
        .with_context(|| format!("{} is not a readable PNG or JPEG image", path.display()))?;
    let (w, h) = (dynimg.width(), dynimg.height());
    let lut8: Vec<f32> = (0..=255u16).map(|v| v as f32 / 255.0).collect();
    let u8f = |v: u8| lut8[v as usize];
    let u16f = |v: u16| v as f32 / 65535.0;
    Ok(match &dynimg {
        DynamicImage::ImageRgb8(b) => composite::<_, 3>(w, h, b.as_raw(), u8f, background),
        DynamicImage::ImageRgba8(b) => composite::<_, 4>(w, h, b.as_raw(), u8f, background),
        DynamicImage::ImageLuma8(b) => composite::<_, 1>(w, h, b.as_raw(), u8f, background),
        DynamicImage::ImageLumaA8(b) => composite::<_, 2>(w, h, b.as_raw(), u8f, background),
        DynamicImage::ImageRgb16(b) => composite::<_, 3>(w, h, b.as_raw(), u16f, background),
        DynamicImage::ImageRgba16(b) => composite::<_, 4>(w, h, b.as_raw(), u16f, background),
        DynamicImage::ImageLuma16(b) => composite::<_, 1>(w, h, b.as_raw(), u16f, background),
        DynamicImage::ImageLumaA16(b) => composite::<_, 2>(w, h, b.as_raw(), u16f, background),
        _ => to_rgb(crate::imaging::io::from_dynamic(dynimg), background),
    })
}

/// Decode `path` keeping transparency: RGBA (straight alpha) when the file has an alpha
/// channel, else composited RGB as [`read_rgb`] gives. Grey with alpha becomes RGBA.
pub fn read_straight_rgba(path: &Path, background: [f32; 3]) -> Result<Image> {
    let img = crate::imaging::io::read_image(path)?;
    Ok(match img.channels {
        4 => img,
        2 => {
            let data = img.data.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0], p[1]]).collect();
            Image { width: img.width, height: img.height, channels: 4, data }
        }
        _ => to_rgb(img, background),
    })
}

fn composite<T: Copy + Sync, const C: usize>(
    width: u32,
    height: u32,
    raw: &[T],
    to_f32: impl Fn(T) -> f32 + Sync,
    bg: [f32; 3],
) -> Image {
    let mut out = Image::new(width, height, 3);
    let w = (width as usize).max(1);
    out.data.par_chunks_mut(3 * w).zip(raw.par_chunks(C * w)).for_each(|(dst, src)| {
        for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(C)) {
            let rgb = if C >= 3 { [to_f32(s[0]), to_f32(s[1]), to_f32(s[2])] } else { [to_f32(s[0]); 3] };
            match C {
                3 | 1 => d.copy_from_slice(&rgb),
                _ => {
                    let a = to_f32(s[C - 1]);
                    for k in 0..3 {
                        d[k] = rgb[k] * a + bg[k] * (1.0 - a);
                    }
                }
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imaging::io::{read_image, write_image};

    #[test]
    fn matches_the_generic_decode_and_composite_path() {
        let dir = tempfile::tempdir().unwrap();
        let bg = [0.1, 0.5, 0.9];
        for (channels, sixteen) in [(4, false), (4, true), (3, false), (2, false), (1, true)] {
            let mut img = Image::new(7, 5, channels);
            for (i, v) in img.data.iter_mut().enumerate() {
                *v = ((i * 37) % 101) as f32 / 100.0;
            }
            let p = dir.path().join(format!("i{channels}{sixteen}.png"));
            write_image(&img, &p, sixteen).unwrap();
            let fused = read_rgb(&p, bg).unwrap();
            assert_eq!(fused, to_rgb(read_image(&p).unwrap(), bg), "{channels} channels, 16-bit {sixteen}");
        }
    }
}
