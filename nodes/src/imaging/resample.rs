//! Resizing through the `image` crate's f32 filters.

use anyhow::{Context, Result};

use crate::artifact::Image;

pub fn resize(img: &Image, width: u32, height: u32, filter: image::imageops::FilterType) -> Result<Image> {
    let c = img.channels as usize;
    // Pad to RGBA so one code path covers 1 to 4 channels.
    let mut rgba = Vec::with_capacity(img.pixel_count() * 4);
    for px in img.data.chunks_exact(c) {
        let mut p = [0.0, 0.0, 0.0, 1.0];
        p[..c].copy_from_slice(px);
        rgba.extend_from_slice(&p);
    }
    let buf: image::Rgba32FImage =
        image::ImageBuffer::from_raw(img.width, img.height, rgba).context("bad image size")?;
    let out = image::imageops::resize(&buf, width, height, filter);
    let data = out.into_raw().chunks_exact(4).flat_map(|p| p[..c].to_vec()).collect();
    Ok(Image { width, height, channels: img.channels, data })
}
