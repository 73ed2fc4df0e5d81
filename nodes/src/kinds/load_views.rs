use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::camera::dataset::{DatasetOptions, open_dataset};
use crate::camera::downscale::DOWNSCALE_FACTORS;
use crate::imaging::color::Color;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;

/// Params of `load_views`.
#[derive(Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LoadViewsParams {
    /// "" for none (an empty view set: view_sampler then orbits the splat). A transforms.json file, a folder containing one, or a COLMAP dataset folder (`sparse/0/`, `sparse/` or the model folder itself, images in `images/`). Give the folder (not the json) so the cache also notices changed images.
    pub path: InputPath,
    /// A json file inside the `path` folder to read instead of transforms.json (for example "transforms_present.json").
    #[serde(default)]
    pub transforms: Option<String>,
    /// Integer downscale factor, 1, 2, 4 or 8: images are area-averaged, intrinsics divided.
    #[serde(default = "one")]
    pub downscale: u32,
    /// Colour behind transparent pixels of RGBA images.
    #[serde(default = "white")]
    pub background: Color,
    /// Read the images (false: cameras only).
    #[serde(default = "yes")]
    pub load_images: bool,
    /// Leave out views whose image file is missing (logged) instead of failing.
    #[serde(default)]
    pub skip_missing: bool,
    /// Keep transparent images as RGBA (for `train` with `random_background`).
    #[serde(default)]
    pub keep_alpha: bool,
}

fn one() -> u32 {
    1
}
fn white() -> Color {
    Color([1.0, 1.0, 1.0])
}
fn yes() -> bool {
    true
}

pub struct LoadViews;

impl LoadViewsParams {
    fn options(&self) -> DatasetOptions {
        DatasetOptions {
            downscale: self.downscale,
            background: self.background.0,
            load_images: self.load_images,
            skip_missing: self.skip_missing,
            keep_alpha: self.keep_alpha,
        }
    }
}

impl Node for LoadViews {
    type Params = LoadViewsParams;
    const NAME: &'static str = "load_views";
    const DOC: &'static str = "Load a dataset (NeRF-synthetic / nerfstudio transforms.json, or a COLMAP sparse model \
in .bin or .txt) as views: OpenCV-axes cameras and RGB images composited on `background`. Lens distortion is \
ignored (logged). Views keep the file's frame order (COLMAP: sorted by image name) and are named by file stem.";

    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("views", ArtifactType::ViewSet, "cameras with their images")]
    }
    fn check(p: &LoadViewsParams) -> Result<(), (String, String)> {
        if let Some(t) = &p.transforms {
            let rel = std::path::Path::new(t);
            if t.is_empty() || rel.is_absolute() || rel.components().any(|c| c == std::path::Component::ParentDir) {
                return Err(("transforms".into(), format!("transforms \"{t}\" must be a file name inside `path`")));
            }
        }
        if !DOWNSCALE_FACTORS.contains(&p.downscale) {
            return Err(("downscale".into(), format!("downscale {} is not one of {DOWNSCALE_FACTORS:?}", p.downscale)));
        }
        Ok(())
    }
    fn run(p: &LoadViewsParams, _: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        if p.path.0.as_os_str().is_empty() {
            ctx.progress.log("no dataset (path \"\"): an empty view set");
            return Ok(Outputs::new().with("views", Vec::<crate::artifact::View>::new()));
        }
        let target = match &p.transforms {
            Some(t) => p.path.0.join(t),
            None => p.path.0.clone(),
        };
        let ds = open_dataset(&target, &p.options())?;
        for w in &ds.warnings {
            ctx.progress.log(&format!("warning: {w}"));
        }
        ctx.progress.log(&format!("{} views from {}", ds.views.len(), target.display()));
        Ok(Outputs::new().with("views", ds.views))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Read a transforms.json dataset and render a splat from its cameras.",
            graph: r##"(
  nodes: {
    "views": (kind: "load_views", params: (path: "data/views", downscale: 2)),
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "views.views" }),
    "save": (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/renders")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::artifact::Image;
    use crate::node::NoProgress;

    #[test]
    fn loads_a_two_frame_transforms_json_downscaled() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = Image::new(8, 4, 4);
        img.data.chunks_exact_mut(4).for_each(|p| p.copy_from_slice(&[1.0, 0.0, 0.0, 0.0]));
        for name in ["a", "b"] {
            crate::imaging::io::write_image(&img, &dir.path().join(format!("{name}.png")), false).unwrap();
        }
        let eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";
        let json = format!(
            r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "a", "transform_matrix": {eye}}},
               {{"file_path": "./b.png", "transform_matrix": {eye}}}]}}"#
        );
        std::fs::write(dir.path().join("two.json"), json).unwrap();
        let p = LoadViewsParams {
            path: InputPath(dir.path().to_path_buf()),
            transforms: Some("two.json".into()),
            downscale: 2,
            background: Color([0.0, 0.0, 1.0]),
            load_images: true,
            skip_missing: false,
            keep_alpha: false,
        };
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = LoadViews::run(&p, &Inputs::default(), &ctx).unwrap();
        let Some(Artifact::ViewSet(views)) = out.map.get("views") else { panic!("no views output") };
        assert_eq!(views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["a", "b"]);
        let v = &views[0];
        assert_eq!((v.camera.width, v.camera.height), (4, 2));
        let fx = 0.5 * 8.0 / 0.5f64.tan() / 2.0;
        assert!((v.camera.fx - fx).abs() < 1e-9);
        // Fully transparent pixels become the background.
        assert_eq!(v.image.as_ref().unwrap().pixel(1, 1), &[0.0, 0.0, 1.0]);
        assert!(LoadViews::check(&LoadViewsParams { transforms: Some("../x.json".into()), ..p.clone() }).is_err());
        assert!(LoadViews::check(&LoadViewsParams { downscale: 3, transforms: None, ..p }).is_err());
    }
}
