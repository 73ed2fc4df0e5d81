//! `iceg train DATASET --out scene.ply [--backend cpu|gpu|auto]`: train a splat from posed images,
//! with INRIA's densification; views 0, 8, 16, ... are held out and measured at the end.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::camera::downscale::DOWNSCALE_FACTORS;
use iceg_nodes::imaging::color::{Color, parse_hex};
use iceg_nodes::kinds::train::TrainParams;
use iceg_nodes::node::Progress;
use iceg_nodes::raster::backend::Backend;
use iceg_nodes::splat;
use iceg_nodes::train::session::{self, SessionOptions, Start};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::param_flag::ParamFlag;

/// `iceg train`'s defaults are [`SessionOptions::from_scratch`]; flags shared with the
/// `train` node take their ranges from its params schema ([`ParamFlag`]).
#[derive(Args)]
pub struct TrainArgs {
    /// Dataset: a transforms.json (or its folder) or a COLMAP folder.
    pub dataset: PathBuf,
    /// Where to write the trained splat (.ply, .splat or .spz).
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps (one view each); INRIA's 7k for a run from scratch (the `train` node's
    /// default, 1000, is for fine-tuning).
    #[arg(long, default_value_t = scratch().iters, value_parser = ParamFlag::<u64>::of::<TrainParams>("iters"))]
    pub iters: u64,
    /// Downscale the images by 1, 2, 4 or 8.
    #[arg(long, default_value_t = 1, value_parser = downscale_flag)]
    pub downscale: u32,
    /// Seed for the view order, the random start and split sampling.
    #[arg(long, default_value_t = scratch().seed)]
    pub seed: u64,
    /// Background for transparent images and behind the Gaussians ("#rrggbb"); white, as
    /// NeRF-synthetic scenes are shot (the `train` node's default is black, render_views').
    #[arg(long, default_value = "#ffffff", value_parser = colour_flag)]
    pub background: Color,
    /// Random start points when the dataset has no point cloud (a cube of side 2.6 at the origin).
    #[arg(long, default_value_t = scratch().random_points,
          value_parser = ParamFlag::<usize>::of::<TrainParams>("random_points"))]
    pub points: usize,
    /// Upper bound on the Gaussian count while densifying.
    #[arg(long, default_value_t = scratch().max_gaussians,
          value_parser = ParamFlag::<usize>::of::<TrainParams>("max_gaussians"))]
    pub max_gaussians: usize,
    /// SH degree of the trained splat (0..=3).
    #[arg(long, default_value_t = scratch().sh_degree, value_parser = ParamFlag::<u32>::of::<TrainParams>("sh_degree"))]
    pub sh_degree: u32,
    /// Composite transparent training images onto a random colour each step (and render
    /// over it), so the scene cannot paint the background into itself.
    #[arg(long)]
    pub random_background: bool,
    /// Steps over which the position learning rate decays 100-fold (INRIA's schedule).
    #[arg(long, default_value_t = scratch().means_lr_decay_steps,
          value_parser = ParamFlag::<u64>::of::<TrainParams>("means_lr_decay_steps"))]
    pub means_lr_decay_steps: u64,
    /// Weight of a penalty on the mean opacity, which fades out what the views hardly
    /// support (floaters): on lego, 0.01 gave 28.54 dB held out against 27.84 dB without.
    /// The `train` node's default is 0: fine-tuning wants every Gaussian it is given.
    #[arg(long, default_value_t = scratch().opacity_reg,
          value_parser = ParamFlag::<f64>::of::<TrainParams>("opacity_reg"))]
    pub opacity_reg: f64,
    /// Cap every opacity at 0.01 this often while densifying (INRIA's floater purge); 0: never.
    #[arg(long, default_value_t = scratch().opacity_reset_interval)]
    pub opacity_reset_every: u64,
    /// SSIM weight of the loss, (1 - w) L1 + w (1 - SSIM) (the `train` node's `lambda`).
    #[arg(long, default_value_t = scratch().lambda, value_parser = ParamFlag::<f32>::of::<TrainParams>("lambda"))]
    pub ssim_weight: f32,
    /// Train on every view (no held-out PSNR).
    #[arg(long)]
    pub no_holdout: bool,
    /// Rasteriser: cpu, gpu, or auto (a GPU when one exists that is not a software one).
    #[arg(long, default_value = "auto", value_parser = super::backend_flag)]
    pub backend: Backend,
    /// Print the final metrics as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

fn scratch() -> SessionOptions {
    SessionOptions::from_scratch()
}

fn colour_flag(s: &str) -> Result<Color, String> {
    parse_hex(s).map_err(|e| e.to_string())
}

fn downscale_flag(s: &str) -> Result<u32, String> {
    let v: u32 = s.parse().map_err(|e| format!("{e}"))?;
    if DOWNSCALE_FACTORS.contains(&v) { Ok(v) } else { Err(format!("must be one of {DOWNSCALE_FACTORS:?}")) }
}

pub fn run(args: TrainArgs) -> i32 {
    match train(&args) {
        Ok(()) => 0,
        Err(e) => {
            super::report(&e);
            1
        }
    }
}

/// A bar on a terminal, a line every tenth of the run otherwise.
struct TrainProgress {
    bar: Option<ProgressBar>,
    total: std::sync::atomic::AtomicU64,
}

impl TrainProgress {
    fn new() -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
            b.set_style(
                ProgressStyle::with_template("{spinner} train [{bar:30}] {pos}/{len} {msg} {elapsed} ({per_sec})")
                    .unwrap()
                    .progress_chars("=> "),
            );
            b.enable_steady_tick(Duration::from_millis(200));
            b
        });
        TrainProgress { bar, total: 0.into() }
    }
    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

impl Progress for TrainProgress {
    fn set_steps(&self, total: u64) {
        self.total.store(total, std::sync::atomic::Ordering::Relaxed);
        if let Some(b) = &self.bar {
            b.set_length(total);
        }
    }
    fn step(&self, done: u64, message: &str) {
        match &self.bar {
            Some(b) => {
                b.set_position(done);
                b.set_message(message.to_string());
            }
            None => {
                let total = self.total.load(std::sync::atomic::Ordering::Relaxed);
                let every = (total / 10).max(1);
                if done.is_multiple_of(every) || done == total {
                    eprintln!("step {done}/{total}  {message}");
                }
            }
        }
    }
    fn log(&self, message: &str) {
        match &self.bar {
            Some(b) => b.println(message),
            None => eprintln!("{message}"),
        }
    }
}

fn train(args: &TrainArgs) -> Result<()> {
    let background = args.background.0;
    let format = splat::io::format_for_path(&args.out)?;
    let opts = DatasetOptions {
        downscale: args.downscale,
        background,
        load_images: true,
        skip_missing: false,
        keep_alpha: args.random_background,
    };
    let ds = open_dataset(&args.dataset, &opts)
        .with_context(|| format!("cannot load dataset {}", args.dataset.display()))?;
    super::refuse_overwrite("--out", [args.out.as_path()], &ds.files)?;
    if args.random_background && !ds.views.iter().any(|v| v.image.as_ref().is_some_and(|i| i.channels == 4)) {
        eprintln!("warning: --random-background has no effect: the dataset's images have no transparency");
    }
    for w in &ds.warnings {
        eprintln!("warning: {w}");
    }
    let start = match &ds.points {
        Some(p) if !p.xyz.is_empty() => {
            eprintln!("starting from {} dataset points", p.xyz.len());
            Start::Points(&p.xyz, &p.rgb)
        }
        _ => {
            eprintln!("no point cloud in the dataset: starting from {} random points", args.points);
            Start::RandomCube
        }
    };
    let session_opts = SessionOptions {
        iters: args.iters,
        seed: args.seed,
        background,
        max_gaussians: args.max_gaussians,
        holdout: !args.no_holdout,
        random_points: args.points,
        sh_degree: args.sh_degree,
        random_background: args.random_background,
        means_lr_decay_steps: args.means_lr_decay_steps,
        lambda: args.ssim_weight,
        opacity_reg: args.opacity_reg,
        opacity_reset_interval: args.opacity_reset_every,
        ..SessionOptions::from_scratch()
    };
    let progress = TrainProgress::new();
    let t0 = Instant::now();
    let result = session::run(&args.backend.rasterizer()?, start, &ds.views, &session_opts, &progress);
    progress.finish();
    let result = result?;
    let seconds = t0.elapsed().as_secs_f64();
    splat::write(&args.out, &result.splat, format)?;

    let mut metrics = result.metrics();
    metrics["seconds"] = serde_json::json!(seconds);
    metrics["iters_per_second"] = serde_json::json!(args.iters as f64 / seconds);
    metrics["out"] = serde_json::json!(args.out.display().to_string());
    let s = &result.summary;
    eprintln!(
        "trained {} steps in {seconds:.1}s ({:.1} it/s): {} Gaussians, train PSNR {:.2} dB",
        s.steps,
        args.iters as f64 / seconds,
        s.gaussians,
        s.train_psnr
    );
    if let Some(p) = result.heldout_psnr {
        eprintln!("held-out PSNR {p:.2} dB over {} views", result.heldout_views);
    }
    eprintln!("wrote {}", args.out.display());
    if args.json {
        println!("{metrics}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: TrainArgs,
    }

    #[test]
    fn flag_defaults_are_the_from_scratch_session_options() {
        let a = Wrap::parse_from(["iceg", "data", "--out", "x.ply"]).args;
        let s = SessionOptions::from_scratch();
        assert_eq!((a.iters, a.seed, a.background.0, a.points), (s.iters, s.seed, s.background, s.random_points));
        assert_eq!(
            (a.max_gaussians, a.sh_degree, a.means_lr_decay_steps),
            (s.max_gaussians, s.sh_degree, s.means_lr_decay_steps)
        );
        assert_eq!(
            (a.opacity_reg, a.opacity_reset_every, a.ssim_weight),
            (s.opacity_reg, s.opacity_reset_interval, s.lambda)
        );
        assert_eq!(a.no_holdout, !s.holdout);
    }
}
