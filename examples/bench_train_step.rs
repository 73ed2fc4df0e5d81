//! One training step on NeRF-synthetic lego, stage by stage (not a test): forward (projection,
//! binning, compositing), L_GS, backward (per tile, reduction, projection with Adam applied per
//! work item, as the trainer runs it) and density statistics, on a trained splat so the
//! Gaussian count and sizes are those of real training.
//!
//! cargo run --release -j 2 --example bench_train_step -- SPLAT.ply [STEPS=100] [DOWNSCALE=4]
//! SPLAT: for example the output of `iceg train ../shared/data/lego --out lego.ply --downscale 4`.
//! Data: $ICEG_SHARED_DATA/lego (default ../shared/data/lego).

use std::path::PathBuf;
use std::time::Instant;

use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderSettings};
use iceg_nodes::splat::GaussiansMut;
use iceg_nodes::train::adam::{Adam, AdamConfig};
use iceg_nodes::train::densify::DensifyStats;
use iceg_nodes::train::loss::{GsLoss, ImageLoss};

fn main() -> anyhow::Result<()> {
    // As the CLI runs.
    iceg::huge_pages::reexec_with_huge_pages();
    let args: Vec<String> = std::env::args().collect();
    let splat = PathBuf::from(args.get(1).expect("usage: bench_train_step SPLAT.ply [STEPS] [DOWNSCALE]"));
    let steps: usize = args.get(2).map_or(Ok(100), |s| s.parse())?;
    let downscale: u32 = args.get(3).map_or(Ok(4), |s| s.parse())?;
    let data = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    let ds =
        open_dataset(&data.join("lego"), &DatasetOptions { downscale, background: [1.0; 3], ..Default::default() })?;
    let (mut g, _) = iceg_nodes::splat::io::read(&splat)?;
    let mut adam = Adam::new(AdamConfig::inria(4.0), &g);
    let mut stats = DensifyStats::new(g.len());
    let loss = GsLoss::default();
    let settings = RenderSettings { background: [1.0; 3], active_sh_degree: None };
    // Stage sums in seconds: project, sort, composite, loss, tiles, reduce, backward projection
    // with Adam, stats.
    let mut t = [0.0f64; 8];
    let start = Instant::now();
    for step in 0..steps {
        let view = &ds.views[step % ds.views.len()];
        let target = view.image.as_ref().expect("lego views have images");
        let (img, saved) = CpuRasterizer.forward(&g, &view.camera, &settings, None);
        let t0 = Instant::now();
        let (_, grad) = loss.eval(&img.color, target, None)?;
        let t1 = Instant::now();
        let out = OutputGrads { color: &grad, alpha: None, features: None };
        // As the trainer does it: Adam runs on each work item's gradients inside the backward.
        let k = adam.begin_step(g.sh_degree);
        let apply = |_: usize, grads: GaussiansMut<f32>, p: GaussiansMut<f32>, [m, v]: [GaussiansMut<f32>; 2]| {
            k.apply(grads.as_ref(), p, m, v)
        };
        let state = [&mut adam.m, &mut adam.v];
        let (grads, bt) =
            CpuRasterizer.backward_apply_timed(&mut g, state, &view.camera, &settings, None, &saved, &out, &apply);
        adam.end_step();
        let t2 = Instant::now();
        stats.add(&grads, view.camera.width, view.camera.height);
        let t3 = Instant::now();
        let f = saved.times;
        for (acc, v) in t.iter_mut().zip([
            f.project,
            f.sort,
            f.composite,
            (t1 - t0).as_secs_f64(),
            bt.tiles,
            bt.reduce,
            bt.project,
            (t3 - t2).as_secs_f64(),
        ]) {
            *acc += v;
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let names =
        ["project", "bin/sort", "composite", "L_GS", "bwd tiles", "reduction", "bwd projection + Adam", "stats"];
    let (w, h) = (ds.views[0].camera.width, ds.views[0].camera.height);
    println!(
        "{} Gaussians, {w}x{h}, {steps} steps, {} threads: {:.1} ms per step ({:.1} it/s)",
        g.len(),
        rayon::current_num_threads(),
        wall * 1e3 / steps as f64,
        steps as f64 / wall
    );
    println!("| stage | ms per step | share |");
    println!("|---|---|---|");
    for (name, v) in names.iter().zip(t) {
        println!("| {name} | {:.2} | {:.0}% |", v * 1e3 / steps as f64, 100.0 * v / wall);
    }
    let rest = wall - t.iter().sum::<f64>();
    println!("| other (allocation, gathers) | {:.2} | {:.0}% |", rest * 1e3 / steps as f64, 100.0 * rest / wall);
    Ok(())
}
