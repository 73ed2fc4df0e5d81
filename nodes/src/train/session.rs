//! One training run from a view set, shared by the `train` node and `iceg train`:
//! pick the start (given splat, point cloud or random cube), hold out views,
//! train, and measure the held-out views.

use anyhow::{Context, Result, ensure};
use rand::SeedableRng;

use crate::artifact::{Image, View};
use crate::node::Progress;
use crate::raster::Rasterizer;
use crate::splat::Gaussians;
use crate::train::adam::Group;
use crate::train::densify::DensifyConfig;
use crate::train::init;
use crate::train::loss::GsLoss;
use crate::train::trainer::{self, TrainConfig, TrainSummary, TrainView};

#[derive(Clone, Debug, PartialEq)]
pub struct SessionOptions {
    pub iters: u64,
    pub seed: u64,
    /// Train colour only: means, scales, rotations and opacity stay fixed.
    pub freeze_geometry: bool,
    pub lr_scale: f64,
    /// SSIM weight of L_GS.
    pub lambda: f32,
    pub background: [f32; 3],
    /// INRIA density control (clone, split, prune, opacity reset).
    pub densify: bool,
    pub max_gaussians: usize,
    /// Hold out views 0, 8, 16, ... and report their PSNR.
    pub holdout: bool,
    /// From scratch without a point cloud: this many random points...
    pub random_points: usize,
    /// ...in a cube of this half-size around the origin (3DGS: 1.3 for NeRF-synthetic).
    pub random_half_size: f64,
    /// SH degree of Gaussians made from scratch.
    pub sh_degree: u32,
    /// Train views with RGBA images over a random background each step (see
    /// [`TrainConfig::random_background`]); held-out views are measured over `background`.
    pub random_background: bool,
    /// Steps over which the position learning rate decays 100-fold (INRIA: 30,000,
    /// whatever the run's length; decaying over a 7k run measured 0.6 dB worse on lego).
    pub means_lr_decay_steps: u64,
    /// See [`TrainConfig::opacity_reg`].
    pub opacity_reg: f64,
    /// Opacity reset interval of density control (INRIA: 3000); 0 never resets.
    pub opacity_reset_interval: u64,
}

impl Default for SessionOptions {
    fn default() -> Self {
        SessionOptions {
            iters: 1000,
            seed: 0,
            freeze_geometry: false,
            lr_scale: 1.0,
            lambda: 0.2,
            background: [0.0; 3],
            densify: false,
            max_gaussians: 300_000,
            holdout: false,
            random_points: 20_000,
            random_half_size: 1.3,
            sh_degree: 3,
            random_background: false,
            means_lr_decay_steps: crate::train::adam::INRIA_MEANS_DECAY_STEPS,
            opacity_reg: 0.0,
            opacity_reset_interval: DensifyConfig::default().opacity_reset_interval,
        }
    }
}

impl SessionOptions {
    /// `iceg train`'s defaults: a full run from scratch. Differs from [`Default`] (the `train`
    /// node's, tuned for fine-tuning a given splat) where a from-scratch run needs it: INRIA's
    /// 7k steps, density control, held-out views, white (NeRF-synthetic's) background, and an
    /// opacity penalty against floaters (on lego, 0.01 gave 28.54 dB held out, 27.84 dB without).
    pub fn from_scratch() -> SessionOptions {
        SessionOptions {
            iters: 7000,
            background: [1.0; 3],
            densify: true,
            holdout: true,
            opacity_reg: 0.01,
            ..SessionOptions::default()
        }
    }
}

/// Where training starts.
pub enum Start<'a> {
    Splat(&'a Gaussians<f32>),
    /// Positions and RGB colours in 0..1 (e.g. COLMAP points3D).
    Points(&'a [[f32; 3]], &'a [[f32; 3]]),
    RandomCube,
}

#[derive(Clone, Debug)]
pub struct SessionResult {
    pub splat: Gaussians<f32>,
    pub summary: TrainSummary,
    pub train_views: usize,
    /// Mean PSNR over the held-out views (None without holdout).
    pub heldout_psnr: Option<f64>,
    pub heldout_views: usize,
}

impl SessionResult {
    pub fn metrics(&self) -> serde_json::Value {
        let s = &self.summary;
        serde_json::json!({
            "steps": s.steps,
            "loss": s.loss_ema,
            "train_psnr": s.train_psnr,
            "gaussians": s.gaussians,
            "cloned": s.cloned,
            "split": s.split,
            "pruned": s.pruned,
            "train_views": self.train_views,
            "heldout_views": self.heldout_views,
            "heldout_psnr": self.heldout_psnr,
        })
    }
}

/// The coverage of a view's RGBA image as a one-channel image (None for RGB).
pub fn alpha_of(view: &View) -> Option<Image> {
    let img = view.image.as_ref()?;
    (img.channels == 4).then(|| Image {
        width: img.width,
        height: img.height,
        channels: 1,
        data: img.data.chunks_exact(4).map(|p| p[3]).collect(),
    })
}

/// The target of a view as RGB: RGBA is composited over `bg`.
pub fn rgb_target(view: &View, bg: [f32; 3]) -> Result<Image> {
    let img = view.image.as_ref().with_context(|| format!("view '{}' has no image to train on", view.name))?;
    match img.channels {
        3 => Ok(img.clone()),
        4 => {
            let data =
                img.data.chunks_exact(4).flat_map(|p| [0, 1, 2].map(|c| p[c] * p[3] + bg[c] * (1.0 - p[3]))).collect();
            Ok(Image { width: img.width, height: img.height, channels: 3, data })
        }
        c => anyhow::bail!("view '{}': image has {c} channels, training needs RGB or RGBA", view.name),
    }
}

pub fn run<R: Rasterizer<f32>>(
    raster: &R,
    start: Start,
    views: &[View],
    opts: &SessionOptions,
    progress: &dyn Progress,
) -> Result<SessionResult> {
    ensure!(!views.is_empty(), "the view set is empty");
    ensure!(opts.lr_scale > 0.0 && opts.lr_scale.is_finite(), "lr_scale {} must be positive", opts.lr_scale);
    ensure!(!(opts.densify && opts.freeze_geometry), "densify and freeze_geometry exclude each other");
    let targets: Vec<Image> = views.iter().map(|v| rgb_target(v, opts.background)).collect::<Result<_>>()?;
    let alphas: Vec<Option<Image>> =
        views.iter().map(|v| if opts.random_background { alpha_of(v) } else { None }).collect();
    let (train_idx, test_idx) = if opts.holdout && views.len() > 1 {
        trainer::holdout_split(views.len())
    } else {
        ((0..views.len()).collect(), Vec::new())
    };
    let as_view = |i: &usize| TrainView {
        camera: &views[*i].camera,
        target: &targets[*i],
        mask: views[*i].mask.as_ref(),
        alpha: alphas[*i].as_ref(),
    };
    let train_views: Vec<TrainView> = train_idx.iter().map(as_view).collect();
    let test_views: Vec<TrainView> = test_idx.iter().map(as_view).collect();

    let extent = trainer::scene_extent(views.iter().map(|v| &v.camera));
    let mut rng = rand_pcg::Pcg64::seed_from_u64(opts.seed ^ 0x1ce6);
    // A given splat is already trained: all its SH bands render from the first step.
    let fine_tune = matches!(start, Start::Splat(_));
    let mut g = match start {
        Start::Splat(g) => g.clone(),
        Start::Points(p, c) => init::from_points(p, c, opts.sh_degree)?,
        Start::RandomCube => {
            init::random_in_cube(opts.random_points, [0.0; 3], opts.random_half_size, opts.sh_degree, &mut rng)?
        }
    };
    let mut cfg = TrainConfig::new(opts.iters, opts.seed, extent);
    cfg.adam.lr = cfg.adam.lr.scaled(opts.lr_scale);
    cfg.adam.lr.means_decay_steps = opts.means_lr_decay_steps.max(1);
    cfg.background = opts.background.map(|v| v as f64);
    cfg.random_background = opts.random_background;
    cfg.opacity_reg = opts.opacity_reg;
    if fine_tune {
        cfg.sh_degree_interval = 0;
    }
    if opts.freeze_geometry {
        cfg.adam.frozen = vec![Group::Means, Group::Scales, Group::Rotations, Group::Opacity];
    }
    if opts.densify {
        cfg.densify = Some(DensifyConfig {
            max_gaussians: opts.max_gaussians,
            opacity_reset_interval: opts.opacity_reset_interval,
            ..Default::default()
        });
    }
    let loss = GsLoss { lambda: opts.lambda };
    let summary = match raster.device() {
        Some(gpu) => crate::train::device::train_on_device(gpu, &mut g, &train_views, loss.lambda, &cfg, progress)?,
        None => trainer::train(raster, &mut g, &train_views, &loss, &cfg, progress)?,
    };
    let heldout_psnr = if test_views.is_empty() {
        None
    } else {
        let p = trainer::evaluate(raster, &g, &test_views, cfg.background)?;
        Some(p.iter().sum::<f64>() / p.len() as f64)
    };
    Ok(SessionResult {
        splat: g,
        summary,
        train_views: train_views.len(),
        heldout_psnr,
        heldout_views: test_views.len(),
    })
}
