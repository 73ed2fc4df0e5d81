//! `iceg info FILE [--json]`: what a splat file holds.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;
use iceg_nodes::splat::{self, Gaussians, SplatFormat};
use serde_json::json;

#[derive(Args)]
pub struct InfoArgs {
    /// Splat file (.ply, compressed .ply, .splat, .spz or .ksplat; detected from its contents).
    pub file: PathBuf,
    /// Print one JSON object (keys: file, format, count, sh_degree, bounds, opacity, max_scale).
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: InfoArgs) -> i32 {
    match describe(&args.file) {
        Ok(v) => {
            if args.json {
                println!("{v}");
            } else {
                print!("{}", human(&v));
            }
            0
        }
        Err(e) => {
            super::report(&e);
            1
        }
    }
}

/// The facts `iceg info` prints, as JSON.
pub fn describe(path: &Path) -> Result<serde_json::Value> {
    let (g, format) = splat::read(path)?;
    Ok(summary(path, &g, format))
}

fn summary(path: &Path, g: &Gaussians, format: SplatFormat) -> serde_json::Value {
    let bounds = g.bounds().map(|b| json!({ "min": b.min, "max": b.max }));
    let stats = g.stats();
    json!({
        "file": path.display().to_string(),
        "format": format.name(),
        "format_description": format.description(),
        "count": g.len(),
        "sh_degree": g.sh_degree,
        "bounds": bounds,
        "opacity": stats.map(|s| s.opacity),
        "max_scale": stats.map(|s| s.max_scale),
    })
}

fn human(v: &serde_json::Value) -> String {
    let mut out = String::new();
    let line = |out: &mut String, k: &str, val: String| out.push_str(&format!("{k:<11} {val}\n"));
    line(&mut out, "file", v["file"].as_str().unwrap_or("").to_string());
    line(
        &mut out,
        "format",
        format!("{} ({})", v["format_description"].as_str().unwrap_or(""), v["format"].as_str().unwrap_or("")),
    );
    line(&mut out, "gaussians", v["count"].to_string());
    line(&mut out, "sh degree", v["sh_degree"].to_string());
    let vec3 = |x: &serde_json::Value| -> String {
        let parts: Vec<String> =
            x.as_array().into_iter().flatten().map(|c| format!("{:.4}", c.as_f64().unwrap_or(f64::NAN))).collect();
        format!("({})", parts.join(", "))
    };
    if !v["bounds"].is_null() {
        line(&mut out, "bounds min", vec3(&v["bounds"]["min"]));
        line(&mut out, "bounds max", vec3(&v["bounds"]["max"]));
    }
    let range = |r: &serde_json::Value| -> String {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        format!("min {:.4}  mean {:.4}  max {:.4}", f("min"), f("mean"), f("max"))
    };
    if !v["opacity"].is_null() {
        line(&mut out, "opacity", range(&v["opacity"]));
        line(&mut out, "max scale", range(&v["max_scale"]));
    }
    out
}
