//! Texture-loss benchmark: VGG16 to relu3_3 forward, and forward + backward to the image, at
//! 128x128 and 256x256; the random conv bank likewise; the NNFM nearest-neighbour search
//! (naive double loop against blocked GEMM); the whole NNFM loss + gradient.
//!
//!   ICEG_SHARED_DATA=/work/shared/data cargo run --release -j 2 --example bench_vgg -- [--reps 5] [--sizes 128,256]
//!
//! Weights: `$ICEG_SHARED_DATA/../models/vgg16_hed.safetensors`. Image: lego r_0 composited on
//! white (a stand-in pattern when the data folder is absent); texture: the same view, flipped.
//! Every figure is the minimum (and median) over `--reps` runs: the machine is shared.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use iceg_nodes::artifact::Image;
use iceg_nodes::imaging::resample::resize;
use iceg_nodes::vision::conv::{Conv3x3, Tensor, backward_weights, conv3x3_relu, conv3x3_relu_backward};
use iceg_nodes::vision::nn_search::{nearest_gemm, nearest_naive};
use iceg_nodes::vision::nnfm::{NnfmTarget, nnfm_loss_grad};
use iceg_nodes::vision::random_bank::random_bank;
use iceg_nodes::vision::texture_net::{TextureNet, vgg16_texture_net};

fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
}

fn data_dir() -> PathBuf {
    std::env::var_os("ICEG_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/work/shared/data"))
}

/// (min, median) milliseconds of `reps` runs of `f`.
fn time(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (ms[0], ms[ms.len() / 2])
}

fn view(size: u32) -> Image {
    let path = data_dir().join("lego/train/r_0.png");
    let rgb = match iceg_nodes::imaging::io::read_image(&path) {
        Ok(v) if v.channels == 4 => {
            let data = v.data.chunks_exact(4).flat_map(|p| (0..3).map(move |c| p[c] * p[3] + 1.0 - p[3])).collect();
            Image { width: v.width, height: v.height, channels: 3, data }
        }
        _ => {
            eprintln!("({} not readable: a stand-in pattern)", path.display());
            let mut img = Image::new(size, size, 3);
            img.data.iter_mut().enumerate().for_each(|(i, v)| *v = ((i * 2_654_435_761) % 997) as f32 / 997.0);
            img
        }
    };
    resize(&rgb, size, size, image::imageops::FilterType::Triangle).expect("resize")
}

fn flipped(img: &Image) -> Image {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut out = img.clone();
    for y in 0..h {
        for x in 0..w {
            let (s, d) = ((y * w + x) * 3, ((h - 1 - y) * w + (w - 1 - x)) * 3);
            out.data[d..d + 3].copy_from_slice(&img.data[s..s + 3]);
        }
    }
    out
}

fn bench_net(net: &dyn TextureNet, name: &str, sizes: &[u32], reps: usize) -> Result<()> {
    for &size in sizes {
        let img = view(size);
        let (f_min, f_med) = time(reps, || {
            net.features(&img).unwrap();
        });
        let (fb_min, fb_med) = time(reps, || {
            let feats = net.features(&img).unwrap();
            let ones: Vec<Tensor> =
                feats.layers.iter().map(|t| Tensor { data: vec![1.0; t.data.len()], ..t.clone() }).collect();
            net.backward(&feats, &ones).unwrap();
        });
        let texture = flipped(&img);
        let target = NnfmTarget::new(net, &texture)?;
        let (n_min, n_med) = time(reps, || {
            nnfm_loss_grad(net, &target, &img, None).unwrap();
        });
        println!(
            "{name} {size}x{size}: forward {f_min:.1} ms (median {f_med:.1}), forward+backward {fb_min:.1} ms (median {fb_med:.1}), NNFM loss+grad {n_min:.1} ms (median {n_med:.1})"
        );
    }
    Ok(())
}

fn unit_rows(t: &Tensor) -> Vec<f32> {
    let hw = t.height * t.width;
    let mut rows = vec![0.0f32; hw * t.channels];
    for p in 0..hw {
        let row = &mut rows[p * t.channels..(p + 1) * t.channels];
        for (c, r) in row.iter_mut().enumerate() {
            *r = t.data[c * hw + p];
        }
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        row.iter_mut().for_each(|v| *v /= norm);
    }
    rows
}

fn main() -> Result<()> {
    let reps: usize = arg("--reps", "5").parse().context("--reps")?;
    let sizes: Vec<u32> =
        arg("--sizes", "128,256").split(',').map(|s| s.parse().context("--sizes")).collect::<Result<_>>()?;
    println!("rayon threads: {}", rayon::current_num_threads());
    // Single layers, the shapes /tmp's candle probe timed (docs/texture.md): conv+ReLU forward,
    // and forward + backward to the input.
    for (cin, cout, side) in [(64usize, 64usize, 128usize), (128, 256, 64), (256, 256, 64)] {
        let val = |i: usize| ((i * 2_654_435_761) % 1000) as f32 / 500.0 - 1.0;
        let conv = Conv3x3 {
            name: "probe",
            inputs: cin,
            outputs: cout,
            weight: (0..cout * cin * 9).map(|i| val(i) * 0.05).collect(),
            bias: vec![0.0; cout],
            pool: false,
        };
        let x = Tensor { channels: cin, height: side, width: side, data: (0..cin * side * side).map(val).collect() };
        let (f, _) = time(reps, || {
            conv3x3_relu(&x, &conv);
        });
        let (fb, _) = time(reps, || {
            let y = conv3x3_relu(&x, &conv);
            let dy = Tensor { data: vec![1.0; y.data.len()], ..y.clone() };
            conv3x3_relu_backward(&y, &dy, &conv, &backward_weights(&conv));
        });
        println!("conv3x3 {cin}->{cout} at {side}x{side}: forward {f:.1} ms, forward+backward {fb:.1} ms");
    }
    let weights = data_dir().join("../models/vgg16_hed.safetensors");
    let vgg = vgg16_texture_net(&weights)?;
    bench_net(&vgg, "VGG16 relu3_3", &sizes, reps)?;
    bench_net(&random_bank(0), "random bank", &sizes, reps)?;

    // NN search on real relu3_1 features: render cells x texture cells, 256 channels.
    for &size in &sizes {
        let img = view(size);
        let (q, t) = (vgg.features(&img)?, vgg.features(&flipped(&img))?);
        let (q, t) = (unit_rows(&q.layers[0]), unit_rows(&t.layers[0]));
        let c = 256;
        let (n, m) = (q.len() / c, t.len() / c);
        let (g_min, g_med) = time(reps, || {
            nearest_gemm(&q, &t, c);
        });
        let (v_min, v_med) = time(reps.min(3), || {
            nearest_naive(&q, &t, c);
        });
        // Choices may differ between equally near targets (flat background), so compare similarities.
        let worst = nearest_gemm(&q, &t, c)
            .iter()
            .zip(nearest_naive(&q, &t, c))
            .map(|(a, b)| (a.1 - b.1).abs())
            .fold(0.0f32, f32::max);
        println!(
            "NN search {n} x {m} x {c} ({size}x{size} render and texture): naive {v_min:.1} ms (median {v_med:.1}), GEMM {g_min:.1} ms (median {g_med:.1}), max |similarity difference| {worst:.1e}"
        );
    }
    Ok(())
}
