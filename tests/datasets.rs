//! Dataset loaders on small datasets written by the tests themselves: transforms.json
//! variants, COLMAP models in .bin and .txt, downscaling, malformed inputs, orbit and
//! sampling nodes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use iceg_nodes::Artifact;
use iceg_nodes::artifact::{Image, View};
use iceg_nodes::camera::dataset::DatasetFormat;
use iceg_nodes::camera::{Camera, DatasetOptions, load_dataset, load_points, open_dataset};
use iceg_nodes::kinds::sample_views::{SampleMode, SampleViews, SampleViewsParams};
use iceg_nodes::node::{Inputs, NoProgress, Node, RunContext};

fn write_png(path: &Path, img: &Image) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    iceg_nodes::imaging::io::write_image(img, path, false).unwrap();
}

/// An image whose pixel (x, y) is (x / 255, y / 255, 0.5) — exact in 8 bits.
fn gradient(w: u32, h: u32) -> Image {
    let mut img = Image::new(w, h, 3);
    for y in 0..h {
        for x in 0..w {
            let i = ((y * w + x) * 3) as usize;
            img.data[i..i + 3].copy_from_slice(&[x as f32 / 255.0, y as f32 / 255.0, 128.0 / 255.0]);
        }
    }
    img
}

fn opts() -> DatasetOptions {
    DatasetOptions::default()
}

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

const GL_AT_Z4: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

fn write_json(dir: &Path, name: &str, json: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, json).unwrap();
    p
}

// ---------------------------------------------------------------- transforms.json

#[test]
fn camera_angle_x_gives_focal_and_centred_principal_point() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("train/r_0.png"), &gradient(20, 10));
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"camera_angle_x": 0.6911112070083618, "frames": [{{"file_path": "./train/r_0", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let ds = open_dataset(dir.path(), &opts()).unwrap();
    assert_eq!(ds.format, DatasetFormat::TransformsJson);
    let cam = &ds.views[0].camera;
    let f = 0.5 * 20.0 / (0.5f64 * 0.6911112070083618).tan();
    assert!((cam.fx - f).abs() < 1e-9 && (cam.fy - f).abs() < 1e-9);
    assert_eq!((cam.cx, cam.cy, cam.width, cam.height), (10.0, 5.0, 20, 10));
    assert_eq!(ds.views[0].name, "r_0");
    assert!(ds.warnings.is_empty());
    // The json file itself works as the path too.
    assert_eq!(load_dataset(&dir.path().join("transforms.json"), &opts()).unwrap(), ds.views);
}

#[test]
fn fl_x_at_top_level_and_per_frame_override() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("a.png"), &gradient(16, 12));
    write_png(&dir.path().join("b.png"), &gradient(16, 12));
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"fl_x": 30.0, "fl_y": 31.0, "cx": 7.5, "cy": 6.25, "w": 16, "h": 12, "k1": 0.01,
                "frames": [{{"file_path": "a.png", "transform_matrix": {GL_AT_Z4}}},
                           {{"file_path": "b.png", "fl_x": 40.0, "cx": 8.0, "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let ds = open_dataset(dir.path(), &opts()).unwrap();
    let (a, b) = (&ds.views[0].camera, &ds.views[1].camera);
    assert_eq!((a.fx, a.fy, a.cx, a.cy), (30.0, 31.0, 7.5, 6.25));
    assert_eq!((b.fx, b.fy, b.cx, b.cy), (40.0, 31.0, 8.0, 6.25));
    assert_eq!(ds.warnings.len(), 1, "{:?}", ds.warnings);
    assert!(ds.warnings[0].contains("distortion"));

    // Declared size must match the image.
    write_json(
        dir.path(),
        "wrong_size.json",
        &format!(
            r#"{{"fl_x": 30, "w": 17, "h": 12, "frames": [{{"file_path": "a.png", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let e = err_text(open_dataset(&dir.path().join("wrong_size.json"), &opts()));
    assert!(e.contains("a.png") && e.contains("16x12") && e.contains("17x12"), "{e}");
}

#[test]
fn extensionless_file_path_finds_jpg_and_jpeg() {
    let dir = tempfile::tempdir().unwrap();
    let img = gradient(8, 8);
    iceg_nodes::imaging::io::write_image(&img, &dir.path().join("x.jpg"), false).unwrap();
    iceg_nodes::imaging::io::write_image(&img, &dir.path().join("y.jpeg"), false).unwrap();
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "x", "transform_matrix": {GL_AT_Z4}}},
                {{"file_path": "y", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let views = load_dataset(dir.path(), &opts()).unwrap();
    assert_eq!(views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["x", "y"]);
    assert!(views.iter().all(|v| v.image.as_ref().is_some_and(|i| i.channels == 3 && i.width == 8)));
}

#[test]
fn rgba_is_composited_on_the_background_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let mut img = Image::new(2, 1, 4);
    // Alpha 51/255 = 0.2 over the background, and one opaque pixel.
    img.data = vec![1.0, 0.0, 0.0, 51.0 / 255.0, 0.0, 1.0, 0.0, 1.0];
    write_png(&dir.path().join("f.png"), &img);
    write_json(
        dir.path(),
        "transforms.json",
        &format!(r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#),
    );
    let o = DatasetOptions { background: [0.0, 0.0, 1.0], ..opts() };
    let views = load_dataset(dir.path(), &o).unwrap();
    let out = views[0].image.as_ref().unwrap();
    assert_eq!(out.channels, 3);
    let expect = [0.2, 0.0, 0.8, 0.0, 1.0, 0.0];
    for (a, b) in out.data.iter().zip(expect) {
        assert!((a - b).abs() < 1e-6, "{:?}", out.data);
    }
}

#[test]
fn keep_alpha_keeps_rgba_that_composites_like_the_default_path_and_lists_the_files() {
    let dir = tempfile::tempdir().unwrap();
    // 4x2 with one opaque, one half and six clear pixels whose colour must not leak when downscaled.
    let mut img = Image::new(4, 2, 4);
    for (i, p) in img.data.chunks_exact_mut(4).enumerate() {
        p.copy_from_slice(&[0.0, 1.0, 1.0, 0.0]);
        if i == 0 {
            p.copy_from_slice(&[1.0, 0.0, 0.0, 1.0]);
        }
        if i == 5 {
            p.copy_from_slice(&[0.2, 0.4, 0.6, 0.6]);
        }
    }
    write_png(&dir.path().join("f.png"), &img);
    write_json(
        dir.path(),
        "transforms.json",
        &format!(r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#),
    );
    let bg = [0.1, 0.5, 0.9];
    for downscale in [1, 2] {
        let plain = DatasetOptions { background: bg, downscale, ..opts() };
        let rgb = load_dataset(dir.path(), &plain).unwrap();
        let rgba = open_dataset(dir.path(), &DatasetOptions { keep_alpha: true, ..plain }).unwrap();
        let kept = rgba.views[0].image.clone().unwrap();
        assert_eq!(kept.channels, 4);
        let composited = iceg_nodes::camera::downscale::to_rgb(kept, bg);
        let want = rgb[0].image.as_ref().unwrap();
        for (a, b) in composited.data.iter().zip(&want.data) {
            assert!((a - b).abs() < 2e-6, "downscale {downscale}: {:?} vs {:?}", composited.data, want.data);
        }
        let mut files = rgba.files.clone();
        files.sort();
        assert_eq!(files, vec![dir.path().join("f.png"), dir.path().join("transforms.json")]);
    }
}

#[test]
fn opengl_pose_becomes_opencv() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("f.png"), &gradient(40, 30));
    write_json(
        dir.path(),
        "transforms.json",
        &format!(r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#),
    );
    let cam = &load_dataset(dir.path(), &opts()).unwrap()[0].camera;
    let c = cam.center();
    assert!((c[0]).abs() < 1e-12 && (c[1]).abs() < 1e-12 && (c[2] - 4.0).abs() < 1e-12);
    let [u, v] = cam.project([0.0, 0.0, 0.0]).expect("origin is in front");
    assert!((u - 20.0).abs() < 1e-9 && (v - 15.0).abs() < 1e-9);
    let [_, v_up] = cam.project([0.0, 1.0, 0.0]).unwrap();
    assert!(v_up < 15.0, "world +y (up) must be in the upper half, v = {v_up}");
    let [u_right, _] = cam.project([1.0, 0.0, 0.0]).unwrap();
    assert!(u_right > 20.0);
    assert!(cam.project([0.0, 0.0, 5.0]).is_none(), "behind the camera");
}

#[test]
fn missing_image_names_the_entry_or_is_skipped() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("here.png"), &gradient(4, 4));
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "here", "transform_matrix": {GL_AT_Z4}}},
                {{"file_path": "images/gone.jpg", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let e = err_text(open_dataset(dir.path(), &opts()));
    assert!(e.contains("transforms.json") && e.contains("images/gone.jpg") && e.contains("frame 1"), "{e}");
    let ds = open_dataset(dir.path(), &DatasetOptions { skip_missing: true, ..opts() }).unwrap();
    assert_eq!(ds.views.len(), 1);
    assert!(ds.warnings.iter().any(|w| w.contains("gone.jpg")));
    // Cameras only: without w, h the image is needed for its size; with them it is not.
    let cams = DatasetOptions { load_images: false, ..opts() };
    assert!(err_text(open_dataset(dir.path(), &cams)).contains("gone.jpg"));
    let json = std::fs::read_to_string(dir.path().join("transforms.json")).unwrap();
    write_json(dir.path(), "transforms.json", &json.replacen("{", r#"{"w": 4, "h": 4, "#, 1));
    assert_eq!(open_dataset(dir.path(), &cams).unwrap().views.len(), 2);
    let skip = DatasetOptions { skip_missing: true, ..cams };
    assert_eq!(open_dataset(dir.path(), &skip).unwrap().views.len(), 1);
}

#[test]
fn malformed_transforms_json_gives_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("f.png"), &gradient(4, 4));
    let frame =
        |m: &str| format!(r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "f", "transform_matrix": {m}}}]}}"#);
    let cases = [
        ("truncated.json", r#"{"camera_angle_x": 1.0, "frames": [{"file_pa"#.to_string(), "not valid JSON"),
        ("nan.json", frame("[[NaN,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]"), "not valid JSON"),
        ("rows.json", frame("[[1,0,0,0],[0,1,0,0]]"), "rows"),
        ("scaled.json", frame("[[2,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]"), "orthonormal"),
        ("mirror.json", frame("[[-1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]"), "determinant"),
        ("text.json", frame(r#"[[1,0,0,0],[0,1,0,0],[0,0,1,"four"],[0,0,0,1]]"#), "not a number"),
        ("noframes.json", r#"{"camera_angle_x": 1.0}"#.to_string(), "frames"),
        ("empty.json", r#"{"camera_angle_x": 1.0, "frames": []}"#.to_string(), "empty"),
        ("nofocal.json", format!(r#"{{"frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#), "focal"),
        (
            "negfocal.json",
            format!(r#"{{"fl_x": -3, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#),
            "fl_x",
        ),
        (
            "fisheye.json",
            format!(
                r#"{{"camera_model": "OPENCV_FISHEYE", "fl_x": 3, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#
            ),
            "OPENCV_FISHEYE",
        ),
        (
            "hugesize.json",
            format!(
                r#"{{"fl_x": 3, "w": 1e12, "h": 4, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#
            ),
            "\"w\"",
        ),
    ];
    for (name, json, needle) in cases {
        let p = write_json(dir.path(), name, &json);
        let e = err_text(open_dataset(&p, &opts()));
        assert!(e.contains(name) && e.contains(needle), "{name}: {e}");
    }
    // A broken image is reported with its path.
    std::fs::write(dir.path().join("broken.png"), b"\x89PNG not really").unwrap();
    let p = write_json(dir.path(), "broken.json", &frame(GL_AT_Z4).replace("\"f\"", "\"broken\""));
    let e = err_text(open_dataset(&p, &opts()));
    assert!(e.contains("broken.png"), "{e}");
    assert!(err_text(open_dataset(&dir.path().join("nothing_here"), &opts())).contains("nothing_here"));
}

#[test]
fn nerfstudio_mask_path_becomes_the_view_mask() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("f.png"), &gradient(4, 4));
    let mut mask = Image::new(4, 4, 1);
    mask.data[5] = 1.0;
    write_png(&dir.path().join("masks/f.png"), &mask);
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"camera_angle_x": 1.0, "frames": [{{"file_path": "f", "mask_path": "masks/f.png", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let views = load_dataset(dir.path(), &opts()).unwrap();
    assert_eq!(views[0].mask.as_ref().unwrap(), &mask);
}

#[test]
fn nerfstudio_ply_file_path_gives_the_points() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("f.png"), &gradient(4, 4));
    let mut ply = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0 1 2 255 0 0\n-1 -2 -3.5 0 51 255\n"
        .to_vec();
    std::fs::write(dir.path().join("sparse_pc.ply"), &ply).unwrap();
    let json = format!(
        r#"{{"camera_angle_x": 1.0, "ply_file_path": "sparse_pc.ply", "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#
    );
    write_json(dir.path(), "transforms.json", &json);
    let ds = open_dataset(dir.path(), &opts()).unwrap();
    let pts = ds.points.clone().expect("points from ply_file_path");
    assert_eq!(pts.xyz, vec![[0.0, 1.0, 2.0], [-1.0, -2.0, -3.5]]);
    assert_eq!(pts.rgb, vec![[1.0, 0.0, 0.0], [0.0, 0.2, 1.0]]);
    assert_eq!(load_points(dir.path()).unwrap(), ds.points);
    // A broken or missing ply is an error naming it.
    ply.truncate(ply.len() - 10);
    std::fs::write(dir.path().join("sparse_pc.ply"), &ply).unwrap();
    assert!(err_text(load_points(dir.path())).contains("sparse_pc.ply"));
    std::fs::remove_file(dir.path().join("sparse_pc.ply")).unwrap();
    let e = err_text(open_dataset(dir.path(), &opts()));
    assert!(e.contains("ply_file_path") && e.contains("transforms.json"), "{e}");
}

// ---------------------------------------------------------------- downscale

#[test]
fn downscale_box_filters_images_and_scales_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let img = gradient(9, 6);
    write_png(&dir.path().join("f.png"), &img);
    write_json(
        dir.path(),
        "transforms.json",
        &format!(
            r#"{{"fl_x": 20, "cx": 4.5, "cy": 3.0, "frames": [{{"file_path": "f", "transform_matrix": {GL_AT_Z4}}}]}}"#
        ),
    );
    let full = load_dataset(dir.path(), &opts()).unwrap().remove(0);
    let half = load_dataset(dir.path(), &DatasetOptions { downscale: 2, ..opts() }).unwrap().remove(0);
    assert_eq!(half.camera, full.camera.scaled(2));
    assert_eq!((half.camera.width, half.camera.height, half.camera.fx, half.camera.cx), (4, 3, 10.0, 2.25));
    let small = half.image.as_ref().unwrap();
    assert_eq!((small.width, small.height), (4, 3));
    // Pixel (1, 2) averages source columns 2..4 and rows 4..6.
    let px = small.pixel(1, 2);
    assert!((px[0] - 2.5 / 255.0).abs() < 1e-6 && (px[1] - 4.5 / 255.0).abs() < 1e-6, "{px:?}");
    // A scaled camera maps a point to the scaled pixel coordinate.
    let p = [0.3, -0.2, 1.0];
    let (a, b) = (full.camera.project(p).unwrap(), half.camera.project(p).unwrap());
    assert!((a[0] / 2.0 - b[0]).abs() < 1e-9 && (a[1] / 2.0 - b[1]).abs() < 1e-9);
    // Cameras only: same camera, no image.
    let no_img = load_dataset(dir.path(), &DatasetOptions { downscale: 2, load_images: false, ..opts() }).unwrap();
    assert_eq!(no_img[0].camera, half.camera);
    assert!(no_img[0].image.is_none());
    assert!(err_text(load_dataset(dir.path(), &DatasetOptions { downscale: 3, ..opts() })).contains("downscale"));
    assert!(err_text(load_dataset(dir.path(), &DatasetOptions { downscale: 8, ..opts() })).contains("too small"));
}

// ---------------------------------------------------------------- COLMAP

struct ColmapCam {
    id: i32,
    model: &'static str,
    model_id: i32,
    w: u64,
    h: u64,
    params: Vec<f64>,
}

struct ColmapImg {
    id: i32,
    q: [f64; 4],
    t: [f64; 3],
    cam: i32,
    name: &'static str,
}

/// (id, xyz, rgb) of a points3D record.
type Point = (u64, [f64; 3], [u8; 3]);

fn sample_model() -> (Vec<ColmapCam>, Vec<ColmapImg>, Vec<Point>) {
    let cams = vec![
        ColmapCam { id: 1, model: "PINHOLE", model_id: 1, w: 12, h: 8, params: vec![10.0, 11.0, 6.0, 4.0] },
        ColmapCam { id: 7, model: "SIMPLE_RADIAL", model_id: 2, w: 12, h: 8, params: vec![9.0, 5.5, 4.5, 0.02] },
    ];
    let n = (0.9f64 * 0.9 + 0.01 + 0.09 + 0.04).sqrt();
    let imgs = vec![
        ColmapImg { id: 5, q: [0.9 / n, 0.1 / n, -0.3 / n, 0.2 / n], t: [0.1, -0.2, 3.0], cam: 7, name: "b.png" },
        ColmapImg { id: 2, q: [1.0, 0.0, 0.0, 0.0], t: [0.0, 0.0, 2.5], cam: 1, name: "a.png" },
    ];
    let points = vec![(9, [1.0, 2.0, 3.0], [255, 0, 51]), (4, [-0.5, 0.25, 1.0], [10, 20, 30])];
    (cams, imgs, points)
}

fn write_colmap_bin(dir: &Path, cams: &[ColmapCam], imgs: &[ColmapImg], points: &[Point]) {
    std::fs::create_dir_all(dir).unwrap();
    let mut b = Vec::new();
    b.extend((cams.len() as u64).to_le_bytes());
    for c in cams {
        b.extend(c.id.to_le_bytes());
        b.extend(c.model_id.to_le_bytes());
        b.extend(c.w.to_le_bytes());
        b.extend(c.h.to_le_bytes());
        c.params.iter().for_each(|p| b.extend(p.to_le_bytes()));
    }
    std::fs::write(dir.join("cameras.bin"), &b).unwrap();
    let mut b = Vec::new();
    b.extend((imgs.len() as u64).to_le_bytes());
    for im in imgs {
        b.extend(im.id.to_le_bytes());
        im.q.iter().chain(&im.t).for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(im.cam.to_le_bytes());
        b.extend(im.name.as_bytes());
        b.push(0);
        // Two 2D points, one without a 3D point.
        b.extend(2u64.to_le_bytes());
        for (x, y, id) in [(1.5f64, 2.5f64, 9i64), (3.0, 4.0, -1)] {
            b.extend(x.to_le_bytes());
            b.extend(y.to_le_bytes());
            b.extend(id.to_le_bytes());
        }
    }
    std::fs::write(dir.join("images.bin"), &b).unwrap();
    let mut b = Vec::new();
    b.extend((points.len() as u64).to_le_bytes());
    for (id, xyz, rgb) in points {
        b.extend(id.to_le_bytes());
        xyz.iter().for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(rgb);
        b.extend(0.5f64.to_le_bytes());
        b.extend(1u64.to_le_bytes());
        b.extend(5i32.to_le_bytes());
        b.extend(0i32.to_le_bytes());
    }
    std::fs::write(dir.join("points3D.bin"), &b).unwrap();
}

fn write_colmap_txt(dir: &Path, cams: &[ColmapCam], imgs: &[ColmapImg], points: &[Point]) {
    std::fs::create_dir_all(dir).unwrap();
    let mut s = String::from(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
    );
    for c in cams {
        let p: Vec<String> = c.params.iter().map(|v| format!("{v:?}")).collect();
        s += &format!("{} {} {} {} {}\n", c.id, c.model, c.w, c.h, p.join(" "));
    }
    std::fs::write(dir.join("cameras.txt"), s).unwrap();
    let mut s = String::from("# Image list with two lines of data per image:\n");
    for (i, im) in imgs.iter().enumerate() {
        let v: Vec<String> = im.q.iter().chain(&im.t).map(|v| format!("{v:?}")).collect();
        s += &format!("{} {} {} {}\n", im.id, v.join(" "), im.cam, im.name);
        // First image: points line; second: the empty line COLMAP writes for no points.
        s += if i == 0 { "1.5 2.5 9 3.0 4.0 -1\n" } else { "\n" };
    }
    std::fs::write(dir.join("images.txt"), s).unwrap();
    let mut s = String::from("# 3D point list\n");
    for (id, xyz, rgb) in points {
        s += &format!("{id} {:?} {:?} {:?} {} {} {} 0.5 5 0\n", xyz[0], xyz[1], xyz[2], rgb[0], rgb[1], rgb[2]);
    }
    std::fs::write(dir.join("points3D.txt"), s).unwrap();
}

fn write_colmap_images(root: &Path) {
    write_png(&root.join("images/a.png"), &gradient(12, 8));
    let mut rgba = Image::new(12, 8, 4);
    rgba.data.chunks_exact_mut(4).for_each(|p| p.copy_from_slice(&[0.0, 1.0, 0.0, 1.0]));
    write_png(&root.join("images/b.png"), &rgba);
}

#[test]
fn colmap_bin_and_txt_load_the_same_dataset() {
    let (cams, imgs, points) = sample_model();
    let bin = tempfile::tempdir().unwrap();
    let txt = tempfile::tempdir().unwrap();
    write_colmap_bin(&bin.path().join("sparse/0"), &cams, &imgs, &points);
    write_colmap_txt(&txt.path().join("sparse/0"), &cams, &imgs, &points);
    write_colmap_images(bin.path());
    write_colmap_images(txt.path());
    let a = open_dataset(bin.path(), &opts()).unwrap();
    let b = open_dataset(txt.path(), &opts()).unwrap();
    assert_eq!(a.format, DatasetFormat::Colmap);
    assert_eq!(a.views, b.views);
    assert_eq!(a.points, b.points);
    assert_eq!(a.warnings.len(), b.warnings.len());

    // Sorted by name, named by stem; poses are world-to-camera as stored.
    assert_eq!(a.views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["a", "b"]);
    let va = &a.views[0].camera;
    assert_eq!((va.fx, va.fy, va.cx, va.cy, va.width, va.height), (10.0, 11.0, 6.0, 4.0, 12, 8));
    assert_eq!(va.translation, [0.0, 0.0, 2.5]);
    let [u, v] = va.project([0.0, 0.0, 0.0]).unwrap();
    assert_eq!([u, v], [6.0, 4.0]);
    let vb = &a.views[1].camera;
    let p = [0.3, 0.1, -0.4];
    let cam_p = vb.world_to_camera(p);
    // Rotating by the quaternion directly must agree with the matrix.
    let expect = add(rotate_by_quat(imgs[0].q, p), imgs[0].t);
    for k in 0..3 {
        assert!((cam_p[k] - expect[k]).abs() < 1e-12);
    }
    // RGBA image composited onto the default white background: stays opaque green.
    assert_eq!(a.views[1].image.as_ref().unwrap().pixel(3, 3), &[0.0, 1.0, 0.0]);
    // SIMPLE_RADIAL with k != 0: a distortion warning.
    assert!(a.warnings.iter().any(|w| w.contains("distortion")), "{:?}", a.warnings);

    // Points sorted by id, colours 0..1; load_points reads them without images.
    let pts = a.points.clone().unwrap();
    assert_eq!(pts.xyz, vec![[-0.5, 0.25, 1.0], [1.0, 2.0, 3.0]]);
    assert_eq!(pts.rgb[1], [1.0, 0.0, 0.2]);
    assert_eq!(load_points(bin.path()).unwrap(), a.points);
    assert_eq!(load_points(txt.path()).unwrap(), a.points);
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// q p q* for a unit quaternion (w, x, y, z).
fn rotate_by_quat(q: [f64; 4], p: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let mul = |a: [f64; 4], b: [f64; 4]| {
        [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ]
    };
    let r = mul(mul([w, x, y, z], [0.0, p[0], p[1], p[2]]), [w, -x, -y, -z]);
    [r[1], r[2], r[3]]
}

#[test]
fn colmap_layouts_sparse0_sparse_and_model_folder() {
    let (cams, imgs, points) = sample_model();
    let o = DatasetOptions { load_images: false, ..opts() };
    let d = tempfile::tempdir().unwrap();
    write_colmap_txt(&d.path().join("sparse"), &cams, &imgs, &points);
    write_colmap_images(d.path());
    let from_root = load_dataset(d.path(), &o).unwrap();
    assert_eq!(from_root.len(), 2);
    // The model folder itself: images are found in its parent.
    assert_eq!(load_dataset(&d.path().join("sparse"), &o).unwrap(), from_root);
    let with_images = load_dataset(&d.path().join("sparse"), &opts()).unwrap();
    assert!(with_images.iter().all(|v| v.image.is_some()));
    let e = err_text(open_dataset(&d.path().join("images"), &o));
    assert!(e.contains("not a dataset"), "{e}");
}

#[test]
fn each_colmap_camera_model_maps_to_pinhole_intrinsics() {
    // (name, id, params, expected fx fy cx cy, distortion warning)
    type Case = (&'static str, i32, Vec<f64>, [f64; 4], bool);
    let models: [Case; 5] = [
        ("SIMPLE_PINHOLE", 0, vec![10.0, 6.0, 4.0], [10.0, 10.0, 6.0, 4.0], false),
        ("PINHOLE", 1, vec![10.0, 12.0, 6.0, 4.0], [10.0, 12.0, 6.0, 4.0], false),
        ("SIMPLE_RADIAL", 2, vec![10.0, 6.0, 4.0, 0.0], [10.0, 10.0, 6.0, 4.0], false),
        ("RADIAL", 3, vec![10.0, 6.0, 4.0, 0.1, -0.01], [10.0, 10.0, 6.0, 4.0], true),
        ("OPENCV", 4, vec![10.0, 12.0, 6.0, 4.0, 0.1, 0.0, 0.001, 0.0], [10.0, 12.0, 6.0, 4.0], true),
    ];
    for (name, id, params, expect, distorted) in models {
        for binary in [true, false] {
            let d = tempfile::tempdir().unwrap();
            let cams = vec![ColmapCam { id: 3, model: name, model_id: id, w: 12, h: 8, params: params.clone() }];
            let imgs = vec![ColmapImg { id: 1, q: [1.0, 0.0, 0.0, 0.0], t: [0.0; 3], cam: 3, name: "a.png" }];
            if binary {
                write_colmap_bin(d.path(), &cams, &imgs, &[]);
            } else {
                write_colmap_txt(d.path(), &cams, &imgs, &[]);
            }
            let ds = open_dataset(d.path(), &DatasetOptions { load_images: false, ..opts() }).unwrap();
            let c = &ds.views[0].camera;
            assert_eq!([c.fx, c.fy, c.cx, c.cy], expect, "{name}");
            assert_eq!(ds.warnings.iter().any(|w| w.contains("distortion")), distorted, "{name}: {:?}", ds.warnings);
            assert_eq!(ds.points, Some(Default::default()), "empty points3D file");
        }
    }
    // Unsupported and unknown models are named.
    for (name, id, needle) in [("OPENCV_FISHEYE", 5, "OPENCV_FISHEYE"), ("WARP_DRIVE", 99, "99")] {
        let params = vec![1.0; 8];
        let cams = vec![ColmapCam { id: 3, model: name, model_id: id, w: 12, h: 8, params }];
        let imgs = vec![ColmapImg { id: 1, q: [1.0, 0.0, 0.0, 0.0], t: [0.0; 3], cam: 3, name: "a.png" }];
        let d = tempfile::tempdir().unwrap();
        write_colmap_bin(d.path(), &cams, &imgs, &[]);
        let e = err_text(open_dataset(d.path(), &opts()));
        assert!(e.contains(needle) && e.contains("cameras.bin"), "{e}");
        let d = tempfile::tempdir().unwrap();
        write_colmap_txt(d.path(), &cams, &imgs, &[]);
        let e = err_text(open_dataset(d.path(), &opts()));
        assert!(e.contains(name) && e.contains("cameras.txt"), "{e}");
    }
}

#[test]
fn colmap_downscale_and_missing_images() {
    let (cams, imgs, points) = sample_model();
    let d = tempfile::tempdir().unwrap();
    write_colmap_bin(&d.path().join("sparse/0"), &cams, &imgs, &points);
    write_colmap_images(d.path());
    let full = load_dataset(d.path(), &opts()).unwrap();
    let half = load_dataset(d.path(), &DatasetOptions { downscale: 2, ..opts() }).unwrap();
    for (f, h) in full.iter().zip(&half) {
        assert_eq!(h.camera, f.camera.scaled(2));
        assert_eq!(h.image.as_ref().map(|i| (i.width, i.height)), Some((6, 4)));
    }
    std::fs::remove_file(d.path().join("images/b.png")).unwrap();
    let e = err_text(open_dataset(d.path(), &opts()));
    assert!(e.contains("b.png") && e.contains("images.bin"), "{e}");
    let ds = open_dataset(d.path(), &DatasetOptions { skip_missing: true, ..opts() }).unwrap();
    assert_eq!(ds.views.len(), 1);
    assert!(ds.warnings.iter().any(|w| w.contains("b.png")));
    // Wrong image size against the camera.
    write_png(&d.path().join("images/b.png"), &gradient(10, 8));
    let e = err_text(open_dataset(d.path(), &opts()));
    assert!(e.contains("b.png") && e.contains("10x8"), "{e}");
}

#[test]
fn malformed_colmap_binaries_are_errors_without_huge_allocations() {
    let (cams, imgs, points) = sample_model();
    let good = tempfile::tempdir().unwrap();
    write_colmap_bin(good.path(), &cams, &imgs, &points);
    let o = DatasetOptions { load_images: false, ..opts() };
    let case = |file: &str, edit: &dyn Fn(&mut Vec<u8>), needle: &str| {
        let d = tempfile::tempdir().unwrap();
        for f in ["cameras.bin", "images.bin", "points3D.bin"] {
            std::fs::copy(good.path().join(f), d.path().join(f)).unwrap();
        }
        let mut bytes = std::fs::read(d.path().join(file)).unwrap();
        edit(&mut bytes);
        std::fs::write(d.path().join(file), &bytes).unwrap();
        let e = err_text(open_dataset(d.path(), &o));
        assert!(e.contains(file) && e.contains(needle), "{file} / {needle}: {e}");
        if file == "points3D.bin" {
            assert!(load_points(d.path()).is_err());
        }
    };
    for file in ["cameras.bin", "images.bin", "points3D.bin"] {
        case(file, &|b| b.truncate(b.len() - 3), "truncated");
        case(file, &|b| b[..8].copy_from_slice(&u64::MAX.to_le_bytes()), "does not fit");
        case(file, &|b| b[..8].copy_from_slice(&(1u64 << 40).to_le_bytes()), "does not fit");
        case(file, &|b| b.extend([0, 0]), "trailing");
        case(file, &|b| b.truncate(0), "truncated");
    }
    // A count of 2D points far beyond the file.
    let name_end = 8 + 4 + 56 + 4 + "b.png".len() + 1;
    case("images.bin", &|b| b[name_end..name_end + 8].copy_from_slice(&(u64::MAX / 2).to_le_bytes()), "does not fit");
    // NaN in a pose and in camera parameters.
    case("images.bin", &|b| b[12..20].copy_from_slice(&f64::NAN.to_le_bytes()), "non-finite");
    case("cameras.bin", &|b| b[32..40].copy_from_slice(&f64::NAN.to_le_bytes()), "non-finite");
    // Zero width.
    case("cameras.bin", &|b| b[16..24].copy_from_slice(&0u64.to_le_bytes()), "size");
    // Unterminated name.
    case(
        "images.bin",
        &|b| {
            b[..8].copy_from_slice(&1u64.to_le_bytes());
            b.truncate(8 + 4 + 56 + 4 + 2);
            b.extend([b'x'; 80]);
        },
        "unterminated",
    );
    // A zero quaternion.
    case("images.bin", &|b| b[12..44].copy_from_slice(&[0; 32]), "zero length");
    // An image referring to a camera that does not exist.
    case("images.bin", &|b| b[68..72].copy_from_slice(&42i32.to_le_bytes()), "camera 42");
}

#[test]
fn malformed_colmap_text_names_file_and_line() {
    let (cams, imgs, points) = sample_model();
    let good = tempfile::tempdir().unwrap();
    write_colmap_txt(good.path(), &cams, &imgs, &points);
    let o = DatasetOptions { load_images: false, ..opts() };
    let case = |file: &str, find: &str, replace: &str, needle: &str| {
        let d = tempfile::tempdir().unwrap();
        for f in ["cameras.txt", "images.txt", "points3D.txt"] {
            std::fs::copy(good.path().join(f), d.path().join(f)).unwrap();
        }
        let text = std::fs::read_to_string(d.path().join(file)).unwrap();
        assert!(text.contains(find), "{file} lacks {find}");
        std::fs::write(d.path().join(file), text.replacen(find, replace, 1)).unwrap();
        let e = err_text(open_dataset(d.path(), &o));
        assert!(e.contains(file) && e.contains(needle), "{file} / {needle}: {e}");
    };
    case("cameras.txt", "PINHOLE 12 8 10.0", "PINHOLE 12 8 ten", "line 3");
    case("cameras.txt", "PINHOLE 12 8 10.0 11.0", "PINHOLE 12 8 10.0", "parameters");
    case("cameras.txt", "PINHOLE 12 8 10.0", "PINHOLE 12 8 NaN", "non-finite");
    case("cameras.txt", "1 PINHOLE", "1 FOV", "FOV");
    case("cameras.txt", "7 SIMPLE_RADIAL", "1 SIMPLE_RADIAL", "appears twice");
    case("images.txt", "0.1 -0.2 3.0 7", "0.1 -0.2 3.0", "line 2");
    case("images.txt", "0.1 -0.2 3.0 7", "0.1 -0.2 inf 7", "non-finite");
    case("points3D.txt", "255 0 51", "256 0 51", "colour");
    case("points3D.txt", "9 1.0", "9 nan", "non-finite");
}

// ---------------------------------------------------------------- nodes

fn views_of(n: usize) -> Vec<View> {
    (0..n)
        .map(|i| View {
            name: format!("v{i}"),
            camera: Camera::look_at([i as f64 + 1.0, 0.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0], 8, 8, 1.0).unwrap(),
            image: None,
            mask: None,
        })
        .collect()
}

fn sample(n: usize, params: SampleViewsParams) -> Vec<String> {
    let mut inputs = Inputs::default();
    inputs.insert("views", Arc::new(Artifact::ViewSet(views_of(n))));
    let dir = tempfile::tempdir().unwrap();
    let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
    let out = SampleViews::run(&params, &inputs, &ctx).unwrap();
    match out.map.get("views") {
        Some(Artifact::ViewSet(v)) => v.iter().map(|v| v.name.clone()).collect(),
        _ => panic!("no views output"),
    }
}

#[test]
fn sample_views_keeps_fraction_or_count_deterministically() {
    let p = |fraction, count, mode, seed| SampleViewsParams { fraction, count, mode, seed };
    assert_eq!(sample(25, p(0.2, None, SampleMode::Even, 0)), ["v2", "v7", "v12", "v17", "v22"]);
    assert_eq!(sample(100, p(0.2, None, SampleMode::Even, 0)).len(), 20);
    assert_eq!(sample(3, p(0.1, None, SampleMode::Even, 0)).len(), 1, "at least one view");
    assert_eq!(sample(10, p(0.2, Some(7), SampleMode::Even, 0)).len(), 7);
    assert_eq!(sample(10, p(0.2, Some(70), SampleMode::Even, 0)).len(), 10);
    let r1 = sample(50, p(0.2, None, SampleMode::Random, 9));
    assert_eq!(r1.len(), 10);
    assert_eq!(r1, sample(50, p(0.2, None, SampleMode::Random, 9)));
    assert_ne!(r1, sample(50, p(0.2, None, SampleMode::Random, 10)));
    // Ranges are the schema's (the loader checks them with positions).
    assert!(out_of_range("sample_views", "fraction", 0.0).unwrap().contains("greater than 0"));
    assert!(out_of_range("sample_views", "fraction", 1.5).is_some());
    assert!(out_of_range("sample_views", "fraction", 1.0).is_none());
    assert!(out_of_range("sample_views", "count", 0.0).is_some());
}

/// Why `x` is outside the schema range of `field` of `kind`, if it is.
fn out_of_range(kind: &str, field: &str, x: f64) -> Option<String> {
    let k = iceg_nodes::registry::find(kind).unwrap();
    let info = iceg::graph::schema::analyse(&k.params_schema());
    let (_, range) =
        info.ranges.iter().find(|(f, _)| f == field).unwrap_or_else(|| panic!("{kind}.{field} has no range"));
    range.violation(x)
}

/// Params as a graph file writes them, through the registry: defaults filled in, bad values refused.
fn parse_params(kind: &str, ron: &str) -> Result<serde_json::Value, String> {
    let k = iceg_nodes::registry::find(kind).unwrap_or_else(|| panic!("{kind} is not registered"));
    let value = iceg::graph::ron::parse(ron).expect("test RON parses");
    k.parse_params(&value).map(|p| p.canonical).map_err(|e| e.message)
}

#[test]
fn dataset_kinds_parse_graph_params_with_defaults_and_checks() {
    let lv = parse_params("load_views", r#"(path: "data/lego")"#).unwrap();
    assert_eq!(lv["downscale"], 1);
    assert_eq!(lv["background"], "#ffffff");
    assert_eq!((lv["load_images"].as_bool(), lv["skip_missing"].as_bool()), (Some(true), Some(false)));
    assert!(parse_params("load_views", r#"(path: "x", downscale: 3)"#).unwrap_err().contains("downscale"));
    assert!(parse_params("load_views", r#"(path: "x", transforms: "../t.json")"#).unwrap_err().contains("transforms"));
    assert!(parse_params("load_views", r#"(path: "x", zoom: 2)"#).is_err());

    let ov = parse_params("orbit_views", "()").unwrap();
    assert_eq!((ov["count"].as_u64(), ov["width"].as_u64()), (Some(24), Some(512)));
    assert_eq!(ov["up"], serde_json::json!([0.0, -1.0, 0.0]));
    assert!(parse_params("orbit_views", "(elevation: 95.0)").unwrap_err().contains("elevation"));
    assert!(out_of_range("orbit_views", "count", 0.0).is_some());
    assert!(parse_params("orbit_views", "(up: [0.0, 0.0, 0.0])").unwrap_err().contains("up"));

    let sv = parse_params("sample_views", "()").unwrap();
    assert_eq!((sv["fraction"].as_f64(), sv["mode"].as_str()), (Some(0.2), Some("even")));
    assert_eq!(parse_params("sample_views", "(count: 7, mode: random, seed: 4)").unwrap()["count"], 7);
    assert!(out_of_range("sample_views", "fraction", 1.5).is_some());
}

#[test]
fn orbit_cameras_look_at_the_centre() {
    use iceg_nodes::camera::{OrbitSpec, orbit_cameras};
    let spec = OrbitSpec {
        center: [1.0, 2.0, -0.5],
        up: [0.0, -1.0, 0.0],
        distance: 5.0,
        count: 12,
        elevation_deg: -15.0,
        elevation_max_deg: Some(60.0),
        start_azimuth_deg: 10.0,
        width: 33,
        height: 21,
        fov_x: 0.7,
    };
    let cams = orbit_cameras(&spec).unwrap();
    assert_eq!(cams.len(), 12);
    for c in &cams {
        let [u, v] = c.project(spec.center).unwrap();
        assert!((u - c.cx).abs() < 1e-9 && (v - c.cy).abs() < 1e-9);
        // The up direction appears upwards in the image.
        let above = [spec.center[0], spec.center[1] - 0.1, spec.center[2]];
        assert!(c.project(above).unwrap()[1] < c.cy);
    }
    assert_eq!(cams, orbit_cameras(&spec).unwrap());
}
