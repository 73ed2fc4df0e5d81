//! Dataset loading speed on the shared real data, plus the image steps alone.
//! `cargo run --release --example bench_datasets [DATA_DIR]` (DATA_DIR defaults to
//! $ICEG_SHARED_DATA, then ../shared/data). Prints the best of a few runs per case.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceg_nodes::artifact::Image;
use iceg_nodes::camera::downscale::{downscale_image, to_rgb};
use iceg_nodes::camera::{DatasetOptions, open_dataset};

fn best_of(runs: usize, mut f: impl FnMut()) -> Duration {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .min()
        .expect("at least one run")
}

fn report(name: &str, d: Duration, extra: &str) {
    println!("{name:<48} {:>9.1} ms  {extra}", d.as_secs_f64() * 1e3);
}

fn bench_load(name: &str, path: &Path, opts: DatasetOptions, runs: usize) {
    let mut views = 0;
    let d = best_of(runs, || views = open_dataset(path, &opts).expect("dataset loads").views.len());
    report(name, d, &format!("{views} views, {:.1} ms/view", d.as_secs_f64() * 1e3 / views as f64));
}

fn main() {
    let data = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("ICEG_SHARED_DATA").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    assert!(data.is_dir(), "data folder {} not found", data.display());
    println!("threads: {}", rayon::current_num_threads());

    let lego = data.join("lego");
    let fox = data.join("fox/transforms_present.json");
    let cams = DatasetOptions { load_images: false, ..Default::default() };
    bench_load("lego cameras only (reads 25 PNG headers)", &lego, cams.clone(), 5);
    bench_load("lego 800x800 RGBA, downscale 1", &lego, DatasetOptions::default(), 3);
    bench_load("lego 800x800 RGBA, downscale 2", &lego, DatasetOptions { downscale: 2, ..Default::default() }, 3);
    bench_load("fox cameras only (w, h in the json)", &fox, cams, 5);
    bench_load("fox 1080x1920 JPEG, downscale 4", &fox, DatasetOptions { downscale: 4, ..Default::default() }, 3);

    let mut rgba = Image::new(1920, 1080, 4);
    for (i, v) in rgba.data.iter_mut().enumerate() {
        *v = (i % 251) as f32 / 250.0;
    }
    let d = best_of(10, || drop(to_rgb(rgba.clone(), [1.0, 1.0, 1.0])));
    report(
        "clone + composite 1920x1080 RGBA -> RGB",
        d,
        &format!("{:.0} Mpx/s", 1920.0 * 1080.0 / d.as_secs_f64() / 1e6),
    );
    let rgb = to_rgb(rgba.clone(), [1.0, 1.0, 1.0]);
    for f in [2, 4, 8] {
        let d = best_of(10, || drop(downscale_image(&rgb, f).expect("downscale")));
        let name = format!("box downscale 1920x1080 RGB by {f}");
        report(&name, d, &format!("{:.0} Mpx/s in", 1920.0 * 1080.0 / d.as_secs_f64() / 1e6));
    }
}
