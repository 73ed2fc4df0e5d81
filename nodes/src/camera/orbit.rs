//! Orbit cameras around a scene that comes without a dataset: N cameras on a circle at
//! one elevation, or on a spiral band of the sphere between two elevations, all looking
//! at a centre. Pure function of the spec: deterministic.

use anyhow::{Result, ensure};
use glam::DVec3;

use super::Camera;
use crate::geometry::unit;

/// Axis-aligned bounds of a point set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Bounds {
    /// Bounds of the finite points; None when there are none.
    pub fn from_points(points: &[[f32; 3]]) -> Option<Bounds> {
        Bounds::from_points_trimmed(points, 0.0)
    }

    /// Per-axis bounds between the `trim` and `1 - trim` quantiles of the finite points, so a
    /// few far-away floaters of a trained scene do not set the framing. `trim` in [0, 0.5).
    pub fn from_points_trimmed(points: &[[f32; 3]], trim: f64) -> Option<Bounds> {
        let trim = if trim.is_finite() { trim.clamp(0.0, 0.499) } else { 0.0 };
        let mut min = [0.0; 3];
        let mut max = [0.0; 3];
        let mut axis: Vec<f32> = Vec::with_capacity(points.len());
        for k in 0..3 {
            axis.clear();
            axis.extend(points.iter().filter(|p| p.iter().all(|v| v.is_finite())).map(|p| p[k]));
            if axis.is_empty() {
                return None;
            }
            let last = axis.len() - 1;
            let lo = (trim * last as f64).floor() as usize;
            let hi = last - lo;
            let (_, &mut lo_v, _) = axis.select_nth_unstable_by(lo, f32::total_cmp);
            let (_, &mut hi_v, _) = axis.select_nth_unstable_by(hi, f32::total_cmp);
            min[k] = lo_v as f64;
            max[k] = hi_v as f64;
        }
        Some(Bounds { min, max })
    }

    pub fn center(&self) -> [f64; 3] {
        ((DVec3::from(self.min) + DVec3::from(self.max)) * 0.5).to_array()
    }

    /// Radius of the bounding sphere around [`Bounds::center`]: half the diagonal.
    pub fn radius(&self) -> f64 {
        0.5 * (DVec3::from(self.max) - DVec3::from(self.min)).length()
    }
}

/// Where orbit cameras go and what they see.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbitSpec {
    pub center: [f64; 3],
    /// World direction that is up in every image.
    pub up: [f64; 3],
    /// Distance from the centre to every camera.
    pub distance: f64,
    pub count: usize,
    /// Elevation above the plane through the centre perpendicular to `up`, degrees.
    pub elevation_deg: f64,
    /// When set, cameras spiral from `elevation_deg` to this elevation with golden-angle
    /// azimuth steps, evenly by area on the sphere; otherwise they share one circle.
    pub elevation_max_deg: Option<f64>,
    /// Azimuth of the first camera, degrees.
    pub start_azimuth_deg: f64,
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view, radians.
    pub fov_x: f64,
}

/// The distance at which a sphere of `radius` just fits a camera's narrower field of view.
pub fn fit_distance(radius: f64, width: u32, height: u32, fov_x: f64) -> f64 {
    let f = super::focal_for_fov(fov_x, width);
    let fov_y = 2.0 * (height as f64 / (2.0 * f)).atan();
    radius / (0.5 * fov_x.min(fov_y)).sin()
}

pub fn orbit_cameras(spec: &OrbitSpec) -> Result<Vec<Camera>> {
    ensure!(spec.count >= 1, "orbit needs at least one camera");
    ensure!(spec.distance.is_finite() && spec.distance > 0.0, "orbit distance {} must be positive", spec.distance);
    ensure!(spec.center.iter().all(|v| v.is_finite()), "orbit centre {:?} is not finite", spec.center);
    let up = unit(DVec3::from(spec.up)).ok_or_else(|| anyhow::anyhow!("up vector {:?} has no direction", spec.up))?;
    let center = DVec3::from(spec.center);
    let (e1, e2) = horizontal_axes(up);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let start = spec.start_azimuth_deg.to_radians();
    let n = spec.count as f64;
    let check_elevation = |e: f64, strict: bool| {
        let ok = if strict { e.abs() < 90.0 } else { e.abs() <= 90.0 };
        ensure!(ok && e.is_finite(), "elevation {e} degrees is out of range");
        Ok(())
    };
    check_elevation(spec.elevation_deg, spec.elevation_max_deg.is_none())?;
    if let Some(e) = spec.elevation_max_deg {
        check_elevation(e, false)?;
    }
    (0..spec.count)
        .map(|i| {
            let (azimuth, elevation) = match spec.elevation_max_deg {
                None => (start + std::f64::consts::TAU * i as f64 / n, spec.elevation_deg.to_radians()),
                Some(max) => {
                    // Uniform in sin(elevation) = uniform by area; midpoints never hit a pole.
                    let (s0, s1) = (spec.elevation_deg.to_radians().sin(), max.to_radians().sin());
                    let s = s0 + (s1 - s0) * (i as f64 + 0.5) / n;
                    (start + golden * i as f64, s.clamp(-1.0, 1.0).asin())
                }
            };
            let horizontal = e1 * azimuth.cos() + e2 * azimuth.sin();
            let dir = horizontal * elevation.cos() + up * elevation.sin();
            let eye = center + dir * spec.distance;
            Camera::look_at(eye.to_array(), spec.center, up.to_array(), spec.width, spec.height, spec.fov_x)
        })
        .collect()
}

/// Two unit vectors spanning the plane perpendicular to `up`, chosen deterministically.
fn horizontal_axes(up: DVec3) -> (DVec3, DVec3) {
    let a = [DVec3::X, DVec3::Y, DVec3::Z]
        .into_iter()
        .min_by(|a, b| a.dot(up).abs().total_cmp(&b.dot(up).abs()))
        .expect("three axes");
    let e1 = unit(a - up * a.dot(up)).expect("an axis least aligned with up is not parallel to it");
    (e1, up.cross(e1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> OrbitSpec {
        OrbitSpec {
            center: [0.5, -1.0, 2.0],
            up: [0.0, 0.0, 1.0],
            distance: 3.0,
            count: 8,
            elevation_deg: 30.0,
            elevation_max_deg: None,
            start_azimuth_deg: 0.0,
            width: 40,
            height: 30,
            fov_x: 0.8,
        }
    }

    #[test]
    fn circle_cameras_sit_at_distance_and_elevation_and_look_at_centre() {
        let s = spec();
        let cams = orbit_cameras(&s).unwrap();
        assert_eq!(cams.len(), 8);
        for cam in &cams {
            let [u, v] = cam.project(s.center).unwrap();
            assert!((u - 20.0).abs() < 1e-9 && (v - 15.0).abs() < 1e-9);
            let d = DVec3::from(cam.center()) - DVec3::from(s.center);
            assert!((d.length() - 3.0).abs() < 1e-9);
            assert!((d[2] / 3.0 - 30f64.to_radians().sin()).abs() < 1e-9);
        }
        assert_eq!(cams, orbit_cameras(&s).unwrap());
    }

    #[test]
    fn spiral_spans_the_elevation_band() {
        let s = OrbitSpec { elevation_deg: -90.0, elevation_max_deg: Some(90.0), count: 50, ..spec() };
        let cams = orbit_cameras(&s).unwrap();
        let heights: Vec<f64> = cams.iter().map(|c| c.center()[2] - s.center[2]).collect();
        assert!(heights.iter().all(|h| h.abs() < 3.0));
        assert!(heights[0] < -2.9 && heights[49] > 2.9);
        assert!(orbit_cameras(&OrbitSpec { elevation_deg: 90.0, ..spec() }).is_err());
    }

    #[test]
    fn trimmed_bounds_ignore_floaters() {
        let mut pts: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 / 99.0, 0.0, 1.0]).collect();
        pts.push([1000.0, 0.0, 1.0]);
        pts.push([f32::NAN, 0.0, 0.0]);
        let all = Bounds::from_points(&pts).unwrap();
        assert_eq!(all.max[0], 1000.0);
        let trimmed = Bounds::from_points_trimmed(&pts, 0.02).unwrap();
        assert!(trimmed.max[0] < 1.0 && trimmed.min[0] > 0.0);
        assert!(Bounds::from_points(&[]).is_none());
        assert!((fit_distance(1.0, 10, 10, std::f64::consts::FRAC_PI_2) - 2f64.sqrt()).abs() < 1e-9);
    }
}
