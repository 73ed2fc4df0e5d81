use std::path::{Path, PathBuf};

use crate::raster::backend::AnyRasterizer;
use anyhow::{Context, Result, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, Image, View};
use crate::atomic_file::write_atomic;
use crate::edit::report::{ReportFiles, contact_sheet, report_html, write_gif};
use crate::imaging::color::Color;
use crate::imaging::io::write_image;
use crate::kinds::render_views::render_view;
use crate::kinds::view_sampler::orbit_around;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::OutputPath;
use crate::raster::RenderSettings;
use crate::splat::{self, Gaussians, SplatFormat};
use glam::DVec3;

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum ExtraFormat {
    /// antimatter15 .splat (SH degree 0, 8-bit colour).
    Splat,
    /// Niantic .spz (v3, quantised).
    Spz,
}

/// Params of `exporter`.
#[derive(Serialize, Deserialize, JsonSchema, Clone, Debug)]
#[serde(deny_unknown_fields)]
pub struct ExporterParams {
    /// The edited splat, an INRIA .ply (lossless; opens in SuperSplat). Folders are created.
    pub out: OutputPath,
    /// Also write these formats beside `out` (same stem).
    #[serde(default)]
    pub formats: Vec<ExtraFormat>,
    /// Folder of the report (renders, contact sheet, GIF, metrics.json, report.html). Default: a
    /// folder beside `out` named after its stem. Give it explicitly for the cache to notice when
    /// the report is deleted or changed.
    #[serde(default)]
    pub report_dir: Option<OutputPath>,
    /// Colour behind the renders.
    #[serde(default = "white")]
    pub background: Color,
    /// Held-out views shown on the contact sheet (evenly spread over them).
    #[schemars(range(min = 1, max = 100))]
    #[serde(default = "six")]
    pub sheet_rows: usize,
    /// Frames of the turntable GIF.
    #[schemars(range(min = 1, max = 360))]
    #[serde(default = "thirty_six")]
    pub turntable_frames: usize,
    /// Width and height of the turntable GIF, pixels.
    #[schemars(range(min = 16, max = 2048))]
    #[serde(default = "two_fifty_six")]
    pub turntable_size: u32,
    /// Elevation of the turntable cameras, degrees.
    #[schemars(range(min = -89.0, max = 89.0))]
    #[serde(default = "twenty_five")]
    pub turntable_elevation: f64,
    /// World up of the turntable; default: the mean up direction of the held-out cameras.
    #[serde(default)]
    pub up: Option<[f64; 3]>,
}

fn white() -> Color {
    Color([1.0; 3])
}
fn six() -> usize {
    6
}
fn thirty_six() -> usize {
    36
}
fn two_fifty_six() -> u32 {
    256
}
fn twenty_five() -> f64 {
    25.0
}

pub struct Exporter;

/// Where the report goes when `report_dir` is not given: `<out folder>/<out stem>/`.
pub fn default_report_dir(out: &Path) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_os_string()).unwrap_or_else(|| "report".into());
    out.with_file_name(stem)
}

/// Every file the exporter writes for these params and held-out view names.
pub fn written_files(p: &ExporterParams, view_names: &[String]) -> Vec<PathBuf> {
    let dir = report_dir(p);
    let mut files = vec![p.out.0.clone()];
    files.extend(p.formats.iter().map(|f| extra_path(&p.out.0, *f)));
    for n in view_names {
        files.push(dir.join("before").join(format!("{}.png", file_stem(n))));
        files.push(dir.join("after").join(format!("{}.png", file_stem(n))));
    }
    files.extend(["contact_sheet.png", "turntable.gif", "metrics.json", "report.html"].map(|f| dir.join(f)));
    files
}

fn report_dir(p: &ExporterParams) -> PathBuf {
    p.report_dir.as_ref().map_or_else(|| default_report_dir(&p.out.0), |d| d.0.clone())
}

fn extra_path(out: &Path, f: ExtraFormat) -> PathBuf {
    out.with_extension(match f {
        ExtraFormat::Splat => "splat",
        ExtraFormat::Spz => "spz",
    })
}

/// A view name as a file name (no separators, nothing hidden).
fn file_stem(name: &str) -> String {
    let s: String = name.chars().map(|c| if c.is_alphanumeric() || matches!(c, '-' | '_') { c } else { '_' }).collect();
    if s.is_empty() { "view".into() } else { s }
}

/// The mean up direction (-y axis of OpenCV cameras) of `views`, if they agree on one.
fn mean_up(views: &[View]) -> Option<[f64; 3]> {
    let sum: DVec3 = views.iter().map(|v| -DVec3::from_array(v.camera.rotation[1])).sum();
    crate::geometry::unit(sum).map(|u| u.to_array())
}

impl Node for Exporter {
    type Params = ExporterParams;
    const NAME: &'static str = "exporter";
    const VERSION: u32 = 1;
    const DOC: &'static str = "Write the result of an edit: the edited splat as .ply at `out` (plus .splat / .spz \
beside it on request), and a report folder (`report_dir`, default beside `out` named after its stem) with renders \
of every held-out camera before and after (before/, after/), a before|after contact sheet, a turntable GIF of the \
edited splat, metrics.json and a self-contained report.html showing them with the numbers. Every file is written \
to a temp file and renamed.";

    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Export a splat with before/after renders, a contact sheet, a turntable and a report.",
            graph: EXAMPLE_GRAPH,
        }]
    }

    fn inputs() -> Vec<Port> {
        vec![
            Port::required("edited", ArtifactType::Splat, "the edited splat"),
            Port::required("original", ArtifactType::Splat, "the splat before the edit"),
            Port::required("heldout", ArtifactType::ViewSet, "cameras to show before and after"),
            Port::required("metrics", ArtifactType::Json, "the numbers (metrics.metrics)"),
        ]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn check(p: &ExporterParams) -> Result<(), (String, String)> {
        match splat::io::format_for_path(&p.out.0) {
            Ok(SplatFormat::Ply) => {}
            _ => return Err(("out".into(), format!("out {} must be a .ply file", p.out.0.display()))),
        }
        // Ranges come from the schema attributes (checked by the engine), which let NaN through.
        if p.turntable_elevation.is_nan() {
            return Err(("turntable_elevation".into(), "turntable_elevation must be a number, not NaN".into()));
        }
        if p.up.is_some_and(|u| u.iter().all(|v| *v == 0.0) || !u.iter().all(|v| v.is_finite())) {
            return Err(("up".into(), "up must be a finite non-zero vector".into()));
        }
        Ok(())
    }
    fn run(p: &ExporterParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let edited = inputs.get::<Gaussians>("edited")?;
        let original = inputs.get::<Gaussians>("original")?;
        ensure!(!edited.is_empty(), "input 'edited' has zero Gaussians: nothing to export");
        ensure!(!original.is_empty(), "input 'original' has zero Gaussians");
        splat::validate(edited).context("input 'edited' is not a valid splat")?;
        original.check_shapes().context("input 'original' is malformed")?;
        let heldout = inputs.get::<Vec<View>>("heldout")?;
        ensure!(!heldout.is_empty(), "input 'heldout' holds no cameras to show");
        let mut metrics = inputs.get::<serde_json::Value>("metrics")?.clone();
        // Per-node seconds come from the engine (the nodes upstream of this one), so the metrics
        // node's result stays a function of its inputs; this file is the report, not an artifact.
        if let Some(obj) = metrics.as_object_mut() {
            let seconds: serde_json::Map<String, serde_json::Value> =
                ctx.upstream.iter().map(|t| (t.node.clone(), serde_json::json!(t.seconds))).collect();
            obj.insert("seconds".into(), serde_json::Value::Object(seconds));
        }
        let metrics = &metrics;
        let dir = report_dir(p);
        let stems: Vec<String> = heldout.iter().map(|v| file_stem(&v.name)).collect();
        let mut unique = stems.clone();
        unique.sort();
        unique.dedup();
        ensure!(unique.len() == stems.len(), "two held-out views map to the same file name in {}", dir.display());

        let settings = RenderSettings { background: p.background.0.map(f64::from), active_sh_degree: None };
        ctx.progress.set_steps((heldout.len() + p.turntable_frames) as u64);
        let pairs: Vec<(Image, Image)> = heldout
            .par_iter()
            .map(|v| {
                Ok((
                    render_view(&AnyRasterizer::CPU, original, v, &settings)?,
                    render_view(&AnyRasterizer::CPU, edited, v, &settings)?,
                ))
            })
            .collect::<Result<_>>()?;
        ctx.progress.step(heldout.len() as u64, "held-out renders");
        let up = p.up.or_else(|| mean_up(heldout)).unwrap_or([0.0, -1.0, 0.0]);
        let side = p.turntable_size;
        let fov = heldout[0].camera.fov_x().to_degrees().clamp(20.0, 90.0);
        let cams = orbit_around(edited, up, p.turntable_frames, p.turntable_elevation, (side, side), fov)
            .context("turntable cameras")?;
        let frames: Vec<Image> = cams
            .par_iter()
            .map(|c| {
                render_view(
                    &AnyRasterizer::CPU,
                    edited,
                    &View { name: "turntable".into(), camera: c.clone(), image: None, mask: None },
                    &settings,
                )
            })
            .collect::<Result<_>>()?;
        ctx.progress.step((heldout.len() + p.turntable_frames) as u64, "turntable");

        // The report first, the splat last: a splat at `out` means the export finished.
        let mut views = Vec::with_capacity(heldout.len());
        // Every file but `out` (an output-path param the engine tracks already), reported so
        // a deleted or edited report file re-runs the export.
        let mut written = Vec::new();
        for ((v, stem), (before, after)) in heldout.iter().zip(&stems).zip(&pairs) {
            let (b, a) = (format!("before/{stem}.png"), format!("after/{stem}.png"));
            write_image(before, &dir.join(&b), false)?;
            write_image(after, &dir.join(&a), false)?;
            written.extend([dir.join(&b), dir.join(&a)]);
            views.push((v.name.clone(), b, a));
        }
        let rows = p.sheet_rows.min(pairs.len());
        let picked: Vec<(&Image, &Image)> =
            (0..rows).map(|j| ((2 * j + 1) * pairs.len()) / (2 * rows)).map(|i| (&pairs[i].0, &pairs[i].1)).collect();
        write_image(&contact_sheet(&picked)?, &dir.join("contact_sheet.png"), false)?;
        write_atomic(&dir.join("turntable.gif"), |w| write_gif(&frames, 80, w))?;
        write_atomic(&dir.join("metrics.json"), |w| {
            serde_json::to_writer_pretty(&mut *w, metrics)?;
            w.write_all(b"\n")?;
            Ok(())
        })?;
        let splat_link = relative_link(&dir, &p.out.0);
        let files = ReportFiles {
            splat: &splat_link,
            contact_sheet: "contact_sheet.png",
            turntable: "turntable.gif",
            metrics: "metrics.json",
            views: &views,
        };
        let html = report_html(metrics, &files);
        write_atomic(&dir.join("report.html"), |w| Ok(w.write_all(html.as_bytes())?))?;
        written.extend(["contact_sheet.png", "turntable.gif", "metrics.json", "report.html"].map(|f| dir.join(f)));
        for f in &p.formats {
            let format = match f {
                ExtraFormat::Splat => SplatFormat::Splat,
                ExtraFormat::Spz => SplatFormat::Spz,
            };
            let path = extra_path(&p.out.0, *f);
            splat::write(&path, edited, format)?;
            written.push(path);
        }
        splat::write(&p.out.0, edited, SplatFormat::Ply)?;
        ctx.progress.log(&format!("wrote {} and the report in {}", p.out.0.display(), dir.display()));
        Ok(written.into_iter().fold(Outputs::new(), Outputs::wrote))
    }
}

/// `target` as a link from `dir`: its file name when it sits in the folder above (the default
/// layout), else the absolute path.
fn relative_link(dir: &Path, target: &Path) -> String {
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if dir.parent() == target.parent() {
        format!("../{name}")
    } else if target.parent() == Some(dir) {
        name
    } else {
        std::path::absolute(target).unwrap_or_else(|_| target.to_path_buf()).display().to_string()
    }
}

/// The kind's example graph (run by tests/node_examples.rs). A short
/// colour fine-tune stands in for the edit; graphs/demo.ron feeds the real metrics.
pub const EXAMPLE_GRAPH: &str = r#"(
  nodes: {
    "scene":  (kind: "demo_scene", params: (views: 12, width: 64, height: 48)),
    "sample": (kind: "view_sampler", inputs: { "splat": "scene.splat", "views": "scene.views" }),
    "tune":   (kind: "train", inputs: { "splat": "scene.splat", "views": "sample.views" },
               params: (iters: 10, freeze_geometry: true)),
    "export": (kind: "exporter",
               inputs: { "edited": "tune.splat", "original": "scene.splat", "heldout": "sample.heldout",
                         "metrics": "tune.metrics" },
               params: (out: "out/edited.ply", report_dir: "out/edited", turntable_frames: 8,
                        turntable_size: 64)),
  },
)"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Artifact;
    use crate::edit::demo_scene::{DemoOptions, build};
    use crate::node::NoProgress;
    use std::sync::Arc;

    fn params(out: PathBuf) -> ExporterParams {
        let mut p: ExporterParams =
            serde_json::from_value(serde_json::json!({"out": out, "turntable_frames": 4, "turntable_size": 32}))
                .unwrap();
        p.formats = vec![ExtraFormat::Spz, ExtraFormat::Splat];
        p
    }

    fn run(p: &ExporterParams, edited: Gaussians) -> Result<Vec<View>> {
        let s = build(&DemoOptions { views: 3, width: 32, height: 24, style_width: 16, style_height: 16, seed: 0 })?;
        let dir = tempfile::tempdir().unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let mut inputs = Inputs::default();
        inputs.insert("edited", Arc::new(Artifact::Splat(edited)));
        inputs.insert("original", Arc::new(Artifact::Splat(s.splat)));
        inputs.insert("heldout", Arc::new(Artifact::ViewSet(s.views.clone())));
        inputs.insert("metrics", Arc::new(Artifact::Json(serde_json::json!({"region_iou": 0.5, "seconds": {}}))));
        Exporter::run(p, &inputs, &ctx)?;
        Ok(s.views)
    }

    fn demo_splat() -> Gaussians {
        build(&DemoOptions { views: 1, width: 16, height: 16, style_width: 16, style_height: 16, seed: 0 })
            .unwrap()
            .splat
    }

    #[test]
    fn writes_the_splat_and_every_report_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("result/edited.ply");
        let p = params(out.clone());
        let g = demo_splat();
        let views = run(&p, g.clone()).unwrap();
        let names: Vec<String> = views.iter().map(|v| v.name.clone()).collect();
        let files = written_files(&p, &names);
        assert_eq!(files.len(), 3 + 2 * views.len() + 4);
        for f in &files {
            assert!(f.is_file(), "{} was written", f.display());
        }
        let report = dir.path().join("result/edited");
        assert!(files.iter().filter(|f| *f != &out && f.extension() != Some("splat".as_ref())).count() > 0);
        assert_eq!(crate::splat::read(&out).unwrap().0, g);
        let metrics: serde_json::Value =
            serde_json::from_slice(&std::fs::read(report.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(metrics["region_iou"], 0.5);
        let html = std::fs::read_to_string(report.join("report.html")).unwrap();
        assert!(html.contains("href=\"../edited.ply\"") && html.contains("before/view_000.png"));
        let gif = image::open(report.join("turntable.gif")).unwrap();
        assert_eq!((gif.width(), gif.height()), (32, 32));
        let sheet = image::open(report.join("contact_sheet.png")).unwrap();
        assert_eq!(sheet.width(), 2 * 32 + 3 * 4);
        // Nothing else, and no temp files left behind.
        let count = walk(dir.path());
        assert_eq!(count, files.len());
    }

    fn walk(d: &Path) -> usize {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| {
                let p = e.unwrap().path();
                if p.is_dir() { walk(&p) } else { 1 }
            })
            .sum()
    }

    #[test]
    fn a_bad_output_folder_and_an_empty_splat_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, b"x").unwrap();
        let err = format!("{:#}", run(&params(blocker.join("edited.ply")), demo_splat()).unwrap_err());
        assert!(err.contains("file"), "{err}");
        assert!(!blocker.join("edited.ply").exists());
        let err = run(&params(dir.path().join("e.ply")), Gaussians::default()).unwrap_err().to_string();
        assert!(err.contains("zero Gaussians"), "{err}");
        assert!(!dir.path().join("e.ply").exists() && !dir.path().join("e").exists());
        assert_eq!(Exporter::check(&params(dir.path().join("e.spz"))).unwrap_err().0, "out");
    }
}
