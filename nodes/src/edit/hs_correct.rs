//! The colour stage's targets for textured parts: the texture stage's renders with each
//! part's hue and saturation statistics moved onto the reformed views'.
//!
//! NNFM matches VGG-feature structure, which is weakly sensitive to colour, so a texture
//! stage's result drifts in hue and saturation. Copying the reformed views' hue and
//! saturation pixel by pixel would bring back the reformer's per-view placement, which does
//! not agree between views; one transform per part, pooled over all views, is the same in
//! every view and keeps the pattern the texture stage learnt. Per part: rotate hue by the
//! difference of the saturation-weighted circular means, map saturation affinely so its
//! mean and spread match; value (brightness, shading) is the render's.

use crate::imaging::hsv::{hsv_to_rgb, rgb_to_hsv};

/// Running hue/saturation statistics of one part's pixels.
#[derive(Clone, Copy, Debug, Default)]
pub struct HsStats {
    cos: f64,
    sin: f64,
    s: f64,
    s2: f64,
    n: f64,
}

impl HsStats {
    pub fn add(&mut self, rgb: [f32; 3]) {
        let [h, s, _] = rgb_to_hsv(rgb.map(|v| v.clamp(0.0, 1.0)));
        let a = h as f64 * std::f64::consts::TAU;
        self.cos += s as f64 * a.cos();
        self.sin += s as f64 * a.sin();
        self.s += s as f64;
        self.s2 += (s as f64).powi(2);
        self.n += 1.0;
    }
    /// Saturation-weighted circular-mean hue (0..1; None when every pixel is grey).
    fn hue(&self) -> Option<f64> {
        (self.cos.hypot(self.sin) > 1e-9).then(|| (self.sin.atan2(self.cos) / std::f64::consts::TAU).rem_euclid(1.0))
    }
    fn mean_std(&self) -> (f64, f64) {
        let m = self.s / self.n.max(1.0);
        (m, (self.s2 / self.n.max(1.0) - m * m).max(0.0).sqrt())
    }
}

/// Maps a part's rendered hue and saturation onto its target's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HsCorrection {
    /// Added to hue (turns, 0..1 wraps).
    pub hue_shift: f32,
    pub sat_scale: f32,
    pub sat_offset: f32,
}

impl HsCorrection {
    pub const IDENTITY: HsCorrection = HsCorrection { hue_shift: 0.0, sat_scale: 1.0, sat_offset: 0.0 };

    /// The correction taking `render`'s statistics to `target`'s (identity where either is empty).
    pub fn between(render: &HsStats, target: &HsStats) -> HsCorrection {
        if render.n < 1.0 || target.n < 1.0 {
            return HsCorrection::IDENTITY;
        }
        let hue_shift = match (render.hue(), target.hue()) {
            (Some(r), Some(t)) => (t - r) as f32,
            _ => 0.0,
        };
        let (mr, sr) = render.mean_std();
        let (mt, st) = target.mean_std();
        // A flat render keeps its (zero) spread instead of blowing noise up.
        let scale = if sr > 1e-3 { (st / sr).min(4.0) } else { 1.0 };
        HsCorrection { hue_shift, sat_scale: scale as f32, sat_offset: (mt - scale * mr) as f32 }
    }

    pub fn apply(&self, rgb: [f32; 3]) -> [f32; 3] {
        let [h, s, v] = rgb_to_hsv(rgb.map(|x| x.clamp(0.0, 1.0)));
        let h = (h + self.hue_shift).rem_euclid(1.0);
        let s = (s * self.sat_scale + self.sat_offset).clamp(0.0, 1.0);
        hsv_to_rgb([h, s, v])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_hue_and_saturation_statistics_and_keeps_value() {
        // Render: reddish at saturation 0.2..0.4; target: blue at 0.5..0.9.
        let render: Vec<[f32; 3]> = (0..20).map(|i| hsv_to_rgb([0.02, 0.2 + 0.01 * i as f32, 0.6])).collect();
        let target: Vec<[f32; 3]> = (0..20).map(|i| hsv_to_rgb([0.6, 0.5 + 0.02 * i as f32, 0.3])).collect();
        let (mut r, mut t) = (HsStats::default(), HsStats::default());
        render.iter().for_each(|&p| r.add(p));
        target.iter().for_each(|&p| t.add(p));
        let c = HsCorrection::between(&r, &t);
        let mut out = HsStats::default();
        for &p in &render {
            let q = c.apply(p);
            assert!((rgb_to_hsv(q)[2] - 0.6).abs() < 1e-5, "value kept");
            out.add(q);
        }
        assert!((out.hue().unwrap() - 0.6).abs() < 1e-3, "{:?}", out.hue());
        let ((m, s), (mt, st)) = (out.mean_std(), t.mean_std());
        assert!((m - mt).abs() < 1e-3 && (s - st).abs() < 1e-3, "{m} {s} vs {mt} {st}");
        // Nothing to learn from: identity.
        assert_eq!(HsCorrection::between(&HsStats::default(), &t), HsCorrection::IDENTITY);
    }
}
