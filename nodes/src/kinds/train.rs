use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, View};
use crate::imaging::color::Color;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::raster::Rasterizer;
use crate::raster::backend::Backend;
use crate::splat::Gaussians;
use crate::train::session::{self, SessionOptions, Start};

/// Params of `train`.
/// Defaults come from [`SessionOptions::default`] (shared with `iceg train`); ranges are the
/// schema attributes, checked by the engine.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainParams {
    /// Optimisation steps (one view each).
    #[schemars(range(min = 1, max = 1000000))]
    pub iters: u64,
    /// Seeds the view order, the random start and split sampling.
    pub seed: u64,
    /// Train colour only: positions, scales, rotations and opacity stay fixed.
    pub freeze_geometry: bool,
    /// Multiplies every learning rate (INRIA defaults).
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub lr_scale: f64,
    /// SSIM weight in L_GS = (1 - lambda) L1 + lambda (1 - SSIM).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub lambda: f32,
    /// Background behind the Gaussians; RGBA targets are composited over it.
    pub background: Color,
    /// INRIA density control: clone, split, prune, opacity reset (not with freeze_geometry).
    pub densify: bool,
    /// Upper bound on the Gaussian count while densifying.
    #[schemars(range(min = 1))]
    pub max_gaussians: usize,
    /// Hold out views 0, 8, 16, ... and report their PSNR in `metrics`.
    pub holdout: bool,
    /// Without a `splat` input: number of random start points in the cube.
    #[schemars(range(min = 1))]
    pub random_points: usize,
    /// Without a `splat` input: half the side of the start cube around the origin.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub random_half_size: f64,
    /// Without a `splat` input: SH degree of the new Gaussians (0..=3).
    #[schemars(range(min = 0, max = 3))]
    pub sh_degree: u32,
    /// Each step, put RGBA views (load_views with keep_alpha) over a random background.
    pub random_background: bool,
    /// Steps over which the position learning rate decays 100-fold (INRIA: 30,000).
    #[schemars(range(min = 1))]
    pub means_lr_decay_steps: u64,
    /// Weight of a penalty on the mean opacity that fades unsupported Gaussians (floaters)
    /// when training from scratch; 0 for fine-tuning, where every Gaussian is wanted.
    #[schemars(range(min = 0.0))]
    pub opacity_reg: f64,
    /// Rasteriser: `cpu`, `gpu`, or `auto` (a GPU when one exists that is not a software one).
    pub backend: Backend,
}

impl Default for TrainParams {
    fn default() -> Self {
        let s = SessionOptions::default();
        TrainParams {
            iters: s.iters,
            seed: s.seed,
            freeze_geometry: s.freeze_geometry,
            lr_scale: s.lr_scale,
            lambda: s.lambda,
            background: Color(s.background),
            densify: s.densify,
            max_gaussians: s.max_gaussians,
            holdout: s.holdout,
            random_points: s.random_points,
            random_half_size: s.random_half_size,
            sh_degree: s.sh_degree,
            random_background: s.random_background,
            means_lr_decay_steps: s.means_lr_decay_steps,
            opacity_reg: s.opacity_reg,
            backend: Backend::default(),
        }
    }
}

impl TrainParams {
    pub fn options(&self) -> SessionOptions {
        SessionOptions {
            iters: self.iters,
            seed: self.seed,
            freeze_geometry: self.freeze_geometry,
            lr_scale: self.lr_scale,
            lambda: self.lambda,
            background: self.background.0,
            densify: self.densify,
            max_gaussians: self.max_gaussians,
            holdout: self.holdout,
            random_points: self.random_points,
            random_half_size: self.random_half_size,
            sh_degree: self.sh_degree,
            random_background: self.random_background,
            means_lr_decay_steps: self.means_lr_decay_steps,
            opacity_reg: self.opacity_reg,
            opacity_reset_interval: SessionOptions::default().opacity_reset_interval,
        }
    }
}

pub struct Train;

/// The node's work with any rasteriser (tests use a small stand-in).
pub fn run_with<R: Rasterizer<f32>>(raster: &R, p: &TrainParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
    let views = inputs.get::<Vec<View>>("views")?;
    let start = match inputs.opt::<Gaussians>("splat")? {
        Some(g) => Start::Splat(g),
        None => Start::RandomCube,
    };
    let result = session::run(raster, start, views, &p.options(), ctx.progress)?;
    if let Some(psnr) = result.heldout_psnr {
        ctx.progress.log(&format!("held-out PSNR {psnr:.2} dB over {} views", result.heldout_views));
    }
    let metrics = result.metrics();
    Ok(Outputs::new().with("splat", result.splat).with("metrics", metrics))
}

impl Node for Train {
    type Params = TrainParams;
    const NAME: &'static str = "train";
    const DOC: &'static str = "Optimise a splat so its renders match the views' images (masks weight pixels), \
with L_GS = (1 - lambda) L1 + lambda (1 - SSIM) and Adam at INRIA's learning rates. With a `splat` input \
it fine-tunes (freeze_geometry keeps the shape and trains colour only); without one it trains from a \
random cube of points, usually with densify.";

    fn inputs() -> Vec<Port> {
        vec![
            Port::optional("splat", ArtifactType::Splat, "splat to fine-tune; absent: train from scratch"),
            Port::required("views", ArtifactType::ViewSet, "cameras with target images and optional weight masks"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![
            Port::output("splat", ArtifactType::Splat, "trained splat"),
            Port::output("metrics", ArtifactType::Json, "steps, final loss, PSNR, Gaussian count, held-out PSNR"),
        ]
    }
    fn environment(p: &TrainParams) -> Option<String> {
        Some(p.backend.environment())
    }
    fn check(p: &TrainParams) -> Result<(), (String, String)> {
        if p.densify && p.freeze_geometry {
            return Err(("densify".into(), "densify needs geometry to train; drop freeze_geometry".into()));
        }
        Ok(())
    }
    fn run(p: &TrainParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        run_with(&p.backend.rasterizer()?, p, inputs, ctx)
    }
    fn examples() -> Vec<Example> {
        vec![
            Example {
                description: "Train a small splat from scratch on a two-view dataset.",
                graph: r##"(
  nodes: {
    "views": (kind: "load_views", params: (path: "data/views", downscale: 4)),
    "train": (kind: "train", inputs: { "views": "views.views" },
              params: (iters: 20, random_points: 300, sh_degree: 0, densify: true)),
    "save": (kind: "save_splat", inputs: { "splat": "train.splat" }, params: (path: "out/trained.ply")),
  },
)"##,
            },
            Example {
                description: "Fine-tune the colours of an existing splat, keeping its shape.",
                graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "views": (kind: "load_views", params: (path: "data/views", downscale: 4)),
    "tune": (kind: "train", inputs: { "splat": "scene.splat", "views": "views.views" },
             params: (iters: 10, freeze_geometry: true)),
    "save": (kind: "save_splat", inputs: { "splat": "tune.splat" }, params: (path: "out/tuned.ply")),
  },
)"##,
            },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::artifact::Image;
    use crate::camera::Camera;
    use crate::node::NoProgress;
    use crate::raster::RenderSettings;
    use crate::train::trainer::tests::{BlobRaster, camera_looking_at_origin};
    use std::sync::Arc;

    fn params(ron: serde_json::Value) -> TrainParams {
        serde_json::from_value(ron).unwrap()
    }

    #[test]
    fn defaults_and_checks() {
        let p = params(serde_json::json!({}));
        assert_eq!(p.iters, 1000);
        assert_eq!(p.lambda, 0.2);
        assert!(!p.densify && !p.freeze_geometry);
        assert!(Train::check(&p).is_ok());
        let bad = params(serde_json::json!({"densify": true, "freeze_geometry": true}));
        assert_eq!(Train::check(&bad).unwrap_err().0, "densify");
        // One source of defaults: the node's are the session's.
        assert_eq!(p.options(), SessionOptions::default());
        assert!(serde_json::from_value::<TrainParams>(serde_json::json!({"iter": 5})).is_err());
    }

    #[test]
    fn fine_tunes_colour_on_masked_rgba_views() {
        let truth = Gaussians {
            sh_degree: 0,
            means: vec![[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]],
            log_scales: vec![[-3.0; 3]; 2],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            opacity_logits: vec![-1.5, -2.0],
            sh: vec![0.8, -0.5, 0.1, -0.6, 0.4, 0.9],
        };
        let cams: Vec<Camera> = (0..4).map(|i| camera_looking_at_origin(i as f64 * 0.4, 16)).collect();
        let views: Vec<View> = cams
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let (r, _) = BlobRaster.forward(&truth, c, &RenderSettings::default(), None);
                // RGBA target, opaque: compositing must keep it.
                let data = r.color.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 1.0]).collect();
                let mut mask = Image::new(16, 16, 1);
                mask.data.fill(1.0);
                mask.data[0] = 0.0;
                View {
                    name: format!("v{i}"),
                    camera: c.clone(),
                    image: Some(Image { width: 16, height: 16, channels: 4, data }),
                    mask: Some(mask),
                }
            })
            .collect();
        let mut start = truth.clone();
        start.sh = vec![0.0; 6];
        let mut inputs = Inputs::default();
        inputs.insert("splat", Arc::new(Artifact::Splat(start.clone())));
        inputs.insert("views", Arc::new(Artifact::ViewSet(views)));
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let p = params(serde_json::json!({"iters": 200, "freeze_geometry": true, "lr_scale": 8.0}));
        let out = run_with(&BlobRaster, &p, &inputs, &ctx).unwrap();
        let Artifact::Splat(g) = &out.map["splat"] else { panic!("splat output") };
        let Artifact::Json(m) = &out.map["metrics"] else { panic!("metrics output") };
        assert_eq!(g.means, start.means);
        for (a, b) in g.sh.iter().zip(&truth.sh) {
            assert!((a - b).abs() < 0.05, "{:?} vs {:?}", g.sh, truth.sh);
        }
        assert_eq!(m["steps"], 200);
        assert!(m["train_psnr"].as_f64().unwrap() > 35.0, "{m}");
        assert!(m["heldout_psnr"].is_null());

        // A view without an image is an error naming it.
        let mut inputs2 = Inputs::default();
        let v = View { name: "bare".into(), camera: cams[0].clone(), image: None, mask: None };
        inputs2.insert("views", Arc::new(Artifact::ViewSet(vec![v])));
        let err = run_with(&BlobRaster, &p, &inputs2, &ctx).unwrap_err();
        assert!(err.to_string().contains("'bare'"), "{err}");
    }
}
