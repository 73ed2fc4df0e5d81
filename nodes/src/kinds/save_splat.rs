use anyhow::{Context, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::OutputPath;
use crate::splat::{self, Gaussians, SplatFormat};

/// Params of `save_splat`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveSplatParams {
    /// File to write, relative to the graph file; folders are created.
    pub path: OutputPath,
    /// Format to write: `ply` (INRIA, lossless), `splat` (antimatter15, SH degree 0 and 8-bit),
    /// or `spz` (Niantic v3, quantised). Default: from the path's extension.
    #[serde(default)]
    pub format: Option<SplatFormat>,
}

pub struct SaveSplat;

impl SaveSplat {
    fn format(p: &SaveSplatParams) -> Result<SplatFormat> {
        match p.format {
            Some(f) => Ok(f),
            None => splat::io::format_for_path(&p.path.0),
        }
    }
}

impl Node for SaveSplat {
    type Params = SaveSplatParams;
    const NAME: &'static str = "save_splat";
    const DOC: &'static str = "Write a Splat to an INRIA .ply (lossless float32), antimatter15 .splat or Niantic .spz \
file, by `format` or the path's extension; atomically (temp file, then rename).";

    fn inputs() -> Vec<Port> {
        vec![Port::required("splat", ArtifactType::Splat, "Gaussians to write")]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn check(p: &SaveSplatParams) -> Result<(), (String, String)> {
        let format = Self::format(p).map_err(|e| ("path".to_string(), e.to_string()))?;
        if !format.can_write() {
            let field = if p.format.is_some() { "format" } else { "path" };
            return Err((
                field.into(),
                format!("writing {} is not supported; use ply, splat or spz", format.description()),
            ));
        }
        Ok(())
    }
    fn run(p: &SaveSplatParams, inputs: &Inputs, _: &RunContext) -> Result<Outputs> {
        let g = inputs.get::<Gaussians>("splat")?;
        let format = Self::format(p)?;
        splat::write(&p.path.0, g, format).with_context(|| format!("save_splat to {}", p.path.0.display()))?;
        Ok(Outputs::new())
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Write a splat as Niantic's compressed .spz.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "save": (kind: "save_splat", inputs: { "splat": "scene.splat" }, params: (path: "out/blobs.spz")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::NoProgress;

    fn params(path: &str, format: Option<SplatFormat>) -> SaveSplatParams {
        SaveSplatParams { path: OutputPath(path.into()), format }
    }

    #[test]
    fn format_comes_from_param_or_extension() {
        assert!(SaveSplat::check(&params("a.ply", None)).is_ok());
        assert!(SaveSplat::check(&params("a.bin", Some(SplatFormat::Spz))).is_ok());
        assert_eq!(SaveSplat::check(&params("a.bin", None)).unwrap_err().0, "path");
        assert_eq!(SaveSplat::check(&params("a.compressed.ply", None)).unwrap_err().0, "path");
        assert_eq!(SaveSplat::check(&params("a.ply", Some(SplatFormat::CompressedPly))).unwrap_err().0, "format");
    }

    #[test]
    fn writes_the_requested_format() {
        let dir = tempfile::tempdir().unwrap();
        let g = Gaussians {
            sh_degree: 0,
            means: vec![[1.0, 2.0, 3.0]],
            log_scales: vec![[-2.0; 3]],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]],
            opacity_logits: vec![0.5],
            sh: vec![0.1, 0.2, 0.3],
        };
        let mut inputs = Inputs::default();
        inputs.insert("splat", std::sync::Arc::new(crate::Artifact::Splat(g)));
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let path = dir.path().join("sub/out.bin");
        let p = SaveSplatParams { path: OutputPath(path.clone()), format: Some(SplatFormat::Splat) };
        SaveSplat::run(&p, &inputs, &ctx).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 32);
    }
}
