use crate::raster::backend::AnyRasterizer;
use anyhow::{Context, Result, bail, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, View};
use crate::camera::Camera;
use crate::camera::orbit::{Bounds, OrbitSpec, fit_distance, orbit_cameras};
use crate::camera::view_key::view_index;
use crate::imaging::color::Color;
use crate::imaging::resample::resize;
use crate::kinds::render_views::render_view_rgba;
use crate::kinds::sample_views::spread_indices_including;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::raster::RenderSettings;
use crate::splat::Gaussians;

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum ViewSource {
    /// Each sampled view's image is the render of the splat (RGBA, A = coverage).
    Render,
    /// Each sampled view keeps the dataset's image (needs linked `views` with images).
    Dataset,
}

/// Params of `view_sampler`.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug)]
#[serde(deny_unknown_fields)]
pub struct ViewSamplerParams {
    /// Fraction of the cameras to sample, rounded (the paper edits 20% of the views).
    #[schemars(range(max = 1.0))]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[serde(default = "fifth")]
    pub fraction: f64,
    /// Sample at least this many (capped at the number of cameras).
    #[schemars(range(min = 1))]
    #[serde(default = "three")]
    pub min_views: usize,
    /// Seed of the first pick of the farthest-point sampling.
    #[serde(default)]
    pub seed: u64,
    /// Image of each sampled view: `render` (RGBA render of the splat) or `dataset`.
    #[serde(default = "render")]
    pub source: ViewSource,
    /// RGB of uncovered pixels in renders (alpha 0 there, so compositing ignores it).
    #[serde(default = "black")]
    pub background: Color,
    /// Image width of every view (height follows the camera's aspect; intrinsics are rescaled).
    /// Default: the dataset's size, or 256 for orbit cameras.
    #[schemars(range(min = 8, max = 16384))]
    #[serde(default)]
    pub width: Option<u32>,
    /// Cameras always in the sample, by view name (a frame's file stem) or index, e.g. the
    /// view a mask was drawn on. They count toward `fraction`; the sampling continues from them.
    #[serde(default)]
    pub include: Vec<String>,
    /// Orbit cameras (no linked `views`): how many.
    #[schemars(range(min = 1, max = 10000))]
    #[serde(default = "thirty")]
    pub count: usize,
    /// Orbit cameras: elevation above the plane through the centre, degrees.
    #[schemars(range(min = -89.0, max = 89.0))]
    #[serde(default = "twenty")]
    pub elevation: f64,
    /// Orbit cameras: horizontal field of view, degrees.
    #[schemars(range(min = 1.0, max = 170.0))]
    #[serde(default = "fifty")]
    pub fov: f64,
    /// Orbit cameras: world up. Default [0, -1, 0] (COLMAP-trained scenes), as `orbit_views`.
    #[serde(default = "down_y")]
    pub up: [f64; 3],
}

fn fifth() -> f64 {
    0.2
}
fn three() -> usize {
    3
}
fn render() -> ViewSource {
    ViewSource::Render
}
fn black() -> Color {
    Color([0.0; 3])
}
fn thirty() -> usize {
    30
}
fn twenty() -> f64 {
    20.0
}
fn fifty() -> f64 {
    50.0
}
fn down_y() -> [f64; 3] {
    [0.0, -1.0, 0.0]
}

/// Default width of orbit cameras.
const ORBIT_WIDTH: u32 = 256;

pub struct ViewSampler;

/// How many of `n` cameras to sample: the rounded fraction, at least `min_views`, at most `n`.
pub fn sample_count(n: usize, fraction: f64, min_views: usize) -> usize {
    ((fraction * n as f64).round() as usize).max(min_views).min(n)
}

/// `camera` resized to `width` pixels wide; the height keeps the aspect (rounded, at least 1) and
/// the intrinsics scale by the exact per-axis size ratios.
pub fn rescale_camera(camera: &Camera, width: u32) -> Camera {
    if camera.width == width {
        return camera.clone();
    }
    let sx = width as f64 / camera.width as f64;
    let height = ((camera.height as f64 * sx).round() as u32).max(1);
    let sy = height as f64 / camera.height as f64;
    Camera {
        width,
        height,
        fx: camera.fx * sx,
        fy: camera.fy * sy,
        cx: camera.cx * sx,
        cy: camera.cy * sy,
        ..camera.clone()
    }
}

/// Cameras on a circle around the splat's bounds (1% trimmed of floaters), all looking at the
/// centre, at the distance where the bounding sphere fits the view with a 10% margin.
pub fn orbit_around(
    splat: &Gaussians,
    up: [f64; 3],
    count: usize,
    elevation_deg: f64,
    (width, height): (u32, u32),
    fov_deg: f64,
) -> Result<Vec<Camera>> {
    let bounds = Bounds::from_points_trimmed(&splat.means, 0.01).context("the splat has no finite Gaussian centres")?;
    let fov_x = fov_deg.to_radians();
    orbit_cameras(&OrbitSpec {
        center: bounds.center(),
        up,
        distance: fit_distance(bounds.radius().max(1e-3), width, height, fov_x) * 1.1,
        count,
        elevation_deg,
        elevation_max_deg: None,
        start_azimuth_deg: 0.0,
        width,
        height,
        fov_x,
    })
}

fn orbit(p: &ViewSamplerParams, splat: &Gaussians) -> Result<Vec<View>> {
    let width = p.width.unwrap_or(ORBIT_WIDTH);
    Ok(orbit_around(splat, p.up, p.count, p.elevation, (width, width), p.fov)?
        .into_iter()
        .enumerate()
        .map(|(i, camera)| View { name: format!("orbit_{i:03}"), camera, image: None, mask: None })
        .collect())
}

/// The dataset view at the sampler's size, keeping its image (resized when the size changed).
fn dataset_view(view: &View, width: Option<u32>) -> Result<View> {
    let image = view.image.as_ref().with_context(|| {
        format!("view '{}' has no image; source `dataset` needs views loaded with their images", view.name)
    })?;
    let camera = width.map_or_else(|| view.camera.clone(), |w| rescale_camera(&view.camera, w));
    let fit = |img: &Image| -> Result<Image> {
        if (img.width, img.height) == (camera.width, camera.height) {
            Ok(img.clone())
        } else {
            resize(img, camera.width, camera.height, image::imageops::FilterType::Triangle)
        }
    };
    Ok(View {
        name: view.name.clone(),
        image: Some(fit(image)?),
        mask: view.mask.as_ref().map(fit).transpose()?,
        camera,
    })
}

impl Node for ViewSampler {
    type Params = ViewSamplerParams;
    const NAME: &'static str = "view_sampler";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Pick the views to edit: a `fraction` of the cameras (default 0.2, at least \
`min_views`), spread over them by farthest-point sampling on camera centres and view directions (seeded, \
deterministic); with no linked `views`, orbit cameras around the splat's bounds. Sampled views carry the \
splat's RGBA render (A = coverage) or, with `source: dataset`, the dataset image; `heldout` holds the other \
cameras with RGBA renders of the splat, for evaluation. `width` renders everything small (intrinsics rescaled).";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Sample views of the built-in demo scene and keep the rest for evaluation.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("splat", ArtifactType::Splat, "scene to render"),
            Port::optional("views", ArtifactType::ViewSet, "dataset cameras (e.g. from load_views); none: orbit"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("views", ArtifactType::ViewSet, "the sampled views, in input order, with images"),
            Port::output("heldout", ArtifactType::ViewSet, "the other cameras, with RGBA renders of the splat"),
            Port::output(
                "cameras",
                ArtifactType::ViewSet,
                "every camera sampled from (the dataset's or the orbit's), unscaled, without images: where a mask was drawn",
            ),
        ]
    }
    fn check(p: &ViewSamplerParams) -> Result<(), (String, String)> {
        // Ranges come from the schema attributes (checked by the engine), which let NaN through.
        for (field, v) in [("fraction", p.fraction), ("elevation", p.elevation), ("fov", p.fov)] {
            if v.is_nan() {
                return Err((field.into(), format!("{field} must be a number, not NaN")));
            }
        }
        if p.up.iter().all(|v| *v == 0.0) || !p.up.iter().all(|v| v.is_finite()) {
            return Err(("up".into(), "up must be a finite non-zero vector".into()));
        }
        Ok(())
    }
    fn run(p: &ViewSamplerParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let splat = inputs.get::<Gaussians>("splat")?;
        ensure!(!splat.is_empty(), "input 'splat' has zero Gaussians: there is nothing to render or edit");
        splat.check_shapes().context("input 'splat' is malformed")?;
        let candidates: Vec<View> = match inputs.opt::<Vec<View>>("views")? {
            Some(v) if !v.is_empty() => v.clone(),
            // An empty dataset (load_views with path "") means no dataset, as if unlinked.
            _ if p.source == ViewSource::Dataset => {
                bail!("source `dataset` needs linked `views` with images; orbit cameras have none")
            }
            _ => orbit(p, splat)?,
        };
        let n = candidates.len();
        let k = sample_count(n, p.fraction, p.min_views);
        let cameras: Vec<&Camera> = candidates.iter().map(|v| &v.camera).collect();
        let mut include = Vec::with_capacity(p.include.len());
        for key in &p.include {
            let i = view_index(&candidates, key).context("param `include`")?;
            if !include.contains(&i) {
                include.push(i);
            }
        }
        let picked = spread_indices_including(&cameras, k, p.seed, &include);
        let k = picked.len();
        let mut is_picked = vec![false; n];
        for &i in &picked {
            is_picked[i] = true;
        }
        let settings = RenderSettings { background: p.background.0.map(f64::from), active_sh_degree: None };
        let done = std::sync::atomic::AtomicU64::new(0);
        ctx.progress.set_steps(n as u64);
        // Per view work, results in input order: deterministic.
        let prepared: Vec<View> = candidates
            .par_iter()
            .enumerate()
            .map(|(i, v)| {
                let out = if is_picked[i] && p.source == ViewSource::Dataset {
                    dataset_view(v, p.width)?
                } else {
                    let camera = p.width.map_or_else(|| v.camera.clone(), |w| rescale_camera(&v.camera, w));
                    let mut view = View { name: v.name.clone(), camera, image: None, mask: None };
                    view.image = Some(render_view_rgba(&AnyRasterizer::CPU, splat, &view, &settings)?);
                    view
                };
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                ctx.progress.step(d, &v.name);
                Ok(out)
            })
            .collect::<Result<_>>()?;
        let (mut views, mut heldout) = (Vec::with_capacity(k), Vec::with_capacity(n - k));
        for (i, v) in prepared.into_iter().enumerate() {
            if is_picked[i] { views.push(v) } else { heldout.push(v) }
        }
        ctx.progress.log(&format!("sampled {k} of {n} cameras; {} held out", heldout.len()));
        let cameras: Vec<View> =
            candidates.into_iter().map(|v| View { name: v.name, camera: v.camera, image: None, mask: None }).collect();
        Ok(Outputs::new().with("views", views).with("heldout", heldout).with("cameras", cameras))
    }
}

/// The kind's example graph (run by tests/node_examples.rs).
pub const EXAMPLE_GRAPH: &str = r#"(
  nodes: {
    "scene":  (kind: "load_splat", params: (path: "data/blobs.splat")),
    "sample": (kind: "view_sampler", inputs: { "splat": "scene.splat" },
               params: (count: 10, fraction: 0.3, width: 64, seed: 1)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "sample.heldout" }),
    "save":   (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/heldout")),
  },
)"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::edit::demo_scene::{DemoOptions, build};
    use crate::node::NoProgress;
    use std::sync::Arc;

    fn params(json: &str) -> ViewSamplerParams {
        serde_json::from_str(json).unwrap()
    }

    fn run(p: &ViewSamplerParams, splat: Gaussians, views: Option<Vec<View>>) -> Result<(Vec<View>, Vec<View>)> {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(splat)));
        if let Some(v) = views {
            inputs.insert("views", Arc::new(Artifact::ViewSet(v)));
        }
        let mut out = ViewSampler::run(p, &inputs, &ctx)?;
        let mut take = |port: &str| match out.map.remove(port) {
            Some(Artifact::ViewSet(v)) => v,
            _ => panic!("no {port}"),
        };
        Ok((take("views"), take("heldout")))
    }

    fn small_demo(views: usize) -> crate::edit::demo_scene::DemoScene {
        build(&DemoOptions { views, width: 40, height: 30, style_width: 32, style_height: 24, seed: 0 }).unwrap()
    }

    #[test]
    fn counts_follow_fraction_and_minimum() {
        assert_eq!(sample_count(40, 0.2, 3), 8);
        assert_eq!(sample_count(10, 0.2, 3), 3);
        assert_eq!(sample_count(2, 0.2, 3), 2);
        assert_eq!(sample_count(7, 1.0, 3), 7);
    }

    #[test]
    fn samples_spread_over_a_ring_deterministically_and_holds_out_the_rest() {
        let scene = small_demo(24);
        let p = params(r#"{"fraction": 0.25, "seed": 5, "width": 20}"#);
        let (views, heldout) = run(&p, scene.splat.clone(), Some(scene.views.clone())).unwrap();
        assert_eq!((views.len(), heldout.len()), (6, 18));
        // Complement: every input camera exactly once, input order kept within each set.
        let mut names: Vec<&str> = views.iter().chain(&heldout).map(|v| v.name.as_str()).collect();
        names.sort_unstable();
        let mut all: Vec<&str> = scene.views.iter().map(|v| v.name.as_str()).collect();
        all.sort_unstable();
        assert_eq!(names, all);
        assert!(views.windows(2).all(|w| w[0].name < w[1].name));
        // Spread: the picked centres are far apart compared with neighbouring cameras.
        let min_gap = |vs: &[&View]| {
            let mut m = f64::MAX;
            for (i, a) in vs.iter().enumerate() {
                for b in &vs[i + 1..] {
                    let (ca, cb) = (a.camera.center(), b.camera.center());
                    m = m.min((0..3).map(|k| (ca[k] - cb[k]).powi(2)).sum::<f64>().sqrt());
                }
            }
            m
        };
        let picked: Vec<&View> = views.iter().collect();
        let first_k: Vec<&View> = scene.views.iter().take(6).collect();
        assert!(min_gap(&picked) > 1.2 * min_gap(&first_k), "{} vs {}", min_gap(&picked), min_gap(&first_k));
        // Every image is an RGBA render at the requested size, with some coverage.
        for v in views.iter().chain(&heldout) {
            let img = v.image.as_ref().unwrap();
            assert_eq!((img.width, img.height, img.channels), (20, 15, 4));
            assert_eq!((v.camera.width, v.camera.height), (20, 15));
            assert!(img.data.chunks(4).any(|px| px[3] > 0.9), "{} shows the scene", v.name);
        }
        let again = run(&p, scene.splat.clone(), Some(scene.views.clone())).unwrap();
        assert_eq!(again.0, views);
        assert_eq!(again.1, heldout);
        let other =
            run(&params(r#"{"fraction": 0.25, "seed": 6, "width": 20}"#), scene.splat, Some(scene.views)).unwrap().0;
        assert_ne!(
            other.iter().map(|v| &v.name).collect::<Vec<_>>(),
            views.iter().map(|v| &v.name).collect::<Vec<_>>()
        );
    }

    #[test]
    fn included_cameras_are_always_sampled_and_count_toward_the_fraction() {
        let scene = small_demo(20);
        let names = |vs: &[View]| vs.iter().map(|v| v.name.clone()).collect::<Vec<_>>();
        let base = params(r#"{"fraction": 0.25, "width": 16}"#);
        let (plain, _) = run(&base, scene.splat.clone(), Some(scene.views.clone())).unwrap();
        // A camera the plain sample leaves out, named by its view name, and one by index.
        let out = scene.views.iter().position(|v| !names(&plain).contains(&v.name)).unwrap();
        let key = scene.views[out].name.clone();
        let p = params(&format!(r#"{{"fraction": 0.25, "width": 16, "include": ["{key}", "0", "{key}"]}}"#));
        let (views, heldout) = run(&p, scene.splat.clone(), Some(scene.views.clone())).unwrap();
        assert_eq!((views.len(), heldout.len()), (5, 15));
        let got = names(&views);
        assert!(got.contains(&key) && got.contains(&scene.views[0].name), "{got:?}");
        assert_ne!(got, names(&plain));
        // More includes than the fraction: all of them, nothing more.
        let all: Vec<String> = (0..7).map(|i| i.to_string()).collect();
        let p = ViewSamplerParams { include: all, ..base.clone() };
        assert_eq!(run(&p, scene.splat.clone(), Some(scene.views.clone())).unwrap().0.len(), 7);
        // An unknown key names the param and some cameras.
        let p = ViewSamplerParams { include: vec!["front".into()], ..base };
        let err = format!("{:#}", run(&p, scene.splat, Some(scene.views)).unwrap_err());
        assert!(err.contains("include") && err.contains("'front' names no camera"), "{err}");
    }

    #[test]
    fn dataset_source_keeps_the_dataset_image() {
        let scene = small_demo(10);
        let mut views = scene.views.clone();
        for v in &mut views {
            v.image = Some(Image { width: 40, height: 30, channels: 3, data: vec![0.25; 40 * 30 * 3] });
        }
        let p = params(r#"{"source": "dataset"}"#);
        let (sampled, heldout) = run(&p, scene.splat.clone(), Some(views)).unwrap();
        assert_eq!((sampled.len(), heldout.len()), (3, 7));
        assert!(sampled.iter().all(|v| v.image.as_ref().unwrap().data.iter().all(|&x| x == 0.25)));
        assert!(heldout.iter().all(|v| v.image.as_ref().unwrap().channels == 4));
        let err = run(&p, scene.splat, None).unwrap_err().to_string();
        assert!(err.contains("dataset"), "{err}");
    }

    #[test]
    fn without_a_dataset_it_orbits_the_splat() {
        let scene = small_demo(1);
        let p = params(r#"{"count": 10, "width": 24, "up": [0, 0, 1]}"#);
        let (views, heldout) = run(&p, scene.splat, None).unwrap();
        assert_eq!((views.len(), heldout.len()), (3, 7));
        assert!(views.iter().all(|v| v.name.starts_with("orbit_")));
        for v in views.iter().chain(&heldout) {
            let img = v.image.as_ref().unwrap();
            assert_eq!((img.width, img.height), (24, 24));
            assert!(img.data.chunks(4).filter(|px| px[3] > 0.5).count() > 24 * 24 / 8);
        }
    }

    #[test]
    fn an_empty_splat_is_a_clear_error() {
        let err = run(&params("{}"), Gaussians::default(), None).unwrap_err().to_string();
        assert!(err.contains("zero Gaussians"), "{err}");
    }
}
