//! A texture source: the RGB pixels a synthesis may copy and the mask saying which ones
//! (a texture image's opaque pixels, or one part of a style image), cropped to the mask's
//! bounding box. Patches are drawn only where the mask covers the whole patch.

use anyhow::{Result, bail, ensure};

use crate::artifact::{Image, LabelMap};

#[derive(Clone, Debug, PartialEq)]
pub struct TextureSource {
    pub name: String,
    pub width: usize,
    pub height: usize,
    /// Interleaved RGB, `height * width * 3`.
    pub rgb: Vec<f32>,
    /// Whether each pixel is texture.
    pub mask: Vec<bool>,
}

fn rgb_of(img: &Image, i: usize) -> [f32; 3] {
    let c = img.channels as usize;
    let p = &img.data[i * c..i * c + c];
    if c >= 3 { [p[0], p[1], p[2]] } else { [p[0]; 3] }
}

fn alpha_of(img: &Image, i: usize) -> f32 {
    match img.channels {
        4 => img.data[i * 4 + 3],
        2 => img.data[i * 2 + 1],
        _ => 1.0,
    }
}

impl TextureSource {
    /// The pixels of `image` where `keep(i)` holds and alpha is at least 0.5, cropped to their box.
    pub fn from_image(name: &str, image: &Image, keep: impl Fn(usize) -> bool) -> Result<TextureSource> {
        let (w, h) = (image.width as usize, image.height as usize);
        let inside = |i: usize| keep(i) && alpha_of(image, i) >= 0.5;
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for y in 0..h {
            for x in 0..w {
                if inside(y * w + x) {
                    (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
                }
            }
        }
        if x0 == usize::MAX {
            bail!(
                "texture '{name}' has no texture pixels: all {w}x{h} are transparent (alpha < 0.5) or outside its mask"
            );
        }
        let (sw, sh) = (x1 - x0, y1 - y0);
        let mut rgb = Vec::with_capacity(sw * sh * 3);
        let mut mask = Vec::with_capacity(sw * sh);
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                rgb.extend_from_slice(&rgb_of(image, i));
                mask.push(inside(i));
            }
        }
        Ok(TextureSource { name: name.into(), width: sw, height: sh, rgb, mask })
    }

    /// A whole texture image (its transparent pixels are not texture).
    pub fn from_texture(name: &str, image: &Image) -> Result<TextureSource> {
        ensure!(image.width > 0 && image.height > 0, "texture '{name}' is empty (0 pixels)");
        Self::from_image(name, image, |_| true)
    }

    /// Part `part` of a style image and its part map.
    pub fn from_style_part(name: &str, style: &Image, labels: &LabelMap, part: u32) -> Result<TextureSource> {
        ensure!(
            (style.width, style.height) == (labels.width, labels.height),
            "style labels '{}' are {}x{} but the style image is {}x{}",
            labels.name,
            labels.width,
            labels.height,
            style.width,
            style.height
        );
        Self::from_image(name, style, |i| labels.data[i] == part)
    }

    pub fn texture_pixels(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// Top-left corners (x, y) of every `patch` x `patch` window the mask covers entirely,
    /// row-major, from an integral image of the mask.
    pub fn patch_positions(&self, patch: usize) -> Vec<(u32, u32)> {
        let (w, h) = (self.width, self.height);
        if patch == 0 || patch > w || patch > h {
            return Vec::new();
        }
        let iw = w + 1;
        let mut integral = vec![0u32; iw * (h + 1)];
        for y in 0..h {
            let mut row = 0u32;
            for x in 0..w {
                row += self.mask[y * w + x] as u32;
                integral[(y + 1) * iw + x + 1] = integral[y * iw + x + 1] + row;
            }
        }
        let full = (patch * patch) as u32;
        let mut out = Vec::new();
        for y in 0..=h - patch {
            for x in 0..=w - patch {
                let s = integral[(y + patch) * iw + x + patch] + integral[y * iw + x]
                    - integral[y * iw + x + patch]
                    - integral[(y + patch) * iw + x];
                if s == full {
                    out.push((x as u32, y as u32));
                }
            }
        }
        out
    }

    /// The source as an RGBA image, alpha = the mask (what NNFM may look at).
    pub fn to_rgba(&self) -> Image {
        let mut img = Image::new(self.width as u32, self.height as u32, 4);
        for (i, px) in img.data.chunks_exact_mut(4).enumerate() {
            px[..3].copy_from_slice(&self.rgb[i * 3..i * 3 + 3]);
            px[3] = if self.mask[i] { 1.0 } else { 0.0 };
        }
        img
    }

    /// How textured the source is: RMS of the luma minus its 5x5 box mean, over pixels whose
    /// 5x5 neighbourhood is all texture (so the mask's outline and smooth shading count little).
    pub fn texture_energy(&self) -> f64 {
        let (w, h) = (self.width, self.height);
        let luma: Vec<f32> = self.rgb.chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).collect();
        let (mut sum, mut n) = (0f64, 0usize);
        for y in 2..h.saturating_sub(2) {
            for x in 2..w.saturating_sub(2) {
                let mut mean = 0f64;
                let mut all = true;
                for dy in 0..5 {
                    for dx in 0..5 {
                        let i = (y + dy - 2) * w + x + dx - 2;
                        all &= self.mask[i];
                        mean += luma[i] as f64;
                    }
                }
                if all {
                    let d = luma[y * w + x] as f64 - mean / 25.0;
                    sum += d * d;
                    n += 1;
                }
            }
        }
        if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
    }
}
