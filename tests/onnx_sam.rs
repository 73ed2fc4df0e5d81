//! SAM's automatic mask generation through ort, on the tiny models of tests/fixtures/onnx
//! (make_models.py says what they compute): prompt coordinates end to end, IoU and stability
//! filtering, NMS, the N-mask rule, SAM2's contract, and the errors for bad model files.
//! Needs onnxruntime (scripts/test-deps.sh installs it; ORT_DYLIB_PATH points elsewhere).

use std::path::{Path, PathBuf};

use iceg_nodes::artifact::Image;
use iceg_nodes::vision::sam::{Mask, SamContract, SamModel, SamOptions, masks_to_labels};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/onnx").join(name)
}

fn sam1() -> SamModel {
    SamModel::load(&fixture("sam_encoder.onnx"), &fixture("sam_decoder.onnx")).unwrap_or_else(|e| panic!("{e:#}"))
}

fn flat(width: u32, height: u32, value: f32) -> Image {
    Image { width, height, channels: 3, data: vec![value; (width * height * 3) as usize] }
}

/// Mean of the tiny encoder's embedding for a flat image: SAM1 normalisation of `value`,
/// averaged over the colour channels, times the share of the 1024 frame the image covers.
fn embedding_mean(value: f32, covered: f32) -> f32 {
    let mean = [123.675, 116.28, 103.53];
    let std = [58.395, 57.12, 57.375];
    (0..3).map(|c| (value * 255.0 - mean[c]) / std[c]).sum::<f32>() / 3.0 * covered
}

/// Radius in original pixels of the tiny decoder's channel-1 disc (factor 0.5 of R).
fn disc_radius(embedding_mean: f32, frame_scale: f32) -> f32 {
    0.5 * (40.0 + 10.0 * embedding_mean) / frame_scale
}

fn centroid(m: &Mask) -> (f32, f32) {
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for y in 0..m.height {
        for x in 0..m.width {
            if m.get(x, y) {
                sx += x as f64 + 0.5;
                sy += y as f64 + 0.5;
            }
        }
    }
    ((sx / m.area as f64) as f32, (sy / m.area as f64) as f32)
}

fn assert_discs_at(masks: &[Mask], centres: &[(f32, f32)], radius: f32) {
    assert_eq!(masks.len(), centres.len());
    let want_area = std::f32::consts::PI * radius * radius;
    for (m, &(cx, cy)) in masks.iter().zip(centres) {
        let (x, y) = centroid(m);
        assert!((x - cx).abs() < 0.3 && (y - cy).abs() < 0.3, "disc at ({x}, {y}), prompt at ({cx}, {cy})");
        assert!((m.area as f32 / want_area - 1.0).abs() < 0.05, "area {} for radius {radius}", m.area);
    }
}

#[test]
fn prompts_land_on_the_grid_and_filters_pick_the_channels() {
    let mut sam = sam1();
    assert_eq!(sam.contract, SamContract::Sam1);
    let img = flat(512, 512, 1.0);
    let opts = SamOptions { points_per_side: 2, parts: 10, ..SamOptions::default() };
    let masks = sam.generate_masks(&img, "white", &opts).unwrap();
    // Channel 1 only: channel 2 has soft edges (stability ~0.27), channel 3 predicts IoU 0.80.
    let centres = [(128.0, 128.0), (384.0, 128.0), (128.0, 384.0), (384.0, 384.0)];
    let r = disc_radius(embedding_mean(1.0, 1.0), 2.0);
    assert_discs_at(&masks, &centres, r);
    assert!(masks.iter().all(|m| m.score == 0.95));

    // A lower IoU threshold lets channel 3 (three times the radius, IoU 0.80) through; its box
    // overlaps channel 1's with IoU about 1/9, so NMS keeps both, best score first.
    let loose = SamOptions { pred_iou_thresh: 0.7, ..opts.clone() };
    let masks = sam.generate_masks(&img, "white", &loose).unwrap();
    assert_eq!(masks.len(), 8);
    assert!(masks[..4].iter().all(|m| m.score == 0.95) && masks[4..].iter().all(|m| m.score == 0.80));
    assert_discs_at(&masks[4..], &centres, 3.0 * r);

    // A stability threshold below channel 2's score lets it through too.
    let unstable = SamOptions { stability_score_thresh: 0.2, ..opts.clone() };
    assert_eq!(sam.generate_masks(&img, "white", &unstable).unwrap().len(), 8);
    // A wide offset (100 logits = 2.5 px for the sharp channels) makes every disc unstable.
    let wide = SamOptions { stability_score_offset: 100.0, ..opts.clone() };
    assert_eq!(sam.generate_masks(&img, "white", &wide).unwrap().len(), 0);
    // min area: the discs are about 810 pixels
    let big_only = SamOptions { min_mask_region_area: 900, ..opts };
    assert_eq!(sam.generate_masks(&img, "white", &big_only).unwrap().len(), 0);
}

#[test]
fn non_square_images_are_resized_padded_and_prompted_in_the_1024_frame() {
    let mut sam = sam1();
    let opts = SamOptions { points_per_side: 4, parts: 100, ..SamOptions::default() };
    let xs = [64.0, 192.0, 320.0, 448.0];
    let ys = [32.0, 96.0, 160.0, 224.0];
    let centres: Vec<(f32, f32)> = ys.iter().flat_map(|&y| xs.iter().map(move |&x| (x, y))).collect();
    // 512x256 -> 1024x512, the lower half of the frame is zero padding.
    for value in [1.0, 0.0] {
        let masks = sam.generate_masks(&flat(512, 256, value), "wide", &opts).unwrap();
        assert_discs_at(&masks, &centres, disc_radius(embedding_mean(value, 0.5), 2.0));
    }
}

#[test]
fn nms_suppresses_touching_neighbours_and_the_n_mask_rule_holds() {
    let mut sam = sam1();
    // 32x32 prompts on 256x256: 8 px apart, discs of radius ~8 px. Side neighbours' boxes
    // overlap with IoU ~0.36, diagonal ones ~0.16, two apart ~0.03; all scores are equal, so
    // greedy NMS in grid order keeps a checkerboard.
    let opts = SamOptions { points_per_side: 32, box_nms_thresh: 0.3, parts: 5, ..SamOptions::default() };
    let img = flat(256, 256, 1.0);
    let masks = sam.generate_masks(&img, "grid", &opts).unwrap();
    assert_eq!(masks.len(), 512);
    for m in &masks {
        let (x, y) = centroid(m);
        let (i, j) = ((x / 8.0).floor() as u32, (y / 8.0).floor() as u32);
        assert_eq!((i + j) % 2, 0, "kept the disc at ({x}, {y})");
    }
    let map = masks_to_labels(&masks, opts.parts, 256, 256, "grid");
    assert_eq!((map.name.as_str(), map.width, map.height, map.count), ("grid", 256, 256, 5));
    let mut areas = [0usize; 5];
    map.data.iter().for_each(|&l| areas[l as usize] += 1);
    // part 0 is the rest of the image; 1..4 are four whole discs (the largest: not clipped)
    let disc = masks.iter().map(|m| m.area).max().unwrap();
    assert_eq!(&areas[1..], &[disc; 4]);
    assert_eq!(areas[0], 256 * 256 - 4 * disc);
}

#[test]
fn sam2_contract_is_detected_and_prompted_in_its_square_frame() {
    let mut sam = SamModel::load(&fixture("sam2_encoder.onnx"), &fixture("sam2_decoder.onnx")).unwrap();
    assert_eq!(sam.contract, SamContract::Sam2);
    let opts = SamOptions { points_per_side: 2, parts: 3, ..SamOptions::default() };
    let masks = sam.generate_masks(&flat(256, 256, 1.0), "white", &opts).unwrap();
    // ImageNet normalisation of white, as SAM1's up to rounding of the constants.
    let mean = [(1.0 - 0.485) / 0.229, (1.0 - 0.456) / 0.224, (1.0 - 0.406) / 0.225];
    let r = 0.5 * (40.0 + 10.0 * mean.iter().sum::<f32>() / 3.0) / 4.0;
    assert_discs_at(&masks, &[(64.0, 64.0), (192.0, 64.0), (64.0, 192.0), (192.0, 192.0)], r);
    let map = sam.segment(&flat(256, 256, 1.0), "white", &opts).unwrap();
    assert_eq!(map.count, 3);
}

#[test]
fn samexporter_sam2_decoder_is_batched_and_its_low_res_masks_upsampled() {
    let mut sam = SamModel::load(&fixture("sam2_encoder.onnx"), &fixture("sam2_lowres_decoder.onnx")).unwrap();
    assert_eq!((sam.contract, sam.batch), (SamContract::Sam2, 64));
    let mean = [(1.0 - 0.485) / 0.229, (1.0 - 0.456) / 0.224, (1.0 - 0.406) / 0.225];
    let r = 0.5 * (40.0 + 10.0 * mean.iter().sum::<f32>() / 3.0) / 4.0;
    // 2x2 prompts in one call; 256x256 pixels = the 256x256 low-res grid, cell centres aligned
    let opts = SamOptions { points_per_side: 2, parts: 10, ..SamOptions::default() };
    let masks = sam.generate_masks(&flat(256, 256, 1.0), "white", &opts).unwrap();
    assert_discs_at(&masks, &[(64.0, 64.0), (192.0, 64.0), (64.0, 192.0), (192.0, 192.0)], r);
    // 9x9 = 81 prompts: two calls (64 + 17), every prompt answered in grid order
    let opts = SamOptions { points_per_side: 9, box_nms_thresh: 1.0, ..opts };
    let masks = sam.generate_masks(&flat(512, 512, 1.0), "white", &opts).unwrap();
    let step = 512.0 / 9.0;
    let centres: Vec<(f32, f32)> =
        (0..9).flat_map(|j| (0..9).map(move |i| ((i as f32 + 0.5) * step, (j as f32 + 0.5) * step))).collect();
    assert_discs_at(&masks, &centres, 2.0 * r);
}

fn load_err(encoder: &Path, decoder: &Path) -> String {
    match SamModel::load(encoder, decoder) {
        Ok(_) => panic!("{} + {} loaded", encoder.display(), decoder.display()),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn bad_model_files_are_named_with_the_expected_and_found_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.onnx");
    let e = load_err(&missing, &fixture("sam_decoder.onnx"));
    assert!(e.contains("nope.onnx") && e.contains("does not exist"), "{e}");

    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"this is not a protobuf").unwrap();
    let e = load_err(&junk, &fixture("sam_decoder.onnx"));
    assert!(e.contains("junk.onnx") && e.contains("could not be loaded as ONNX"), "{e}");

    // a DINO export given as the encoder
    let e = load_err(&fixture("dino_s14_reg4.onnx"), &fixture("sam_decoder.onnx"));
    assert!(e.contains("dino_s14_reg4.onnx"), "{e}");
    assert!(e.contains("inputs expected: input_image float32 [1,3,1024,1024]"), "{e}");
    assert!(e.contains("inputs found:    pixel_values float32 [1,3,?,?]"), "{e}");

    // encoder and decoder swapped
    let e = load_err(&fixture("sam_decoder.onnx"), &fixture("sam_encoder.onnx"));
    assert!(e.contains("sam_decoder.onnx") && e.contains("image_embeddings float32 [1,256,64,64]"), "{e}");

    // a SAM1 encoder with a SAM2 decoder: the decoder is named, with what it lacks
    let e = load_err(&fixture("sam_encoder.onnx"), &fixture("sam2_decoder.onnx"));
    assert!(e.contains("sam2_decoder.onnx") && e.contains("official SAM1 decoder"), "{e}");
    assert!(e.contains("orig_im_size int32 [2]") && e.contains("orig_im_size float32 [2]"), "{e}");
}

#[test]
fn bad_options_and_images_are_errors() {
    let mut sam = sam1();
    let zero_parts = SamOptions { parts: 0, ..SamOptions::default() };
    assert!(sam.segment(&flat(8, 8, 0.5), "x", &zero_parts).is_err());
    let empty = Image { width: 0, height: 0, channels: 3, data: vec![] };
    let e = sam.segment(&empty, "blank", &SamOptions::default()).unwrap_err().to_string();
    assert!(e.contains("blank"), "{e}");
}

#[test]
fn models_can_move_to_worker_threads() {
    fn send<T: Send>() {}
    send::<SamModel>();
    send::<iceg_nodes::vision::dino::DinoModel>();
}
