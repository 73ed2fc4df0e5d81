//! CIE Lab (D65) planes of an image and its silhouette: what the built-in segmenter and
//! descriptors work on. Lab, because distances in it roughly follow perceived colour
//! differences (1 unit ~ a just-noticeable difference), so thresholds mean the same
//! thing for every hue.

use anyhow::{Result, ensure};

use crate::artifact::Image;

/// Planar Lab image (L 0..100, a and b about -100..100) plus which pixels belong to the
/// object: alpha >= 0.5 for RGBA (or grey+alpha) images, every pixel otherwise.
#[derive(Clone, Debug)]
pub struct LabImage {
    pub width: usize,
    pub height: usize,
    pub l: Vec<f32>,
    pub a: Vec<f32>,
    pub b: Vec<f32>,
    /// Present only for images with an alpha channel.
    pub foreground: Option<Vec<bool>>,
}

impl LabImage {
    pub fn len(&self) -> usize {
        self.width * self.height
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn is_foreground(&self, i: usize) -> bool {
        self.foreground.as_ref().is_none_or(|f| f[i])
    }
    pub fn lab(&self, i: usize) -> [f32; 3] {
        [self.l[i], self.a[i], self.b[i]]
    }
    /// Squared Lab distance between two pixels.
    pub fn dist2(&self, i: usize, j: usize) -> f32 {
        let (dl, da, db) = (self.l[i] - self.l[j], self.a[i] - self.a[j], self.b[i] - self.b[j]);
        dl * dl + da * da + db * db
    }
}

/// RGB (display values 0..1) of pixel `i`; grey images repeat their one channel.
pub fn rgb_of(img: &Image, i: usize) -> [f32; 3] {
    let c = img.channels as usize;
    let p = &img.data[i * c..i * c + c];
    if c >= 3 { [p[0], p[1], p[2]] } else { [p[0]; 3] }
}

/// Alpha of pixel `i` when the image has one (2 or 4 channels).
pub fn alpha_of(img: &Image, i: usize) -> Option<f32> {
    let c = img.channels as usize;
    matches!(c, 2 | 4).then(|| img.data[i * c + c - 1])
}

fn srgb_to_linear(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
}

fn lab_f(t: f32) -> f32 {
    const D: f32 = 6.0 / 29.0;
    if t > D * D * D { t.cbrt() } else { t / (3.0 * D * D) + 4.0 / 29.0 }
}

/// sRGB display values (0..1) to CIE Lab with the D65 white.
pub fn srgb_to_lab(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb.map(srgb_to_linear);
    let x = (0.412_456_4 * r + 0.357_576_1 * g + 0.180_437_5 * b) / 0.950_47;
    let y = 0.212_672_9 * r + 0.715_152_2 * g + 0.072_175 * b;
    let z = (0.019_333_9 * r + 0.119_192 * g + 0.950_304_1 * b) / 1.088_83;
    let (fx, fy, fz) = (lab_f(x), lab_f(y), lab_f(z));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// Lab planes and silhouette of `img`; `name` names it in errors.
pub fn to_lab(img: &Image, name: &str) -> Result<LabImage> {
    ensure!(img.width > 0 && img.height > 0, "image '{name}' is empty ({}x{})", img.width, img.height);
    ensure!((1..=4).contains(&img.channels), "image '{name}' has {} channels (expected 1 to 4)", img.channels);
    ensure!(
        img.data.len() == img.pixel_count() * img.channels as usize,
        "image '{name}' holds {} values for {}x{}x{}",
        img.data.len(),
        img.width,
        img.height,
        img.channels
    );
    ensure!(img.data.iter().all(|v| v.is_finite()), "image '{name}' has non-finite pixel values");
    let n = img.pixel_count();
    let (mut l, mut a, mut b) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        let [pl, pa, pb] = srgb_to_lab(rgb_of(img, i));
        (l[i], a[i], b[i]) = (pl, pa, pb);
    }
    let foreground =
        matches!(img.channels, 2 | 4).then(|| (0..n).map(|i| alpha_of(img, i).unwrap_or(1.0) >= 0.5).collect());
    Ok(LabImage { width: img.width as usize, height: img.height as usize, l, a, b, foreground })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_lab_values() {
        let w = srgb_to_lab([1.0, 1.0, 1.0]);
        assert!((w[0] - 100.0).abs() < 0.01 && w[1].abs() < 0.01 && w[2].abs() < 0.01, "{w:?}");
        let r = srgb_to_lab([1.0, 0.0, 0.0]);
        // Reference: sRGB red is Lab (53.24, 80.09, 67.20).
        assert!((r[0] - 53.24).abs() < 0.05 && (r[1] - 80.09).abs() < 0.1 && (r[2] - 67.20).abs() < 0.1, "{r:?}");
        assert_eq!(srgb_to_lab([0.0; 3])[0], 0.0);
    }
}
