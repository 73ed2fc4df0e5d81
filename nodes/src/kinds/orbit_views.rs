use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, View};
use crate::camera::orbit::{Bounds, OrbitSpec, fit_distance, orbit_cameras};
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::splat::Gaussians;

/// Params of `orbit_views`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OrbitViewsParams {
    /// Number of cameras.
    #[schemars(range(min = 1, max = 10000))]
    #[serde(default = "default_count")]
    pub count: usize,
    /// Elevation above the horizontal plane through the centre, degrees.
    #[schemars(range(min = -90.0, max = 90.0))]
    #[serde(default = "default_elevation")]
    pub elevation: f64,
    /// When set, cameras spiral from `elevation` to this elevation (degrees), evenly over that band of the sphere; otherwise they share one circle.
    #[schemars(range(min = -90.0, max = 90.0))]
    #[serde(default)]
    pub elevation_max: Option<f64>,
    /// Image width in pixels.
    #[schemars(range(min = 1, max = 16384))]
    #[serde(default = "default_side")]
    pub width: u32,
    /// Image height in pixels.
    #[schemars(range(min = 1, max = 16384))]
    #[serde(default = "default_side")]
    pub height: u32,
    /// Horizontal field of view, degrees.
    #[schemars(range(min = 1.0, max = 170.0))]
    #[serde(default = "default_fov")]
    pub fov: f64,
    /// World up direction. Default [0, -1, 0], right for COLMAP-trained scenes (the usual downloaded splat); NeRF-synthetic scenes use [0, 0, 1].
    #[serde(default = "default_up")]
    pub up: [f64; 3],
    /// Point the cameras look at; default the centre of the splat's bounds.
    #[serde(default)]
    pub center: Option<[f64; 3]>,
    /// Camera distance from the centre; default: the splat's bounding sphere just fits the view, times `margin`.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[serde(default)]
    pub radius: Option<f64>,
    /// Extra distance factor when the radius comes from the bounds.
    #[schemars(range(min = 0.1, max = 100.0))]
    #[serde(default = "default_margin")]
    pub margin: f64,
    /// Fraction of Gaussian centres ignored at each end of every axis when taking the bounds (floaters of trained scenes).
    #[schemars(range(min = 0.0, max = 0.45))]
    #[serde(default = "default_trim")]
    pub trim: f64,
    /// Azimuth of the first camera, degrees.
    #[serde(default)]
    pub start_azimuth: f64,
}

fn default_count() -> usize {
    24
}
fn default_elevation() -> f64 {
    20.0
}
fn default_side() -> u32 {
    512
}
fn default_fov() -> f64 {
    50.0
}
fn default_up() -> [f64; 3] {
    [0.0, -1.0, 0.0]
}
fn default_margin() -> f64 {
    1.1
}
fn default_trim() -> f64 {
    0.01
}

pub struct OrbitViews;

impl Node for OrbitViews {
    type Params = OrbitViewsParams;
    const NAME: &'static str = "orbit_views";
    const DOC: &'static str = "Cameras on a circle (or a spiral band of the sphere) around a scene, all looking at \
its centre: for scenes that come without a dataset. Centre and distance come from the linked splat's bounds \
(trimmed of floaters) or from the `center` / `radius` params. Views have no images; names are orbit_000, ...";

    fn inputs() -> Vec<Port> {
        vec![Port::optional("splat", ArtifactType::Splat, "scene whose Gaussian centres give the bounds")]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("views", ArtifactType::ViewSet, "orbit cameras, no images")]
    }
    fn check(p: &OrbitViewsParams) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        // Plain ranges are schema attributes (the engine checks them); these need more.
        let limit = if p.elevation_max.is_some() { 90.0 } else { 89.9 };
        if p.elevation.is_nan() || p.elevation.abs() > limit {
            return bad("elevation", format!("elevation {} must be within +-{limit} degrees", p.elevation));
        }
        if p.center.is_some_and(|c| !c.iter().all(|v| v.is_finite())) {
            return bad("center", "center must be finite".into());
        }
        if p.up.iter().all(|v| *v == 0.0) || !p.up.iter().all(|v| v.is_finite()) {
            return bad("up", "up must be a finite non-zero vector".into());
        }
        Ok(())
    }
    fn run(p: &OrbitViewsParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let fov_x = p.fov.to_radians();
        let bounds = match inputs.opt::<Gaussians>("splat")? {
            Some(g) => Some(
                Bounds::from_points_trimmed(&g.means, p.trim).context("the splat has no finite Gaussian centres")?,
            ),
            None => None,
        };
        let center = match (p.center, bounds) {
            (Some(c), _) => c,
            (None, Some(b)) => b.center(),
            (None, None) => anyhow::bail!("give a `center` param or link a `splat`"),
        };
        let distance = match (p.radius, bounds) {
            (Some(r), _) => r,
            (None, Some(b)) => {
                // A degenerate (single point) scene still gets a usable distance.
                let r = b.radius().max(1e-3);
                fit_distance(r, p.width, p.height, fov_x) * p.margin
            }
            (None, None) => anyhow::bail!("give a `radius` param or link a `splat`"),
        };
        let spec = OrbitSpec {
            center,
            up: p.up,
            distance,
            count: p.count,
            elevation_deg: p.elevation,
            elevation_max_deg: p.elevation_max,
            start_azimuth_deg: p.start_azimuth,
            width: p.width,
            height: p.height,
            fov_x,
        };
        let views: Vec<View> = orbit_cameras(&spec)?
            .into_iter()
            .enumerate()
            .map(|(i, camera)| View { name: format!("orbit_{i:03}"), camera, image: None, mask: None })
            .collect();
        Ok(Outputs::new().with("views", views))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Cameras on a band of the sphere around a splat, rendered.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "orbit": (kind: "orbit_views", inputs: { "splat": "scene.splat" },
              params: (count: 4, elevation: 10.0, elevation_max: 40.0, width: 32, height: 24)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "orbit.views" }),
    "save": (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/orbit")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::node::NoProgress;

    #[test]
    fn orbits_a_splat_keeping_it_in_view() {
        let g =
            Gaussians::<f32> { means: vec![[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0], [0.0, 0.0, 1.0]], ..Default::default() };
        let params: OrbitViewsParams =
            serde_json::from_str(r#"{"count": 6, "width": 64, "height": 48, "trim": 0.0}"#).unwrap();
        let mut inputs = Inputs::default();
        inputs.insert("splat", std::sync::Arc::new(Artifact::Splat(g.clone())));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = OrbitViews::run(&params, &inputs, &ctx).unwrap();
        let Some(Artifact::ViewSet(views)) = out.map.get("views") else { panic!("no views") };
        assert_eq!(views.len(), 6);
        assert_eq!(views[5].name, "orbit_005");
        for v in views {
            let [u, vv] = v.camera.project([0.0, 0.0, 1.0]).unwrap();
            assert!((u - 32.0).abs() < 1e-9 && (vv - 24.0).abs() < 1e-9);
            for m in &g.means {
                let [u, vv] = v.camera.project(m.map(|x| x as f64)).unwrap();
                assert!((0.0..64.0).contains(&u) && (0.0..48.0).contains(&vv), "{u} {vv}");
            }
        }
        assert!(OrbitViews::run(&params, &Inputs::default(), &ctx).is_err());
    }
}
