//! Training benchmark on NeRF-synthetic lego (not a test): times the loss and the
//! optimiser on their own, then trains from a random cube with densification and
//! reports iterations per second and held-out PSNR.
//!
//! cargo run --release -j 1 --example train_lego -- [ITERS=7000] [DOWNSCALE=4] [MAX_GAUSSIANS=300000]
//! Data: $ICEG_SHARED_DATA/lego (default ../shared/data/lego).

use std::path::PathBuf;
use std::time::Instant;

use iceg_nodes::artifact::Image;
use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::node::Progress;
use iceg_nodes::raster::cpu::CpuRasterizer;
use iceg_nodes::train::adam::{Adam, AdamConfig};
use iceg_nodes::train::init::random_in_cube;
use iceg_nodes::train::loss::{GsLoss, ImageLoss};
use iceg_nodes::train::session::{self, SessionOptions, Start};
use rand::{Rng, SeedableRng};

struct Every(u64, Instant);
impl Progress for Every {
    fn set_steps(&self, _: u64) {}
    fn step(&self, done: u64, message: &str) {
        if done.is_multiple_of(self.0) {
            let s = self.1.elapsed().as_secs_f64();
            eprintln!("step {done:>6}  {message}  {:.1} s  {:.2} it/s", s, done as f64 / s);
        }
    }
    fn log(&self, m: &str) {
        eprintln!("{m}");
    }
}

fn time<R>(reps: u32, mut f: impl FnMut() -> R) -> f64 {
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(f());
    }
    t.elapsed().as_secs_f64() * 1e3 / reps as f64
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let iters: u64 = args.get(1).map_or(Ok(7000), |s| s.parse())?;
    let downscale: u32 = args.get(2).map_or(Ok(4), |s| s.parse())?;
    let max_gaussians: usize = args.get(3).map_or(Ok(300_000), |s| s.parse())?;
    let data = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    let lego = data.join("lego");
    let white = [1.0f32; 3];
    let ds = open_dataset(&lego, &DatasetOptions { downscale, background: white, ..Default::default() })?;
    let (w, h) = (ds.views[0].camera.width, ds.views[0].camera.height);
    eprintln!("{} views of {w}x{h} from {}", ds.views.len(), lego.display());

    // Loss and optimiser on their own.
    let target = ds.views[0].image.clone().expect("lego views have images");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    let rendered: Vec<f32> = (0..target.data.len()).map(|_| rng.random()).collect();
    let gs = GsLoss::default();
    let loss_ms = time(50, || gs.eval(&rendered, &target, None).unwrap());
    let mask = Image { width: w, height: h, channels: 1, data: vec![1.0; (w * h) as usize] };
    let masked_ms = time(50, || gs.eval(&rendered, &target, Some(&mask)).unwrap());
    let mut g = random_in_cube(100_000, [0.0; 3], 1.3, 3, &mut rng)?;
    let grads = g.clone();
    let mut adam = Adam::new(AdamConfig::inria(4.0), &g);
    let adam_ms = time(50, || adam.step(&mut g, &grads));
    println!("L_GS eval {w}x{h}: {loss_ms:.2} ms (masked {masked_ms:.2} ms)");
    println!("Adam step, 100k Gaussians SH3: {adam_ms:.2} ms");

    let opts = SessionOptions {
        iters,
        seed: 0,
        background: white,
        densify: true,
        holdout: true,
        max_gaussians,
        random_points: 20_000,
        sh_degree: 3,
        // As `iceg train` defaults: the penalty that clears floaters (docs/benchmarks.md).
        opacity_reg: 0.01,
        ..Default::default()
    };
    let t = Instant::now();
    let r = session::run(&CpuRasterizer, Start::RandomCube, &ds.views, &opts, &Every(500, t))?;
    let s = t.elapsed().as_secs_f64();
    println!(
        "train {iters} it at {w}x{h}: {s:.0} s, {:.2} it/s, {} Gaussians (cloned {}, split {}, pruned {}), \
         train PSNR {:.2} dB, held-out PSNR {:.2} dB over {} views",
        iters as f64 / s,
        r.summary.gaussians,
        r.summary.cloned,
        r.summary.split,
        r.summary.pruned,
        r.summary.train_psnr,
        r.heldout_psnr.unwrap_or(f64::NAN),
        r.heldout_views
    );
    Ok(())
}
