//! Pasting synthesised canvases into the parts of a view. Each textured part shows its
//! canvas from the canvas origin at its bounding box's corner (`scale` canvas pixels per
//! view pixel, bilinear), optionally shaded like the view; part edges are feathered as in
//! `recolor`: the weight and the weighted colour are tent-blurred, so the edit fades out
//! within twice the feather radius of the part and adjacent textures blend.

use anyhow::{Result, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{Image, LabelMap, NO_LABEL};
use crate::edit::recolor::tent_blur;
use crate::imaging::hsv::{hsv_to_rgb, rgb_to_hsv};

use super::surface::Taps;

/// How the view's own shading enters the pasted texture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Shading {
    /// The texture as synthesised.
    #[default]
    None,
    /// The texture's value times the view's smoothed value relative to the part's mean.
    Relative,
    /// The view's smoothed value, times the texture's value relative to its mean; hue and
    /// saturation (and so the texture's pattern) from the canvas.
    Value,
}

/// Where a canvas lands on a view's part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    /// `surface` when the scene's splat is linked, else `box_corner`.
    #[default]
    Auto,
    /// The canvas origin at each view's part box corner: quick, but views disagree.
    BoxCorner,
    /// On the part's surface in 3D (rendered depth, triplanar in the part's principal frame):
    /// every view shows the same texture at the same surface point.
    Surface,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PasteOptions {
    /// Canvas pixels per view pixel.
    pub scale: f32,
    pub feather: u32,
    pub strength: f32,
    pub shading: Shading,
    /// Blur radius (view pixels) of the shading taken from the view.
    pub shading_radius: u32,
}

/// Bounding box (x0, y0, x1, y1), exclusive, of each label's pixels; None for absent labels.
pub fn part_boxes(labels: &LabelMap) -> Vec<Option<[u32; 4]>> {
    let mut boxes: Vec<Option<[u32; 4]>> = vec![None; labels.count as usize];
    for (i, &l) in labels.data.iter().enumerate() {
        if l == NO_LABEL || l >= labels.count {
            continue;
        }
        let (x, y) = (i as u32 % labels.width, i as u32 / labels.width);
        let b = boxes[l as usize].get_or_insert([x, y, x + 1, y + 1]);
        *b = [b[0].min(x), b[1].min(y), b[2].max(x + 1), b[3].max(y + 1)];
    }
    boxes
}

/// The canvas size that covers a part box of `w` x `h` view pixels at `scale` (one spare
/// pixel for the bilinear footprint).
pub fn canvas_for(w: u32, h: u32, scale: f32) -> (usize, usize) {
    ((w as f32 * scale).ceil() as usize + 1, (h as f32 * scale).ceil() as usize + 1)
}

/// A canvas and its 2x box-filtered reductions: a view pixel that spans several canvas
/// pixels samples the level of its footprint, where plain bilinear reads would alias.
pub struct MipCanvas {
    pub levels: Vec<Image>,
}

impl MipCanvas {
    pub fn new(canvas: Image) -> MipCanvas {
        let mut levels = vec![canvas];
        loop {
            let last = levels.last().expect("level 0 exists");
            let (w, h) = (last.width as usize / 2, last.height as usize / 2);
            if w < 2 || h < 2 {
                break;
            }
            let mut next = Image::new(w as u32, h as u32, 3);
            let lw = last.width as usize;
            for y in 0..h {
                for x in 0..w {
                    for c in 0..3 {
                        let at = |dx: usize, dy: usize| last.data[((2 * y + dy) * lw + 2 * x + dx) * 3 + c];
                        next.data[(y * w + x) * 3 + c] = 0.25 * (at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1));
                    }
                }
            }
            levels.push(next);
        }
        MipCanvas { levels }
    }

    pub fn base(&self) -> &Image {
        &self.levels[0]
    }

    /// The canvas at (u, v) (level-0 pixels) for a view pixel spanning `footprint` of them.
    fn sample(&self, u: f32, v: f32, footprint: f32) -> [f32; 3] {
        let lod = footprint.max(1.0).log2().min((self.levels.len() - 1) as f32);
        let l0 = lod.floor() as usize;
        let at = |l: usize| {
            let s = 0.5f32.powi(l as i32);
            // Level l pixel centres sit at 2^l (i + 0.5) - 0.5 in level-0 coordinates.
            bilinear(&self.levels[l], (u + 0.5) * s - 0.5, (v + 0.5) * s - 0.5)
        };
        let a = at(l0);
        if l0 + 1 >= self.levels.len() || lod == l0 as f32 {
            return a;
        }
        let b = at(l0 + 1);
        let f = lod - l0 as f32;
        std::array::from_fn(|c| a[c] + f * (b[c] - a[c]))
    }
}

/// Canvas pixels spanned by view pixel `i` under surface taps: the largest step of its
/// dominant tap's coordinates to the next pixel in x and in y (same label, with taps).
fn tap_footprint(taps: &[Taps], labels: &LabelMap, i: usize, w: usize) -> Option<f32> {
    let t = &taps[i];
    let k = (0..3).max_by(|&a, &b| t.weight[a].total_cmp(&t.weight[b]))?;
    let step = |j: Option<usize>| {
        let j = j.filter(|&j| labels.data[j] == labels.data[i] && taps[j].weight != [0.0; 3])?;
        let (a, b) = (t.uv[k], taps[j].uv[k]);
        Some((a[0] - b[0]).hypot(a[1] - b[1]))
    };
    let (x, n) = (i % w, taps.len());
    let dx = step((x + 1 < w).then_some(i + 1)).or_else(|| step((x > 0).then(|| i - 1)));
    let dy = step((i + w < n).then_some(i + w)).or_else(|| step(i.checked_sub(w)));
    match (dx, dy) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    }
}

fn bilinear(img: &Image, u: f32, v: f32) -> [f32; 3] {
    let (w, h) = (img.width as usize, img.height as usize);
    let u = u.clamp(0.0, (w - 1) as f32);
    let v = v.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (u.floor() as usize, v.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (u - x0 as f32, v - y0 as f32);
    let at = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        [img.data[i], img.data[i + 1], img.data[i + 2]]
    };
    let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
    std::array::from_fn(|k| {
        let top = a[k] + fx * (b[k] - a[k]);
        let bot = c[k] + fx * (d[k] - c[k]);
        top + fy * (bot - top)
    })
}

/// Pastes `canvases[texture_of(label)]` into each textured part of `image` (RGB or RGBA;
/// alpha kept, and scaling the edit). Returns the image and the edit weight (1 channel).
/// `taps` (per pixel, from [`super::surface`]) place the canvas on the surface; pixels
/// without taps, or every pixel when None, take it from their part box's corner.
pub fn paste(
    image: &Image,
    labels: &LabelMap,
    texture_of: impl Fn(u32) -> Option<usize>,
    canvases: &[MipCanvas],
    taps: Option<&[Taps]>,
    opts: &PasteOptions,
) -> Result<(Image, Image)> {
    ensure!(image.channels >= 3, "pasting a texture needs an RGB or RGBA view, got {} channels", image.channels);
    labels.ensure_size_of(image)?;
    let (w, h) = (image.width as usize, image.height as usize);
    if let Some(t) = taps {
        ensure!(t.len() == w * h, "{} surface taps for a {w}x{h} view", t.len());
    }
    let ch = image.channels as usize;
    let boxes = part_boxes(labels);
    let tex: Vec<Option<usize>> = (0..labels.count).map(&texture_of).collect();
    let tex_at = |i: usize| {
        let l = labels.data[i];
        if l == NO_LABEL || l >= labels.count { None } else { tex[l as usize].map(|k| (l, k)) }
    };
    let value: Vec<f32> = image.data.chunks_exact(ch).map(|p| rgb_to_hsv([p[0], p[1], p[2]])[2]).collect();
    // Shading: the view's value blurred within textured pixels, and each part's mean value.
    let (smooth, part_mean, canvas_mean) = if opts.shading == Shading::None {
        (Vec::new(), Vec::new(), Vec::new())
    } else {
        let mut f = vec![0f32; w * h * 2];
        let mut sums = vec![(0f64, 0f64); labels.count as usize];
        for i in 0..w * h {
            if let Some((l, _)) = tex_at(i) {
                f[i * 2] = value[i];
                f[i * 2 + 1] = 1.0;
                sums[l as usize].0 += value[i] as f64;
                sums[l as usize].1 += 1.0;
            }
        }
        let b = tent_blur(&f, w, h, 2, opts.shading_radius as usize);
        let smooth: Vec<f32> = b.chunks_exact(2).map(|p| if p[1] > 1e-6 { p[0] / p[1] } else { 0.0 }).collect();
        let means: Vec<f32> = sums.iter().map(|&(s, n)| if n > 0.0 { (s / n) as f32 } else { 0.0 }).collect();
        let cmeans: Vec<f32> = canvases
            .iter()
            .map(|c| {
                let c = c.base();
                let s: f64 = c.data.chunks_exact(3).map(|p| rgb_to_hsv([p[0], p[1], p[2]])[2] as f64).sum();
                (s / c.pixel_count().max(1) as f64) as f32
            })
            .collect();
        (smooth, means, cmeans)
    };
    let mut field = vec![0f32; w * h * 4];
    field.par_chunks_mut(4).enumerate().for_each(|(i, f)| {
        let Some((l, k)) = tex_at(i) else { return };
        let b = boxes[l as usize].expect("a labelled pixel has a box");
        let mut rgb = match taps.filter(|t| t[i].weight != [0.0; 3]) {
            Some(all) => {
                let t = &all[i];
                let fp = tap_footprint(all, labels, i, w).unwrap_or(opts.scale);
                t.uv.iter().zip(t.weight).filter(|(_, wt)| *wt > 0.0).fold([0.0; 3], |acc, (uv, wt)| {
                    let c = canvases[k].sample(uv[0], uv[1], fp);
                    std::array::from_fn(|j| acc[j] + wt * c[j])
                })
            }
            None => {
                let (x, y) = ((i % w) as u32, (i / w) as u32);
                canvases[k].sample((x - b[0]) as f32 * opts.scale, (y - b[1]) as f32 * opts.scale, opts.scale)
            }
        };
        if opts.shading != Shading::None {
            let [th, ts, tv] = rgb_to_hsv(rgb);
            let pm = part_mean[l as usize].max(1e-4);
            let nv = match opts.shading {
                Shading::Relative => tv * smooth[i] / pm,
                Shading::Value => smooth[i] * tv / canvas_mean[k].max(1e-4),
                Shading::None => tv,
            };
            rgb = hsv_to_rgb([th, ts, nv.clamp(0.0, 1.0)]);
        }
        f.copy_from_slice(&[1.0, rgb[0], rgb[1], rgb[2]]);
    });
    // The blurred field feathers the weight and colours the band outside the part; inside,
    // each pixel keeps its own texture colour (blurring it would wash the texture out).
    let sharp = field.clone();
    let mut field = tent_blur(&field, w, h, 4, opts.feather as usize);
    for (f, s) in field.chunks_exact_mut(4).zip(sharp.chunks_exact(4)) {
        if s[0] > 0.0 {
            let k = f[0];
            f[1..].iter_mut().zip(&s[1..]).for_each(|(d, &c)| *d = k * c);
        }
    }
    let mut out = image.clone();
    let mut weight = Image::new(image.width, image.height, 1);
    out.data.par_chunks_mut(ch).zip(weight.data.par_iter_mut()).zip(field.par_chunks(4)).for_each(|((px, wt), f)| {
        let coverage = if ch == 4 { px[3].clamp(0.0, 1.0) } else { 1.0 };
        let k = (f[0].clamp(0.0, 1.0) * coverage * opts.strength).clamp(0.0, 1.0);
        *wt = k;
        if k <= 0.0 || f[0] <= 1e-6 {
            *wt = 0.0;
            return;
        }
        for c in 0..3 {
            let t = f[c + 1] / f[0];
            px[c] += k * (t - px[c]);
        }
    });
    Ok((out, weight))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-pixel black/white checkerboard canvas.
    fn checker(n: u32) -> Image {
        let mut c = Image::new(n, n, 3);
        for (i, px) in c.data.chunks_exact_mut(3).enumerate() {
            px.fill(((i % n as usize + i / n as usize) % 2) as f32);
        }
        c
    }

    fn one_part(w: u32, h: u32, x0: u32, x1: u32) -> LabelMap {
        let mut m = LabelMap::new("v", w, h, 1);
        for (i, l) in m.data.iter_mut().enumerate() {
            if (x0..x1).contains(&(i as u32 % w)) {
                *l = 0;
            }
        }
        m
    }

    fn opts(scale: f32, feather: u32) -> PasteOptions {
        PasteOptions { scale, feather, strength: 1.0, shading: Shading::None, shading_radius: 0 }
    }

    #[test]
    fn feathering_fades_the_edge_but_keeps_the_texture_sharp_inside() {
        let view = Image::new(24, 8, 3);
        let labels = one_part(24, 8, 6, 20);
        let canvas = MipCanvas::new(checker(32));
        let (out, weight) = paste(&view, &labels, |_| Some(0), &[canvas], None, &opts(1.0, 2)).unwrap();
        // Deep inside, full weight and the checkerboard itself, not its blur (0.5 grey).
        let at = |x: usize, y: usize| out.data[(y * 24 + x) * 3];
        for x in 11..15 {
            assert!((weight.data[4 * 24 + x] - 1.0).abs() < 1e-6);
            assert!((at(x, 4) - at(x + 1, 4)).abs() > 0.99, "texture blurred at x {x}: {}", at(x, 4));
        }
        // At the part's edge the weight fades, and outside it falls to nothing.
        assert!(weight.data[4 * 24 + 6] < 0.9 && weight.data[4 * 24 + 6] > 0.1);
        assert_eq!(weight.data[4 * 24], 0.0);
    }

    #[test]
    fn a_view_pixel_spanning_many_canvas_pixels_reads_their_average() {
        // At 4 canvas pixels per view pixel a checkerboard must read as grey, not alias to
        // black or white.
        let view = Image::new(8, 8, 3);
        let labels = one_part(8, 8, 0, 8);
        let canvas = MipCanvas::new(checker(40));
        let (out, _) = paste(&view, &labels, |_| Some(0), &[canvas], None, &opts(4.0, 0)).unwrap();
        for v in out.data.iter() {
            assert!((v - 0.5).abs() < 0.05, "aliased: {v}");
        }
        // At one canvas pixel per view pixel, it stays a checkerboard.
        let canvas = MipCanvas::new(checker(40));
        let (out, _) = paste(&view, &labels, |_| Some(0), &[canvas], None, &opts(1.0, 0)).unwrap();
        assert!((out.data[0] - out.data[3]).abs() > 0.99);
    }
}
