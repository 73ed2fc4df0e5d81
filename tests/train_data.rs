//! Training on the real datasets in ../shared/data (run by .ci/run with --ignored),
//! and `iceg train` error handling (runs everywhere).

use std::process::Command;

use iceg_nodes::camera::dataset::{DatasetOptions, open_dataset};
use iceg_nodes::node::NoProgress;
use iceg_nodes::raster::cpu::CpuRasterizer;
use iceg_nodes::splat::Gaussians;
use iceg_nodes::train::session::{self, SessionOptions, Start};
mod support;
use support::data_dir as shared_data;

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

    // A bad flag is a usage error (exit 2).
    let o = iceg().args(["train", ".", "--out", "x.ply", "--background", "red"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--background"));
    assert!(!std::path::Path::new("x.ply").exists());
}

/// Two 16x16 views of a half-transparent disc with a 50-point start cloud.
fn write_rgba_dataset(dir: &std::path::Path) {
    let frames: Vec<serde_json::Value> = [("a", 3.0), ("b", -3.0)]
        .iter()
        .map(|(name, z)| {
            let s: f64 = if *z > 0.0 { 1.0 } else { -1.0 };
            serde_json::json!({
                "file_path": format!("./{name}"),
                "transform_matrix": [[s, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, s, z], [0.0, 0.0, 0.0, 1.0]],
            })
        })
        .collect();
    let doc = serde_json::json!({ "camera_angle_x": 0.9, "ply_file_path": "points.ply", "frames": frames });
    std::fs::write(dir.join("transforms.json"), doc.to_string()).unwrap();
    for name in ["a", "b"] {
        let img = image::RgbaImage::from_fn(16, 16, |x, y| {
            let inside = (x as i32 - 8).pow(2) + (y as i32 - 8).pow(2) < 30;
            image::Rgba(if inside { [200, 40, 40, 255] } else { [0, 0, 0, 0] })
        });
        img.save(dir.join(format!("{name}.png"))).unwrap();
    }
    let mut ply = String::from(
        "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
    );
    for i in 0..50 {
        let t = i as f32 * 0.7;
        ply.push_str(&format!("{} {} {} 128 128 128\n", 0.4 * t.sin(), 0.4 * t.cos(), 0.02 * i as f32 - 0.5));
    }
    std::fs::write(dir.join("points.ply"), ply).unwrap();
}

#[test]
fn cli_trains_over_random_backgrounds_and_never_overwrites_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    write_rgba_dataset(dir.path());
    let ds = dir.path().to_str().unwrap();
    let points = dir.path().join("points.ply");
    let before = std::fs::read(&points).unwrap();
    let o = iceg().args(["train", ds, "--out", points.to_str().unwrap(), "--iters", "3"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("would overwrite the input file") && err.contains("points.ply"), "{err}");
    assert_eq!(std::fs::read(&points).unwrap(), before);

    let out = dir.path().join("out.ply");
    let o = iceg()
        .args(["train", ds, "--out", out.to_str().unwrap(), "--iters", "20", "--no-holdout", "--json"])
        .args(["--random-background", "--sh-degree", "0"])
        .output()
        .unwrap();
    assert!(o.status.success(), "stderr: {}", String::from_utf8_lossy(&o.stderr));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("no effect"));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((metrics["steps"].as_u64(), metrics["train_views"].as_u64()), (Some(20), Some(2)));
    assert!(metrics["train_psnr"].as_f64().unwrap() > 5.0, "{metrics}");
    // Opaque images: random backgrounds cannot apply, and the user is told.
    for name in ["a", "b"] {
        image::RgbImage::new(16, 16).save(dir.path().join(format!("{name}.png"))).unwrap();
    }
    let o = iceg()
        .args(["train", ds, "--out", out.to_str().unwrap(), "--iters", "2", "--random-background"])
        .output()
        .unwrap();
    assert!(o.status.success(), "stderr: {}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--random-background has no effect"));
    let o = iceg().args(["train", ds, "--out", out.to_str().unwrap(), "--ssim-weight", "1.5"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--ssim-weight"));
}
