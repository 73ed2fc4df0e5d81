//! DINO dense features through ort, on the tiny models of tests/fixtures/onnx (make_models.py
//! says what they compute): patch size and CLS/register tokens found from the model, ImageNet
//! normalisation, the patch grid, L2-normalised descriptors, and bad-model errors.
//! Needs onnxruntime (scripts/test-deps.sh installs it; ORT_DYLIB_PATH points elsewhere).

use std::path::{Path, PathBuf};

use iceg_nodes::artifact::Image;
use iceg_nodes::vision::dino::{DinoModel, DinoOptions};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/onnx").join(name)
}

/// Left half red, right half blue.
fn red_blue(width: u32, height: u32) -> Image {
    let mut data = Vec::with_capacity((width * height * 3) as usize);
    for _y in 0..height {
        for x in 0..width {
            data.extend(if x < width / 2 { [1.0, 0.0, 0.0] } else { [0.0, 0.0, 1.0] });
        }
    }
    Image { width, height, channels: 3, data }
}

/// The tiny model's patch descriptor for a flat colour: (R', G', B', 1), L2-normalised.
fn expected(rgb: [f32; 3]) -> Vec<f32> {
    let mean = [0.485, 0.456, 0.406];
    let std = [0.229, 0.224, 0.225];
    let v: Vec<f32> = (0..3).map(|c| (rgb[c] - mean[c]) / std[c]).chain([1.0]).collect();
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.into_iter().map(|x| x / n).collect()
}

fn assert_close(a: &[f32], b: &[f32], what: &str) {
    assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5), "{what}: {a:?} vs {b:?}");
}

#[test]
fn registers_and_patch_14_are_probed_and_dropped() {
    let mut dino = DinoModel::load(&fixture("dino_s14_reg4.onnx")).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!((dino.patch, dino.prefix, dino.dim, dino.fixed_size), (14, 5, 4, None));
    let fm = dino.embed(&red_blue(280, 140), "style", &DinoOptions { resolution: 280 }).unwrap();
    assert_eq!((fm.name.as_str(), fm.width, fm.height, fm.dim), ("style", 20, 10, 4));
    assert_eq!(fm.data.len(), 20 * 10 * 4);
    let (red, blue) = (expected([1.0, 0.0, 0.0]), expected([0.0, 0.0, 1.0]));
    for y in 0..10 {
        for x in 0..20 {
            let i = (y * 20 + x) * 4;
            let want = if x < 10 { &red } else { &blue };
            assert_close(&fm.data[i..i + 4], want, &format!("patch ({x}, {y})"));
        }
    }
    // Resolution 150 (140 after rounding down to the patch) on a 560x280 image: the network sees 140x70 -> 10x5 patches.
    let fm = dino.embed(&red_blue(560, 280), "big", &DinoOptions { resolution: 150 }).unwrap();
    assert_eq!((fm.width, fm.height), (10, 5));
    assert_close(&fm.data[0..4], &red, "top-left patch");
    assert_close(&fm.data[fm.data.len() - 4..], &blue, "bottom-right patch");
}

#[test]
fn a_fixed_size_export_is_run_at_its_size_with_the_cls_token_dropped() {
    let mut dino = DinoModel::load(&fixture("dino_s8_fixed.onnx")).unwrap();
    assert_eq!((dino.patch, dino.prefix, dino.fixed_size), (8, 1, Some((96, 64))));
    // any image is resized to 96x64 -> 12x8 patches
    let grey = Image { width: 30, height: 50, channels: 1, data: vec![0.5; 1500] };
    let fm = dino.embed(&grey, "grey", &DinoOptions::default()).unwrap();
    assert_eq!((fm.width, fm.height, fm.dim), (12, 8, 4));
    let want = expected([0.5; 3]);
    for v in fm.data.chunks_exact(4) {
        assert_close(v, &want, "grey patch");
    }
}

#[test]
fn bad_models_are_errors_naming_the_file_and_the_inputs() {
    let err = |p: &Path| match DinoModel::load(p) {
        Ok(_) => panic!("{} loaded", p.display()),
        Err(e) => format!("{e:#}"),
    };
    let e = err(&fixture("sam_encoder.onnx"));
    assert!(e.contains("sam_encoder.onnx"), "{e}");
    assert!(e.contains("inputs expected: pixel_values float32 [1,3,?,?]"), "{e}");
    assert!(e.contains("inputs found:    input_image float32 [1,3,1024,1024]"), "{e}");
    assert!(e.contains("outputs found:    image_embeddings float32 [1,256,64,64]"), "{e}");

    let dir = tempfile::tempdir().unwrap();
    let e = err(&dir.path().join("dinov2.onnx"));
    assert!(e.contains("dinov2.onnx") && e.contains("does not exist"), "{e}");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, [0u8, 1, 2, 3]).unwrap();
    assert!(err(&junk).contains("junk.onnx"));
}
