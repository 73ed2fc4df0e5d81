//! RGB <-> HSV (hue in turns, 0..1) and the statistics ICE-G's colour edit uses.

/// RGB in 0..1 to (h, s, v), h in [0, 1).
pub fn rgb_to_hsv(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb;
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let v = max;
    let s = if max > 0.0 { delta / max } else { 0.0 };
    let h = if delta <= 0.0 {
        0.0
    } else if max == r {
        ((g - b) / delta).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / delta + 2.0) / 6.0
    } else {
        ((r - g) / delta + 4.0) / 6.0
    };
    [h.rem_euclid(1.0), s, v]
}

pub fn hsv_to_rgb(hsv: [f32; 3]) -> [f32; 3] {
    let [h, s, v] = hsv;
    let h6 = h.rem_euclid(1.0) * 6.0;
    let sector = h6.floor();
    let f = h6 - sector;
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match sector as u32 % 6 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// Weighted circular mean of hues (turns) and arithmetic mean of saturations.
/// Hue is weighted by saturation too, so near-grey pixels (whose hue is noise)
/// barely count. Returns None when the total weight is zero.
pub fn mean_hue_saturation(pixels: impl Iterator<Item = ([f32; 3], f32)>) -> Option<(f32, f32)> {
    let (mut sx, mut sy, mut ss, mut w) = (0f64, 0f64, 0f64, 0f64);
    for (rgb, weight) in pixels {
        if weight <= 0.0 {
            continue;
        }
        let [h, s, _] = rgb_to_hsv(rgb);
        let angle = h as f64 * std::f64::consts::TAU;
        let hue_weight = weight as f64 * s as f64;
        sx += hue_weight * angle.cos();
        sy += hue_weight * angle.sin();
        ss += weight as f64 * s as f64;
        w += weight as f64;
    }
    if w <= 0.0 {
        return None;
    }
    let hue = if sx == 0.0 && sy == 0.0 {
        0.0
    } else {
        sy.atan2(sx).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU
    };
    Some((hue as f32, (ss / w) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_round_trip() {
        for rgb in [[0.2, 0.4, 0.9], [1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.1, 0.8, 0.3], [0.9, 0.2, 0.7]] {
            let back = hsv_to_rgb(rgb_to_hsv(rgb));
            for c in 0..3 {
                assert!((back[c] - rgb[c]).abs() < 1e-5, "{rgb:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn circular_mean_wraps_around_red() {
        // Hues 0.95 and 0.05 average to red (0.0), not cyan (0.5).
        let a = hsv_to_rgb([0.95, 1.0, 1.0]);
        let b = hsv_to_rgb([0.05, 1.0, 1.0]);
        let (h, s) = mean_hue_saturation([(a, 1.0), (b, 1.0)].into_iter()).unwrap();
        assert!(!(0.01..=0.99).contains(&h), "mean hue {h}");
        assert!((s - 1.0).abs() < 1e-5);
    }
}
