//! Summary numbers of a scene: bounds, and activated opacity and scale ranges.

use serde::Serialize;

use super::Gaussians;
use super::quant::sigmoid;

/// Axis-aligned box of the Gaussians' centres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Bounds {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl Bounds {
    pub fn size(&self) -> [f32; 3] {
        [0, 1, 2].map(|a| self.max[a] - self.min[a])
    }
    pub fn center(&self) -> [f32; 3] {
        [0, 1, 2].map(|a| 0.5 * (self.min[a] + self.max[a]))
    }
}

/// Min, mean and max of a quantity over the Gaussians.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Range {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
}

impl Range {
    /// Sums in order, so the mean is the same on every run.
    fn of(values: impl Iterator<Item = f64>) -> Option<Range> {
        let (mut min, mut max, mut sum, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
        for v in values {
            min = min.min(v);
            max = max.max(v);
            sum += v;
            n += 1;
        }
        (n > 0).then(|| Range { min, mean: sum / n as f64, max })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stats {
    /// sigmoid(opacity logit).
    pub opacity: Range,
    /// exp of each Gaussian's largest log-scale.
    pub max_scale: Range,
}

impl<T: Copy + Into<f64>> Gaussians<T> {
    /// Bounds of the centres; None for an empty scene.
    pub fn bounds(&self) -> Option<Bounds> {
        let first = self.means.first()?;
        let mut b = Bounds { min: first.map(|v| v.into() as f32), max: first.map(|v| v.into() as f32) };
        for m in &self.means {
            for (a, &v) in m.iter().enumerate() {
                let v = v.into() as f32;
                b.min[a] = b.min[a].min(v);
                b.max[a] = b.max[a].max(v);
            }
        }
        Some(b)
    }

    /// Opacity and scale ranges; None for an empty scene.
    pub fn stats(&self) -> Option<Stats> {
        let opacity = Range::of(self.opacity_logits.iter().map(|&o| sigmoid::<f64>(o.into())))?;
        let max_scale =
            Range::of(self.log_scales.iter().map(|s| s.iter().map(|&l| l.into()).fold(f64::MIN, f64::max).exp()))?;
        Some(Stats { opacity, max_scale })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_and_stats_of_two_gaussians() {
        let g = Gaussians::<f32> {
            sh_degree: 0,
            means: vec![[1.0, -2.0, 3.0], [-1.0, 5.0, 0.0]],
            log_scales: vec![[0.0, -1.0, -2.0], [2.0f32.ln(), 0.0, 0.0]],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            opacity_logits: vec![0.0, 0.0],
            sh: vec![0.0; 6],
        };
        let b = g.bounds().unwrap();
        assert_eq!(b, Bounds { min: [-1.0, -2.0, 0.0], max: [1.0, 5.0, 3.0] });
        let s = g.stats().unwrap();
        assert_eq!(s.opacity.mean, 0.5);
        assert!((s.max_scale.max - 2.0).abs() < 1e-6 && (s.max_scale.min - 1.0).abs() < 1e-12);
        assert!(Gaussians::<f32>::default().bounds().is_none());
    }
}
