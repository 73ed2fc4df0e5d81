//! Recolouring a view by its part map: each part's pixels take the part's hue and
//! saturation and keep their value (so shading and texture survive). Part edges are
//! feathered: the per-pixel edit weight and the target colour (as a saturation-weighted
//! hue vector, so hues blend around the circle) are blurred with a tent filter of the
//! feather radius, so neither a hard weight step nor a hue step is trained into the splat.

use anyhow::{Result, ensure};
use rayon::prelude::*;

use crate::artifact::{Image, LabelMap, NO_LABEL};
use crate::imaging::hsv::{hsv_to_rgb, rgb_to_hsv};

/// Target hue (turns, 0..1) and saturation of a part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartColor {
    pub hue: f32,
    pub saturation: f32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecolorOptions {
    /// Added to value in the edited region.
    pub value_shift: f32,
    /// Blend between the original (0) and the recoloured image (1).
    pub strength: f32,
    /// Radius in pixels of each of the two box passes of the edge feather (0: hard edges).
    pub feather: u32,
}

/// Box mean of radius `r` along rows (`horizontal`) or columns of an interleaved
/// `w` x `h` x `ch` field, windows clipped at the border. Running sums in f64 per line,
/// lines in parallel: the result does not depend on the thread count.
fn box_pass(src: &[f32], w: usize, h: usize, ch: usize, r: usize, horizontal: bool) -> Vec<f32> {
    let mut out = vec![0.0f32; src.len()];
    let (lines, len) = if horizontal { (h, w) } else { (w, h) };
    let at = move |line: usize, k: usize| if horizontal { line * w + k } else { k * w + line };
    let results: Vec<Vec<f32>> = (0..lines)
        .into_par_iter()
        .map(|line| {
            let mut acc = vec![0f64; ch];
            let mut res = vec![0f32; len * ch];
            // Window [k - r, k + r] clipped to [0, len).
            for k in 0..r.min(len) {
                for c in 0..ch {
                    acc[c] += src[at(line, k) * ch + c] as f64;
                }
            }
            for k in 0..len {
                if k + r < len {
                    for c in 0..ch {
                        acc[c] += src[at(line, k + r) * ch + c] as f64;
                    }
                }
                if k > r {
                    for c in 0..ch {
                        acc[c] -= src[at(line, k - r - 1) * ch + c] as f64;
                    }
                }
                let n = (k + r).min(len - 1) + 1 - k.saturating_sub(r);
                for c in 0..ch {
                    res[k * ch + c] = (acc[c] / n as f64) as f32;
                }
            }
            res
        })
        .collect();
    for (line, res) in results.iter().enumerate() {
        for k in 0..len {
            let p = at(line, k);
            out[p * ch..(p + 1) * ch].copy_from_slice(&res[k * ch..(k + 1) * ch]);
        }
    }
    out
}

/// Tent blur (two box passes each way) of radius `r`.
pub fn tent_blur(field: &[f32], w: usize, h: usize, ch: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return field.to_vec();
    }
    let mut f = field.to_vec();
    for _ in 0..2 {
        f = box_pass(&f, w, h, ch, r, true);
        f = box_pass(&f, w, h, ch, r, false);
    }
    f
}

/// Recolours `image` (RGB or RGBA; alpha is kept, and scales the edit so the background
/// stays as it is) by `labels`. Returns the image and the edit weight (1 channel, 0..1).
pub fn recolor(
    image: &Image,
    labels: &LabelMap,
    color_of: impl Fn(u32) -> Option<PartColor>,
    opts: &RecolorOptions,
) -> Result<(Image, Image)> {
    ensure!(image.channels >= 3, "recolour needs an RGB or RGBA image, got {} channels", image.channels);
    labels.ensure_size_of(image)?;
    let (w, h) = (image.width as usize, image.height as usize);
    let colors: Vec<Option<PartColor>> = (0..labels.count).map(&color_of).collect();
    // Field per pixel: weight, s cos(hue), s sin(hue), s (all times the weight).
    let mut field = vec![0.0f32; w * h * 4];
    for (px, &l) in field.chunks_exact_mut(4).zip(&labels.data) {
        if l == NO_LABEL {
            continue;
        }
        if let Some(c) = colors[l as usize] {
            let a = c.hue * std::f32::consts::TAU;
            px.copy_from_slice(&[1.0, c.saturation * a.cos(), c.saturation * a.sin(), c.saturation]);
        }
    }
    let field = tent_blur(&field, w, h, 4, opts.feather as usize);
    let ch = image.channels as usize;
    let mut out = image.clone();
    let mut weight = Image::new(image.width, image.height, 1);
    out.data.par_chunks_mut(ch).zip(weight.data.par_iter_mut()).zip(field.par_chunks(4)).for_each(|((px, wt), f)| {
        let coverage = if ch == 4 { px[3].clamp(0.0, 1.0) } else { 1.0 };
        let k = (f[0].clamp(0.0, 1.0) * coverage * opts.strength).clamp(0.0, 1.0);
        *wt = k;
        if k <= 0.0 {
            return;
        }
        let hue = f[2].atan2(f[1]).rem_euclid(std::f32::consts::TAU) / std::f32::consts::TAU;
        let sat = (f[3] / f[0]).clamp(0.0, 1.0);
        let [_, _, v] = rgb_to_hsv([px[0], px[1], px[2]]);
        let new = hsv_to_rgb([hue, sat, (v + opts.value_shift).clamp(0.0, 1.0)]);
        for c in 0..3 {
            px[c] += k * (new[c] - px[c]);
        }
    });
    Ok((out, weight))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_parts() -> (Image, LabelMap) {
        // 20x4: left half part 0, right half part 1, grey of rising value.
        let (w, h) = (20u32, 4u32);
        let mut img = Image::new(w, h, 3);
        let mut map = LabelMap::new("v", w, h, 2);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let v = 0.3 + 0.02 * x as f32;
                img.data[i * 3..i * 3 + 3].fill(v);
                map.data[i] = if x < 10 { 0 } else { 1 };
            }
        }
        (img, map)
    }

    #[test]
    fn parts_take_their_hue_and_keep_value_away_from_edges() {
        let (img, map) = two_parts();
        let colors = [PartColor { hue: 0.0, saturation: 0.8 }, PartColor { hue: 2.0 / 3.0, saturation: 0.5 }];
        let opts = RecolorOptions { value_shift: 0.0, strength: 1.0, feather: 2 };
        let (out, wt) = recolor(&img, &map, |l| Some(colors[l as usize]), &opts).unwrap();
        for x in [0usize, 2, 17, 19] {
            let i = 20 + x;
            let [h, s, v] = rgb_to_hsv([out.data[i * 3], out.data[i * 3 + 1], out.data[i * 3 + 2]]);
            let want = colors[(x >= 10) as usize];
            assert!((h - want.hue).abs() < 1e-4 && (s - want.saturation).abs() < 1e-4, "x {x}: {h} {s}");
            assert!((v - img.data[i * 3]).abs() < 1e-5);
            assert_eq!(wt.data[i], 1.0);
        }
        // Across the seam the hue changes over several pixels, not in one step.
        let hues: Vec<f32> = (6..14)
            .map(|x| {
                let i = 20 + x;
                rgb_to_hsv([out.data[i * 3], out.data[i * 3 + 1], out.data[i * 3 + 2]])[0]
            })
            .collect();
        let intermediate = hues.iter().filter(|&&h| h > 0.01 && (h - 2.0 / 3.0).abs() > 0.01).count();
        assert!(intermediate >= 2, "{hues:?}");
    }

    #[test]
    fn unmatched_parts_and_transparent_pixels_stay_and_edges_feather() {
        let (mut img, map) = two_parts();
        let only0 = |l: u32| (l == 0).then_some(PartColor { hue: 0.3, saturation: 1.0 });
        let opts = RecolorOptions { value_shift: 0.0, strength: 1.0, feather: 2 };
        let (out, wt) = recolor(&img, &map, only0, &opts).unwrap();
        // Far right untouched, weight ramps down smoothly across x = 10.
        assert_eq!(&out.data[(20 + 19) * 3..(20 + 20) * 3], &img.data[(20 + 19) * 3..(20 + 20) * 3]);
        let ramp: Vec<f32> = (5..16).map(|x| wt.data[20 + x]).collect();
        assert!(ramp.windows(2).all(|p| p[1] <= p[0]), "{ramp:?}");
        assert!(ramp.iter().filter(|&&v| v > 0.0 && v < 1.0).count() >= 4, "{ramp:?}");
        // RGBA: alpha 0 pixels are not edited, alpha is kept.
        img = Image {
            channels: 4,
            data: img.data.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 0.0]).collect(),
            ..img
        };
        let (out, wt) = recolor(&img, &map, only0, &opts).unwrap();
        assert_eq!(out, img);
        assert!(wt.data.iter().all(|&v| v == 0.0));
        let err = recolor(&img, &LabelMap::new("small", 3, 3, 1), only0, &opts).unwrap_err();
        assert!(err.to_string().contains("'small' is 3x3"), "{err}");
    }

    #[test]
    fn tent_blur_keeps_constants_and_mass() {
        let f = vec![0.5f32; 7 * 5 * 2];
        assert!(tent_blur(&f, 7, 5, 2, 3).iter().all(|&v| (v - 0.5).abs() < 1e-6));
        // Away from the border a unit impulse spreads into the tent 1 2 3 4 5 4 3 2 1 (/25).
        let mut d = vec![0.0f32; 15];
        d[7] = 1.0;
        let b = tent_blur(&d, 15, 1, 1, 2);
        assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{b:?}");
        for (k, want) in [(3, 1.0), (5, 3.0), (7, 5.0), (11, 1.0), (12, 0.0)] {
            assert!((b[k] - want / 25.0).abs() < 1e-6, "{b:?}");
        }
    }
}
