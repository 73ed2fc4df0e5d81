//! `iceg train DATASET --out scene.ply`: train a splat from posed images on the CPU,
//! with INRIA's densification; views 0, 8, 16, ... are held out and measured at the end.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use clap::Args;
use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::imaging::color::parse_hex;
use iceg_nodes::node::Progress;
use iceg_nodes::raster::cpu::CpuRasterizer;
use iceg_nodes::splat;
use iceg_nodes::train::session::{self, SessionOptions, Start};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset: a transforms.json (or its folder) or a COLMAP folder.
    pub dataset: PathBuf,
    /// Where to write the trained splat (.ply, .splat or .spz).
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps (one view each).
    #[arg(long, default_value_t = 7000)]
    pub iters: u64,
    /// Downscale the images by 1, 2, 4 or 8.
    #[arg(long, default_value_t = 1)]
    pub downscale: u32,
    /// Seed for the view order, the random start and split sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Background for transparent images and behind the Gaussians ("#rrggbb").
    #[arg(long, default_value = "#ffffff")]
    pub background: String,
    /// Random start points when the dataset has no point cloud (a cube of side 2.6 at the origin).
    #[arg(long, default_value_t = 20_000)]
    pub points: usize,
    /// Upper bound on the Gaussian count while densifying.
    #[arg(long, default_value_t = 300_000)]
    pub max_gaussians: usize,
    /// SH degree of the trained splat (0..=3).
    #[arg(long, default_value_t = 3)]
    pub sh_degree: u32,
    /// Composite transparent training images onto a random colour each step (and render
    /// over it), so the scene cannot paint the background into itself.
    #[arg(long)]
    pub random_background: bool,
    /// Steps over which the position learning rate decays 100-fold (INRIA's schedule).
    #[arg(long, default_value_t = iceg_nodes::train::adam::INRIA_MEANS_DECAY_STEPS)]
    pub means_lr_decay_steps: u64,
    /// Weight of a penalty on the mean opacity, which fades out what the views hardly
    /// support (floaters): on lego, 0.01 gave 28.54 dB held out against 27.84 dB without.
    #[arg(long, default_value_t = 0.01)]
    pub opacity_reg: f64,
    /// Cap every opacity at 0.01 this often while densifying (INRIA's floater purge); 0: never.
    #[arg(long, default_value_t = 3000)]
    pub opacity_reset_every: u64,
    /// SSIM weight of the loss, (1 - w) L1 + w (1 - SSIM).
    #[arg(long, default_value_t = 0.2)]
    pub ssim_weight: f32,
    /// Train on every view (no held-out PSNR).
    #[arg(long)]
    pub no_holdout: bool,
    /// Print the final metrics as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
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
    let background = parse_hex(&args.background).map_err(|e| anyhow::anyhow!("--background: {e}"))?.0;
    ensure!(args.iters > 0, "--iters must be at least 1");
    ensure!(args.sh_degree <= 3, "--sh-degree {} > 3", args.sh_degree);
    ensure!(args.points > 0, "--points must be at least 1");
    let format = splat::io::format_for_path(&args.out)?;

    ensure!((0.0..=1.0).contains(&args.ssim_weight), "--ssim-weight {} is outside 0..1", args.ssim_weight);
    ensure!(args.opacity_reg >= 0.0 && args.opacity_reg.is_finite(), "--opacity-reg {} must be >= 0", args.opacity_reg);
    ensure!(args.means_lr_decay_steps > 0, "--means-lr-decay-steps must be at least 1");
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
        densify: true,
        max_gaussians: args.max_gaussians,
        holdout: !args.no_holdout,
        random_points: args.points,
        sh_degree: args.sh_degree,
        random_background: args.random_background,
        means_lr_decay_steps: args.means_lr_decay_steps,
        lambda: args.ssim_weight,
        opacity_reg: args.opacity_reg,
        opacity_reset_interval: args.opacity_reset_every,
        ..SessionOptions::default()
    };
    let progress = TrainProgress::new();
    let t0 = Instant::now();
    let result = session::run(&CpuRasterizer, start, &ds.views, &session_opts, &progress);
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
