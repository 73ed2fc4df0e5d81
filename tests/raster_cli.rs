//! `iceg render` end to end on a generated transforms.json and splat.

use std::path::Path;
use std::process::Command;

use iceg_nodes::raster::scene::{SceneSpec, camera, random_gaussians};
use iceg_nodes::splat::{self, SplatFormat};

fn iceg() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iceg"))
}

/// `iceg render SPLAT --cameras CAMERAS --out OUT`; callers add flags.
fn render(splat: &Path, cameras: &Path, out: &Path) -> Command {
    let mut c = iceg();
    c.arg("render").arg(splat).arg("--cameras").arg(cameras).arg("--out").arg(out);
    c
}

/// Two cameras 4 units from the origin looking at it (OpenGL camera-to-world), 40x30.
fn write_dataset(dir: &Path) {
    let frames = [("./frames/a_front", 4.0), ("./frames/b_back", -4.0)]
        .iter()
        .map(|(name, z)| {
            // Looking down -z (OpenGL) from +z; the back camera is rotated 180 degrees about y.
            let s: f64 = if *z > 0.0 { 1.0 } else { -1.0 };
            serde_json::json!({
                "file_path": name,
                "transform_matrix": [[s, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, s, z], [0.0, 0.0, 0.0, 1.0]],
            })
        })
        .collect::<Vec<_>>();
    let doc = serde_json::json!({ "camera_angle_x": 0.8, "w": 40, "h": 30, "frames": frames });
    std::fs::write(dir.join("transforms.json"), doc.to_string()).unwrap();
    // The loader wants the image files to exist (their pixels are not used).
    std::fs::create_dir_all(dir.join("frames")).unwrap();
    for name in ["a_front", "b_back"] {
        image::RgbImage::new(40, 30).save(dir.join(format!("frames/{name}.png"))).unwrap();
    }
}

fn write_splat(path: &Path) {
    // Gaussians around the origin: generated in front of an identity camera, then moved back.
    let cam = camera(40, 30, 40.0);
    let mut g = random_gaussians(&cam, &SceneSpec::covering(&cam, 200, 10.0, 1), 9).map(|v| v as f32);
    for m in &mut g.means {
        m[2] -= 4.0;
    }
    splat::write(path, &g, SplatFormat::Ply).unwrap();
}

#[test]
fn renders_png_and_npy_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let out = dir.path().join("out");
    let status = render(&dir.path().join("scene.ply"), &dir.path().join("transforms.json"), &out)
        .args(["--npy", "--background", "0,0.5,1"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    for stem in ["a_front", "b_back"] {
        let png = image::open(out.join(format!("{stem}.png"))).unwrap().into_rgb8();
        assert_eq!(png.dimensions(), (40, 30));
        let npy = std::fs::read(out.join(format!("{stem}.npy"))).unwrap();
        assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
        let header_len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        let header = std::str::from_utf8(&npy[10..10 + header_len]).unwrap();
        assert!(header.contains("'descr': '<f4'") && header.contains("'shape': (30, 40, 3)"), "{header}");
        assert_eq!((10 + header_len) % 64, 0);
        let data: Vec<f32> =
            npy[10 + header_len..].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(data.len(), 30 * 40 * 3);
        // Some pixels show Gaussians, the corner pixel is far from most: the PNG matches the floats.
        assert!(data.chunks(3).any(|p| p != [0.0, 0.5, 1.0]), "{stem}: nothing rendered");
        for (i, px) in png.pixels().enumerate() {
            for c in 0..3 {
                let want = (data[i * 3 + c].clamp(0.0, 1.0) * 255.0).round() as i32;
                assert!((px.0[c] as i32 - want).abs() <= 1, "{stem}: pixel {i} channel {c}");
            }
        }
    }
}

#[test]
fn bad_arguments_and_files_fail_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let run = |splat: &Path, bg: &str| {
        render(splat, &dir.path().join("transforms.json"), &dir.path().join("out"))
            .args(["--background", bg])
            .output()
            .unwrap()
    };
    let bad = run(&dir.path().join("scene.ply"), "1,2");
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("R,G,B"));
    std::fs::write(dir.path().join("junk.ply"), b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    let bad = run(&dir.path().join("junk.ply"), "0,0,0");
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("junk.ply"));
    assert!(!dir.path().join("out").exists(), "nothing is written when the splat is unreadable");
}

#[test]
fn never_renders_over_the_dataset_images() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let before = std::fs::read(dir.path().join("frames/a_front.png")).unwrap();
    // The frames are named after their images, so --out frames/ would replace them.
    for out in [dir.path().join("frames"), dir.path().join("x/../frames")] {
        let run = render(&dir.path().join("scene.ply"), dir.path(), &out).output().unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success());
        assert!(err.contains("would overwrite the input file") && err.contains("a_front.png"), "{err}");
    }
    assert_eq!(std::fs::read(dir.path().join("frames/a_front.png")).unwrap(), before);
    assert!(!dir.path().join("frames/b_back.npy").exists());
}

#[test]
fn backend_flag_picks_the_rasteriser() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let render = |backend: &str, out: &str| {
        render(&dir.path().join("scene.ply"), &dir.path().join("transforms.json"), &dir.path().join(out))
            .args(["--npy", "--backend", backend])
            .output()
            .unwrap()
    };
    for (backend, out) in [("cpu", "cpu"), ("gpu", "gpu")] {
        let o = render(backend, out);
        assert!(o.status.success(), "--backend {backend}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let floats = |out: &str| -> Vec<f32> {
        let npy = std::fs::read(dir.path().join(out).join("a_front.npy")).unwrap();
        let header_len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        npy[10 + header_len..].chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
    };
    let (cpu, gpu) = (floats("cpu"), floats("gpu"));
    let diff = cpu.iter().zip(&gpu).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(diff < 1e-4, "GPU render differs from the CPU one by {diff}");
    let bad = render("tpu", "bad");
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("cpu, gpu or auto"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}

#[cfg(target_os = "linux")]
#[test]
fn without_an_adapter_gpu_is_a_clear_error_and_auto_falls_back() {
    // DX12 does not exist on Linux: the instance finds no adapter.
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let render = |backend: &str, out: &str| {
        render(&dir.path().join("scene.ply"), &dir.path().join("transforms.json"), &dir.path().join(out))
            .env("WGPU_BACKEND", "dx12")
            .args(["--backend", backend])
            .output()
            .unwrap()
    };
    let gpu = render("gpu", "gpu");
    assert_eq!(gpu.status.code(), Some(1));
    let err = String::from_utf8_lossy(&gpu.stderr);
    assert!(err.contains("no GPU adapter") && err.contains("mesa-vulkan-drivers"), "{err}");
    assert!(!dir.path().join("gpu").exists(), "nothing written without an adapter");
    let auto = render("auto", "auto");
    assert!(auto.status.success(), "{}", String::from_utf8_lossy(&auto.stderr));
    assert!(dir.path().join("auto").join("a_front.png").exists());
}

#[cfg(target_os = "linux")]
#[test]
fn a_headless_run_prints_no_wayland_noise() {
    // Without XDG_RUNTIME_DIR, listing Mesa's Vulkan adapters made libwayland print
    // "error: XDG_RUNTIME_DIR is invalid..." on every successful run.
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let o = render(&dir.path().join("scene.ply"), &dir.path().join("transforms.json"), &dir.path().join("out"))
        .env_remove("XDG_RUNTIME_DIR")
        .args(["--backend", "auto"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("XDG_RUNTIME_DIR") && !err.contains("error"), "{err}");
}

/// The CLI re-executes itself once with glibc's huge-page tunable (`iceg::huge_pages`): the
/// arguments, outputs, messages and exit codes are those of a run that does not.
#[test]
fn the_huge_page_reexec_changes_no_output_and_no_exit_code() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    write_splat(&dir.path().join("scene.ply"));
    let run = |tunables: Option<&str>, out: &str, bg: &str| {
        let mut c = render(&dir.path().join("scene.ply"), &dir.path().join("transforms.json"), &dir.path().join(out));
        c.args(["--npy", "--background", bg]);
        match tunables {
            Some(t) => c.env("GLIBC_TUNABLES", t),
            None => c.env_remove("GLIBC_TUNABLES"),
        };
        c.output().unwrap()
    };
    let (again, once) = (run(None, "again", "0,0.5,1"), run(Some("glibc.malloc.hugetlb=0"), "once", "0,0.5,1"));
    assert!(again.status.success() && once.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    for file in ["a_front.png", "a_front.npy", "b_back.png", "b_back.npy"] {
        let read = |d: &str| std::fs::read(dir.path().join(d).join(file)).unwrap();
        assert_eq!(read("again"), read("once"), "{file}");
    }
    let (again, once) = (run(None, "bad", "1,2"), run(Some("glibc.malloc.hugetlb=0"), "bad", "1,2"));
    assert_eq!(again.status.code(), Some(2));
    assert_eq!((again.status.code(), &again.stderr), (once.status.code(), &once.stderr));
}
