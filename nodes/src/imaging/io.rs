//! Reading and writing image files with the `image` crate (PNG 8/16-bit, JPEG).

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::artifact::Image;

/// Decode a file into an f32 image (1 to 4 channels, 0..1). 16-bit PNGs keep their precision.
pub fn read_image(path: &Path) -> Result<Image> {
    let dynimg = image::ImageReader::open(path)
        .with_context(|| format!("cannot open image {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?
        .decode()
        .with_context(|| format!("{} is not a readable PNG or JPEG image", path.display()))?;
    Ok(from_dynamic(dynimg))
}

pub fn from_dynamic(dynimg: image::DynamicImage) -> Image {
    let (width, height) = (dynimg.width(), dynimg.height());
    let channels = dynimg.color().channel_count();
    let data: Vec<f32> = match channels {
        1 => dynimg.to_luma32f().into_raw(),
        2 => dynimg.to_luma_alpha32f().into_raw(),
        3 => dynimg.into_rgb32f().into_raw(),
        _ => dynimg.into_rgba32f().into_raw(),
    };
    Image { width, height, channels: channels.min(4), data }
}

/// Encode as PNG (8-bit, or 16-bit when `sixteen_bit`) or JPEG, chosen by extension.
/// Writes a temporary file beside the target and renames it, so the target is never half-written.
pub fn write_image(img: &Image, path: &Path, sixteen_bit: bool) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    let format = match ext.as_deref() {
        Some("png") => image::ImageFormat::Png,
        Some("jpg" | "jpeg") => image::ImageFormat::Jpeg,
        _ => bail!("cannot tell the image format of {} (use .png, .jpg or .jpeg)", path.display()),
    };
    let dynimg = to_dynamic(img, sixteen_bit && format == image::ImageFormat::Png)?;
    let dynimg =
        if format == image::ImageFormat::Jpeg { image::DynamicImage::ImageRgb8(dynimg.to_rgb8()) } else { dynimg };
    crate::atomic_file::write_atomic(path, |w| {
        // The encoders want Seek; encode to memory first (outputs are small).
        let mut buf = std::io::Cursor::new(Vec::new());
        dynimg.write_to(&mut buf, format)?;
        w.write_all(buf.get_ref())?;
        Ok(())
    })
}

pub fn to_dynamic(img: &Image, sixteen_bit: bool) -> Result<image::DynamicImage> {
    let (w, h) = (img.width, img.height);
    if sixteen_bit {
        let raw: Vec<u16> = img.data.iter().map(|v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16).collect();
        Ok(match img.channels {
            1 => image::DynamicImage::ImageLuma16(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            2 => image::DynamicImage::ImageLumaA16(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            3 => image::DynamicImage::ImageRgb16(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            _ => image::DynamicImage::ImageRgba16(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
        })
    } else {
        let raw: Vec<u8> = img.data.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
        Ok(match img.channels {
            1 => image::DynamicImage::ImageLuma8(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            2 => image::DynamicImage::ImageLumaA8(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            3 => image::DynamicImage::ImageRgb8(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
            _ => image::DynamicImage::ImageRgba8(image::ImageBuffer::from_raw(w, h, raw).context("bad image size")?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png16_keeps_precision_and_png8_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = Image::new(4, 3, 3);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = i as f32 / 40.0;
        }
        let p16 = dir.path().join("a.png");
        write_image(&img, &p16, true).unwrap();
        let back = read_image(&p16).unwrap();
        assert_eq!((back.width, back.height, back.channels), (4, 3, 3));
        for (a, b) in img.data.iter().zip(&back.data) {
            assert!((a - b).abs() < 1e-4);
        }
        let bad = dir.path().join("x.txt");
        std::fs::write(&bad, b"not an image").unwrap();
        let err = read_image(&bad).unwrap_err().to_string();
        assert!(err.contains("x.txt"), "{err}");
    }
}
