//! Real-data check of the ort code path: the VGG16 (HED) ONNX file in ../shared/models run on a
//! lego view through the same OnnxModel the SAM and DINO backends use, and the built-in VGG16
//! (vision::vgg from the safetensors twin, as the NNFM texture loss uses it) checked against it.
//! Run with `--ignored` (.ci/run does); the models folder is `$ICEG_SHARED_DATA/../models`.

use iceg_nodes::artifact::Image;
use iceg_nodes::imaging::io::read_image;
use iceg_nodes::vision::onnx::{Dtype, OnnxModel, Port, TensorData};
use iceg_nodes::vision::prep;
use iceg_nodes::vision::texture_net::{TextureNet, vgg16_texture_net};
mod support;
use support::data_dir;

#[test]
#[ignore = "real data: needs ../shared (ICEG_SHARED_DATA)"]
fn vgg16_hed_onnx_runs_on_a_lego_view() {
    let data = data_dir();
    let model_path = data.join("../models/vgg16_hed_relu3_relu4_1.onnx");
    let mut vgg = OnnxModel::open(&model_path, "VGG16").unwrap_or_else(|e| panic!("{e:#}"));
    let want_in = [Port::new("image", Dtype::F32, &[-1, 3, -1, -1])];
    let want_out = [
        Port::new("relu3_1", Dtype::F32, &[-1, 256, -1, -1]),
        Port::new("relu3_3", Dtype::F32, &[-1, 256, -1, -1]),
        Port::new("relu4_1", Dtype::F32, &[-1, 512, -1, -1]),
    ];
    vgg.check("VGG16", "HED VGG16 to relu4_1", &want_in, &want_out).unwrap();

    // lego r_0 (RGBA, transparent background) composited on white, at 256x256
    let view = read_image(&data.join("lego/train/r_0.png")).unwrap();
    assert_eq!(view.channels, 4);
    let mut rgb = view.clone();
    rgb.channels = 3;
    rgb.data = view.data.chunks_exact(4).flat_map(|p| (0..3).map(move |c| p[c] * p[3] + (1.0 - p[3]))).collect();
    let (w, h) = (256usize, 256usize);
    let small = prep::rgb_resized(&rgb, w as u32, h as u32);
    let planar = prep::normalised_planar(&small, w, h, 1.0, [0.0; 3], [1.0; 3], (w, h));
    let input = TensorData::F32(vec![1, 3, h as i64, w as i64], planar);
    let all = vgg.run(vec![("image", input)], &["relu3_1", "relu4_1", "relu3_2", "relu3_3"]).unwrap();
    let (out, relu3_rest) = all.split_at(2);
    assert_eq!(out[0].shape, vec![1, 256, 64, 64]);
    assert_eq!(out[1].shape, vec![1, 512, 32, 32]);

    // The built-in VGG16 on the same pixels: relu3_x within 1e-5 of the largest activation
    // (onnxruntime itself matches PyTorch to 1.7e-4 at activations up to ~790; here the two
    // differ only in f32 summation order; measured 4e-7 to 5e-7).
    let net = vgg16_texture_net(&data.join("../models/vgg16_hed.safetensors")).unwrap();
    assert!(net.label().contains("caffe_bgr"), "{}", net.label());
    let ours = net.features(&Image { width: w as u32, height: h as u32, channels: 3, data: small.clone() }).unwrap();
    for (layer, theirs) in ours.layers.iter().zip([&out[0], &relu3_rest[0], &relu3_rest[1]]) {
        assert_eq!(theirs.shape, vec![1, layer.channels, layer.height, layer.width], "{}", theirs.name);
        let max = theirs.data.iter().fold(0.0f32, |a, &b| a.max(b));
        let worst = layer.data.iter().zip(&theirs.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        eprintln!("{}: built-in vs onnxruntime max |difference| {worst:.2e}, max activation {max:.1}", theirs.name);
        assert!(worst <= 1e-5 * max, "{}: max |difference| {worst} at max activation {max}", theirs.name);
    }

    for o in out {
        assert!(o.data.iter().all(|v| v.is_finite() && *v >= 0.0), "{}: a negative or non-finite value", o.name);
        let nonzero = o.data.iter().filter(|&&v| v > 0.0).count() as f64 / o.data.len() as f64;
        let max = o.data.iter().fold(0.0f32, |a, &b| a.max(b));
        eprintln!("{}: {:.1}% non-zero, max {max:.1}", o.name, 100.0 * nonzero);
        assert!(nonzero > 0.05 && nonzero < 0.95 && max > 1.0, "{}: {nonzero:.3} non-zero, max {max}", o.name);
    }
    // Flat white background gives near-constant relu3_1 responses; the textured object does
    // not: compare the spatial variance summed over channels, centre block against a block of
    // background away from the zero-padded border.
    let relu3 = &out[0].data;
    let variance = |x0: usize, y0: usize| -> f64 {
        let mut total = 0.0f64;
        for c in 0..256 {
            let vals: Vec<f64> =
                (y0..y0 + 8).flat_map(|y| (x0..x0 + 8).map(move |x| relu3[(c * 64 + y) * 64 + x] as f64)).collect();
            let mean = vals.iter().sum::<f64>() / 64.0;
            total += vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 64.0;
        }
        total
    };
    let (object, background) = (variance(28, 28), variance(4, 4));
    eprintln!("relu3_1 spatial variance: object {object:.1}, background {background:.1}");
    assert!(object > 10.0 * background, "relu3_1 spatial variance: object {object}, background {background}");
}
