//! Image preparation shared by the ONNX backends: any-channel image to RGB, resized.

use image::imageops::{self, FilterType};
use image::{ImageBuffer, Rgb};

use crate::artifact::Image;

/// The image as interleaved RGB in 0..1 (grey replicated, alpha ignored: views carry their
/// render already composited in RGB).
pub fn to_rgb(image: &Image) -> Vec<f32> {
    let c = image.channels as usize;
    let mut out = Vec::with_capacity(image.pixel_count() * 3);
    for px in image.data.chunks_exact(c) {
        let rgb = if c >= 3 { [px[0], px[1], px[2]] } else { [px[0]; 3] };
        out.extend(rgb.map(|v| v.clamp(0.0, 1.0)));
    }
    out
}

/// The image as interleaved RGB in 0..1 at `width` x `height` (bilinear, antialiased when
/// shrinking, like PIL's resize that SAM and DINO pipelines use).
pub fn rgb_resized(image: &Image, width: u32, height: u32) -> Vec<f32> {
    let rgb = to_rgb(image);
    if (width, height) == (image.width, image.height) {
        return rgb;
    }
    let buf: ImageBuffer<Rgb<f32>, Vec<f32>> =
        ImageBuffer::from_raw(image.width, image.height, rgb).expect("to_rgb gives width * height * 3 values");
    imageops::resize(&buf, width, height, FilterType::Triangle).into_raw()
}

/// Planar `[3, height, width]` values `(v * scale - mean[c]) / std[c]` from interleaved RGB,
/// written into a `[3, frame_h, frame_w]` buffer (zeros outside, i.e. padded right/bottom).
pub fn normalised_planar(
    rgb: &[f32],
    width: usize,
    height: usize,
    scale: f32,
    mean: [f32; 3],
    std: [f32; 3],
    frame: (usize, usize),
) -> Vec<f32> {
    let (fw, fh) = frame;
    let mut out = vec![0.0f32; 3 * fw * fh];
    for c in 0..3 {
        let plane = &mut out[c * fw * fh..(c + 1) * fw * fh];
        for y in 0..height.min(fh) {
            for x in 0..width.min(fw) {
                plane[y * fw + x] = (rgb[(y * width + x) * 3 + c] * scale - mean[c]) / std[c];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_is_replicated_and_padding_is_zero() {
        let img = Image { width: 2, height: 1, channels: 1, data: vec![0.0, 1.0] };
        let rgb = to_rgb(&img);
        assert_eq!(rgb, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let p = normalised_planar(&rgb, 2, 1, 255.0, [100.0; 3], [2.0; 3], (3, 2));
        assert_eq!(&p[0..6], &[-50.0, 77.5, 0.0, 0.0, 0.0, 0.0]);
    }
}
