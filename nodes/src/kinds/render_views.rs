use anyhow::{Context, Result, ensure};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, NamedImage, View};
use crate::camera::Camera;
use crate::imaging::color::Color;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::raster::backend::{AnyRasterizer, Backend};
use crate::raster::{Rasterizer, RenderSettings};
use crate::splat::Gaussians;

/// Params of `render_views`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RenderViewsParams {
    /// Colour composited behind the Gaussians.
    #[serde(default = "black")]
    pub background: Color,
    /// Highest SH degree to evaluate (0 to 3); default: all the splat has.
    #[schemars(range(min = 0, max = 3))]
    #[serde(default)]
    pub sh_degree: Option<u32>,
    /// Rasteriser: `cpu`, `gpu`, or `auto` (a GPU when one exists that is not a software one).
    #[serde(default)]
    pub backend: Backend,
}

fn black() -> Color {
    Color([0.0; 3])
}

pub struct RenderViews;

/// Refuses cameras the rasteriser cannot use, naming the view.
pub fn check_camera(name: &str, c: &Camera) -> Result<()> {
    ensure!(c.width > 0 && c.height > 0, "view '{name}': image size {}x{} is empty", c.width, c.height);
    ensure!(
        (c.width as u64) * (c.height as u64) <= 1 << 28,
        "view '{name}': image size {}x{} is too large to render",
        c.width,
        c.height
    );
    ensure!(
        c.fx.is_finite() && c.fy.is_finite() && c.fx > 0.0 && c.fy > 0.0,
        "view '{name}': focal lengths ({}, {}) must be positive",
        c.fx,
        c.fy
    );
    let finite = [c.cx, c.cy].iter().chain(c.rotation.as_flattened()).chain(&c.translation).all(|v| v.is_finite());
    ensure!(finite, "view '{name}': camera has a non-finite value");
    Ok(())
}

/// Renders one view to a 3-channel image.
pub fn render_view(raster: &AnyRasterizer, g: &Gaussians, view: &View, settings: &RenderSettings) -> Result<Image> {
    check_camera(&view.name, &view.camera)?;
    let (r, _) = raster.forward(g, &view.camera, settings, None);
    Ok(Image { width: r.width, height: r.height, channels: 3, data: r.color })
}

/// Renders one view to a straight-alpha RGBA image: A = the rasteriser's alpha (coverage),
/// RGB = the colour un-premultiplied (so compositing over any background reproduces the render
/// over it), clamped to 0..1; where nothing covers the pixel, RGB = `background`.
pub fn render_view_rgba(
    raster: &AnyRasterizer,
    g: &Gaussians,
    view: &View,
    settings: &RenderSettings,
) -> Result<Image> {
    check_camera(&view.name, &view.camera)?;
    let black = RenderSettings { background: [0.0; 3], ..settings.clone() };
    let (r, _) = raster.forward(g, &view.camera, &black, None);
    let bg = settings.background.map(|v| v as f32);
    let mut data = Vec::with_capacity(r.alpha.len() * 4);
    for (c, &a) in r.color.chunks_exact(3).zip(&r.alpha) {
        if a > 1e-4 {
            data.extend(c.iter().map(|v| (v / a).clamp(0.0, 1.0)));
        } else {
            data.extend(bg);
        }
        data.push(a.clamp(0.0, 1.0));
    }
    Ok(Image { width: r.width, height: r.height, channels: 4, data })
}

impl Node for RenderViews {
    type Params = RenderViewsParams;
    const NAME: &'static str = "render_views";
    const DOC: &'static str = "Render a splat from every camera of a view set (3DGS conventions), on the CPU \
reference rasteriser or the GPU one (`backend`). One image per view, named after the view; colours are \
not clamped.";

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("splat", ArtifactType::Splat, "scene to render"),
            Port::required("views", ArtifactType::ViewSet, "cameras to render from (their images are ignored)"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("images", ArtifactType::ImageSet, "one RGB image per view")]
    }
    fn environment(p: &RenderViewsParams) -> Option<String> {
        Some(p.backend.environment())
    }
    fn run(p: &RenderViewsParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let splat = inputs.get::<Gaussians>("splat")?;
        splat.check_shapes().context("input 'splat' is malformed")?;
        let views = inputs.get::<Vec<View>>("views")?;
        let settings = RenderSettings { background: p.background.0.map(f64::from), active_sh_degree: p.sh_degree };
        let raster = p.backend.rasterizer()?;
        ctx.progress.set_steps(views.len() as u64);
        let mut images = Vec::with_capacity(views.len());
        for (k, view) in views.iter().enumerate() {
            images.push(NamedImage { name: view.name.clone(), image: render_view(&raster, splat, view, &settings)? });
            ctx.progress.step(k as u64 + 1, &view.name);
        }
        Ok(Outputs::new().with("images", images))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Render a splat over a white background.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "orbit": (kind: "orbit_views", inputs: { "splat": "scene.splat" }, params: (count: 3, width: 32, height: 32)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "orbit.views" },
               params: (background: "#ffffff", sh_degree: 0)),
    "save": (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/white")),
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
    use crate::raster::scene::{SceneSpec, camera, random_gaussians};
    use std::sync::Arc;

    fn run(p: RenderViewsParams, splat: Gaussians, views: Vec<View>) -> Result<Vec<NamedImage>> {
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(splat)));
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        let out = RenderViews::run(&p, &inputs, &ctx)?;
        match out.map.into_values().next().unwrap() {
            Artifact::ImageSet(s) => Ok(s),
            _ => unreachable!(),
        }
    }

    fn view(name: &str, camera: Camera) -> View {
        View { name: name.into(), camera, image: None, mask: None }
    }

    #[test]
    fn renders_one_named_image_per_view_with_the_background() {
        let cam = camera(24, 16, 24.0);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 20, 1.0, 2), 3).map(|v| v as f32);
        let mut moved = cam.clone();
        moved.translation = [0.0, 0.0, -100.0]; // everything far behind: background only
        moved.rotation[2][2] = -1.0;
        moved.rotation[0][0] = -1.0;
        let p = RenderViewsParams { background: Color([0.0, 1.0, 0.0]), sh_degree: Some(1), backend: Backend::Cpu };
        let out = run(p, g.clone(), vec![view("front", cam.clone()), view("away", moved)]).unwrap();
        assert_eq!(out.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["front", "away"]);
        assert_eq!((out[0].image.width, out[0].image.height, out[0].image.channels), (24, 16, 3));
        let settings = RenderSettings { background: [0.0, 1.0, 0.0], active_sh_degree: Some(1) };
        assert_eq!(out[0].image.data, crate::raster::CpuRasterizer.forward(&g, &cam, &settings, None).0.color);
        assert!(out[1].image.data.chunks(3).all(|p| p == [0.0, 1.0, 0.0]));
    }

    #[test]
    fn bad_splat_and_camera_are_errors_naming_the_problem() {
        let cam = camera(8, 8, 8.0);
        let mut g = random_gaussians(&cam, &SceneSpec::covering(&cam, 3, 1.0, 0), 1).map(|v| v as f32);
        let p = || RenderViewsParams { background: black(), sh_degree: None, backend: Backend::Cpu };
        let mut bad_cam = cam.clone();
        bad_cam.fx = 0.0;
        let err = run(p(), g.clone(), vec![view("v7", bad_cam)]).unwrap_err().to_string();
        assert!(err.contains("v7") && err.contains("focal"), "{err}");
        g.sh.pop();
        let err = format!("{:#}", run(p(), g, vec![view("v", cam)]).unwrap_err());
        assert!(err.contains("splat") && err.contains("SH"), "{err}");
    }

    #[test]
    fn the_gpu_backend_renders_what_the_cpu_does_and_keys_apart() {
        let cam = camera(40, 24, 30.0);
        let g = random_gaussians(&cam, &SceneSpec::covering(&cam, 60, 2.0, 2), 5).map(|v| v as f32);
        let p = |backend| RenderViewsParams { background: Color([0.1, 0.2, 0.3]), sh_degree: None, backend };
        let cpu = run(p(Backend::Cpu), g.clone(), vec![view("v", cam.clone())]).unwrap();
        let gpu = run(p(Backend::Gpu), g, vec![view("v", cam)]).expect("a GPU adapter (CI: Mesa's software Vulkan)");
        let diff = cpu[0].image.data.iter().zip(&gpu[0].image.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(diff < 1e-4, "GPU render differs from the CPU one by {diff}");
        let env = |b| RenderViews::environment(&p(b)).unwrap();
        assert_eq!(env(Backend::Cpu), "raster=cpu");
        assert!(env(Backend::Gpu).starts_with("raster=gpu:"), "{}", env(Backend::Gpu));
        // auto is the GPU only where one exists that is not a software adapter.
        let hardware = crate::raster::gpu::context::hardware_available();
        assert_eq!(env(Backend::Auto) == env(Backend::Cpu), !hardware);
    }
}
