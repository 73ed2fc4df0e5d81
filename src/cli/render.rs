//! `iceg render SPLAT --cameras PATH --out DIR [--npy] [--background R,G,B] [--sh-degree N]`:
//! `[--backend cpu|gpu|auto]`: one PNG (and optionally one float32 .npy) per camera of a dataset.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use clap::Args;
use iceg_nodes::artifact::Image;
use iceg_nodes::atomic_file::write_atomic;
use iceg_nodes::camera::{DatasetOptions, open_dataset};
use iceg_nodes::imaging::io::write_image;
use iceg_nodes::kinds::render_views::render_view;
use iceg_nodes::raster::RenderSettings;
use iceg_nodes::raster::backend::Backend;
use iceg_nodes::splat;

#[derive(Args)]
pub struct RenderArgs {
    /// Splat file (.ply, compressed .ply, .splat, .spz or .ksplat).
    pub splat: PathBuf,
    /// Cameras: a transforms.json (or its folder) or a COLMAP dataset folder.
    #[arg(long)]
    pub cameras: PathBuf,
    /// Output folder; one <frame>.png per camera (frame = image file stem, else index).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write <frame>.npy: float32 H x W x 3, unclamped.
    #[arg(long)]
    pub npy: bool,
    /// Background colour as R,G,B floats in 0..1.
    #[arg(long, value_parser = parse_rgb, default_value = "0,0,0")]
    pub background: [f32; 3],
    /// Highest SH degree to evaluate (0 to 3); default: all the splat has.
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=3))]
    pub sh_degree: Option<u32>,
    /// Rasteriser: cpu, gpu, or auto (a GPU when one exists that is not a software one).
    #[arg(long, default_value = "auto", value_parser = super::backend_flag)]
    pub backend: Backend,
}

fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("\"{s}\" is not R,G,B (three comma-separated numbers)"));
    }
    let mut rgb = [0.0; 3];
    for (v, p) in rgb.iter_mut().zip(&parts) {
        *v = p.parse::<f32>().map_err(|_| format!("\"{p}\" is not a number"))?;
        if !(0.0..=1.0).contains(v) {
            return Err(format!("{p} is outside 0..1"));
        }
    }
    Ok(rgb)
}

pub fn run(args: RenderArgs) -> i32 {
    match render(&args) {
        Ok(n) => {
            eprintln!("rendered {n} views to {}", args.out.display());
            0
        }
        Err(e) => {
            super::report(&e);
            1
        }
    }
}

/// A frame name safe as a file name.
fn file_stem(name: &str, index: usize) -> String {
    let clean: String = name.chars().map(|c| if c == '/' || c == '\\' || c.is_control() { '_' } else { c }).collect();
    if clean.is_empty() || clean == "." || clean == ".." { index.to_string() } else { clean }
}

fn render(args: &RenderArgs) -> Result<usize> {
    let (g, _) = splat::read(&args.splat)?;
    let opts = DatasetOptions { load_images: false, ..Default::default() };
    let dataset = open_dataset(&args.cameras, &opts)
        .with_context(|| format!("cannot load cameras from {}", args.cameras.display()))?;
    let views = dataset.views;
    ensure!(!views.is_empty(), "{} has no cameras", args.cameras.display());
    let stems: Vec<String> = views.iter().enumerate().map(|(k, v)| file_stem(&v.name, k)).collect();
    let exts: &[&str] = if args.npy { &["png", "npy"] } else { &["png"] };
    let outputs: Vec<PathBuf> =
        stems.iter().flat_map(|s| exts.iter().map(move |e| args.out.join(format!("{s}.{e}")))).collect();
    let mut inputs = dataset.files;
    inputs.push(args.splat.clone());
    super::refuse_overwrite("--out", outputs.iter().map(PathBuf::as_path), &inputs)?;
    // Before the folder exists: a missing GPU leaves nothing behind.
    let raster = args.backend.rasterizer()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create folder {}", args.out.display()))?;
    let settings = RenderSettings { background: args.background.map(f64::from), active_sh_degree: args.sh_degree };
    for (view, stem) in views.iter().zip(&stems) {
        let img = render_view(&raster, &g, view, &settings)?;
        write_image(&img, &args.out.join(format!("{stem}.png")), false)?;
        if args.npy {
            write_npy(&img, &args.out.join(format!("{stem}.npy")))?;
        }
    }
    Ok(views.len())
}

/// NumPy .npy v1.0, little-endian float32, C order, shape (H, W, C).
pub fn write_npy(img: &Image, path: &Path) -> Result<()> {
    let dict = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}, {}), }}",
        img.height, img.width, img.channels
    );
    // Magic (6) + version (2) + length (2) + dict + newline, padded to a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    let header = format!("{dict}{}\n", " ".repeat(unpadded.next_multiple_of(64) - unpadded));
    write_atomic(path, |w: &mut dyn Write| {
        w.write_all(b"\x93NUMPY\x01\x00")?;
        w.write_all(&(header.len() as u16).to_le_bytes())?;
        w.write_all(header.as_bytes())?;
        let mut bytes = Vec::with_capacity(img.data.len() * 4);
        for v in &img.data {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&bytes)?;
        Ok(())
    })
}
