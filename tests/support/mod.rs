//! Helpers for the binary-level tests: temp project folders with generated
//! PNGs and graph files, running `iceg`, reading its `--json` stream.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn iceg() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iceg"))
}

pub struct Project {
    pub dir: tempfile::TempDir,
}

impl Project {
    pub fn new() -> Project {
        Project { dir: tempfile::tempdir().unwrap() }
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    pub fn write(&self, rel: &str, text: &str) -> PathBuf {
        let p = self.path(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    pub fn png(&self, rel: &str, size: u32, seed: u8) -> PathBuf {
        let p = self.path(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        write_png(&p, size, seed);
        p
    }

    pub fn read(&self, rel: &str) -> Vec<u8> {
        std::fs::read(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }

    /// `iceg <args>` in the project folder.
    pub fn iceg(&self, args: &[&str]) -> Output {
        iceg().current_dir(self.dir.path()).args(args).output().unwrap()
    }

    /// `iceg run <graph> --json <extra>`, parsed.
    pub fn run_json(&self, graph: &str, extra: &[&str]) -> RunResult {
        let mut args = vec!["run", graph, "--json"];
        args.extend_from_slice(extra);
        RunResult::from(self.iceg(&args))
    }
}

pub fn write_png(path: &Path, size: u32, seed: u8) {
    let img = image::RgbImage::from_fn(size, size, |x, y| {
        image::Rgb([(x * 255 / size.max(1)) as u8, (y * 255 / size.max(1)) as u8, seed.wrapping_add((x ^ y) as u8)])
    });
    img.save(path).unwrap();
}

pub struct RunResult {
    pub code: i32,
    pub events: Vec<serde_json::Value>,
    pub stderr: String,
}

impl RunResult {
    pub fn from(out: Output) -> RunResult {
        let stdout = String::from_utf8(out.stdout).unwrap();
        let events = stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("stdout line is not JSON ({e}): {l:?}")))
            .collect();
        RunResult { code: out.status.code().unwrap_or(-1), events, stderr: String::from_utf8_lossy(&out.stderr).into() }
    }

    /// Sorted ids of node events with this status.
    pub fn nodes(&self, status: &str) -> Vec<String> {
        let mut ids: Vec<String> = self
            .events
            .iter()
            .filter(|e| e["event"] == "node" && e["status"] == status)
            .map(|e| e["node"].as_str().unwrap().to_string())
            .collect();
        ids.sort();
        ids
    }

    pub fn summary(&self) -> &serde_json::Value {
        self.events.iter().rev().find(|e| e["event"] == "summary").expect("no summary event")
    }

    pub fn node(&self, id: &str) -> &serde_json::Value {
        self.events
            .iter()
            .find(|e| e["event"] == "node" && e["node"] == id)
            .unwrap_or_else(|| panic!("no event for {id}"))
    }

    pub fn ok(self) -> RunResult {
        assert_eq!(self.code, 0, "iceg failed: {}\n{:?}", self.stderr, self.events);
        self
    }
}

/// photo -> small -> tinted -> out, and photo -> thumb -> thumb_out.
pub fn two_branch_graph(small_params: &str) -> String {
    format!(
        r##"// two branches from one photo
(
  params: {{ "color": "#3060ff", "image": "in.png" }},
  nodes: {{
    "photo":  (kind: "load_image", params: (path: "$image")),
    "small":  (kind: "resize", inputs: {{ "image": "photo.image" }}, params: ({small_params})),
    "tinted": (kind: "hsv_recolor", inputs: {{ "image": "small.image" }}, params: (color: "$color")),
    "out":    (kind: "save_image", inputs: {{ "image": "tinted.image" }}, params: (path: "out/tinted.png")),
    "thumb":  (kind: "resize", inputs: {{ "image": "photo.image" }}, params: (width: 3, filter: nearest)),
    "thumb_out": (kind: "save_image", inputs: {{ "image": "thumb.image" }}, params: (path: "out/thumb.png")),
  }},
)
"##
    )
}

pub const ALL_SIX: [&str; 6] = ["out", "photo", "small", "thumb", "thumb_out", "tinted"];

/// The real-data folder (`../shared/data`, or `ICEG_SHARED_DATA`) for the `--ignored` checks.
pub fn data_dir() -> PathBuf {
    let dir = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    assert!(dir.is_dir(), "shared data folder {} is missing (set ICEG_SHARED_DATA)", dir.display());
    dir
}
