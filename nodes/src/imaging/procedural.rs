//! Procedural textures for the texture demos (no downloads): deterministic for a seed.

use crate::artifact::Image;
use crate::imaging::hsv::hsv_to_rgb;

/// A small deterministic hash to [0, 1).
fn hash(a: u64, b: u64, seed: u64) -> f32 {
    let mut h = a.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ b.wrapping_mul(0xc2b2_ae3d_27d4_eb4f) ^ seed;
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Red-brown bricks in a running bond with light mortar, each brick's hue and value jittered
/// and a fine grain on top: a texture with clear structure at the scale of VGG's relu3 cells
/// (bricks `brick_w` x `brick_h` pixels, mortar 2 px). RGB.
pub fn bricks(width: u32, height: u32, brick_w: u32, brick_h: u32, seed: u64) -> Image {
    let mut img = Image::new(width, height, 3);
    let (bw, bh) = (brick_w.max(4), brick_h.max(4));
    for y in 0..height {
        let row = y / bh;
        let shift = if row % 2 == 1 { bw / 2 } else { 0 };
        for x in 0..width {
            let xs = x + shift;
            let col = xs / bw;
            let mortar = y % bh < 2 || xs % bw < 2;
            let grain = hash(x as u64, y as u64, seed) - 0.5;
            let rgb = if mortar {
                hsv_to_rgb([0.11, 0.12, 0.82 + 0.08 * grain])
            } else {
                let j = hash(col as u64, row as u64, seed ^ 0xb71c);
                hsv_to_rgb([0.02 + 0.03 * j, 0.62 + 0.15 * j, (0.48 + 0.2 * j + 0.1 * grain).clamp(0.0, 1.0)])
            };
            let i = (y * width + x) as usize * 3;
            img.data[i..i + 3].copy_from_slice(&rgb);
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bricks_are_deterministic_and_have_mortar_and_bricks() {
        let a = bricks(48, 32, 16, 8, 1);
        assert_eq!(a, bricks(48, 32, 16, 8, 1));
        assert_ne!(a, bricks(48, 32, 16, 8, 2));
        let light = a.data.chunks_exact(3).filter(|p| p[0] > 0.7 && p[2] > 0.6).count();
        let red = a.data.chunks_exact(3).filter(|p| p[0] > p[1] + 0.1 && p[0] > p[2] + 0.1).count();
        assert!(light > 48 * 32 / 8 && red > 48 * 32 / 2, "{light} mortar, {red} brick pixels");
    }
}
