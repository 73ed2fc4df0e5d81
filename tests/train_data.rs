//! Training on the real datasets in ../shared/data (run by .ci/run with --ignored),
//! and `iceg train` error handling (runs everywhere).

use std::path::PathBuf;
use std::process::Command;

use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::node::NoProgress;
use iceg_nodes::raster::cpu::CpuRasterizer;
use iceg_nodes::splat::Gaussians;
use iceg_nodes::train::session::{self, SessionOptions, Start};

fn shared_data() -> PathBuf {
    let dir = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    assert!(dir.is_dir(), "shared data folder {} is missing (set ICEG_SHARED_DATA)", dir.display());
    dir
}

fn iceg() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iceg"))
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn lego_from_a_random_cube_improves_held_out_psnr() {
    let white = [1.0f32; 3];
    let ds = open_dataset(
        &shared_data().join("lego"),
        &DatasetOptions { downscale: 8, background: white, ..Default::default() },
    )
    .unwrap();
    assert_eq!(ds.views.len(), 25);
    let opts = |iters| SessionOptions {
        iters,
        background: white,
        densify: true,
        holdout: true,
        random_points: 3000,
        sh_degree: 1,
        ..Default::default()
    };
    let start = session::run(&CpuRasterizer, Start::RandomCube, &ds.views, &opts(1), &NoProgress).unwrap();
    let r = session::run(&CpuRasterizer, Start::RandomCube, &ds.views, &opts(300), &NoProgress).unwrap();
    assert_eq!((r.train_views, r.heldout_views), (21, 4));
    let (p0, p1) = (start.heldout_psnr.unwrap(), r.heldout_psnr.unwrap());
    assert!(p1 > p0 + 3.0 && p1 > 17.0, "held-out PSNR {p0:.2} -> {p1:.2} dB");
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn cli_trains_the_tiny_dataset_and_writes_a_readable_splat() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tiny.ply");
    let o = iceg()
        .args(["train", shared_data().join("tiny_dataset").to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--iters", "30", "--points", "400", "--sh-degree", "1", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "stderr: {}", String::from_utf8_lossy(&o.stderr));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(metrics["steps"], 30);
    assert_eq!(metrics["gaussians"], 400);
    let (g, _): (Gaussians, _) = iceg_nodes::splat::read(&out).unwrap();
    assert_eq!((g.len(), g.sh_degree), (400, 1));
}

#[test]
fn cli_reports_bad_input_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_dataset");
    let o = iceg().args(["train", missing.to_str().unwrap(), "--out", "x.ply"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no_such_dataset"), "{err}");

    let o = iceg().args(["train", missing.to_str().unwrap(), "--out", "x.txt"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("x.txt"));

    let o = iceg().args(["train", ".", "--out", "x.ply", "--background", "red"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--background"));
    assert!(!std::path::Path::new("x.ply").exists());
}
