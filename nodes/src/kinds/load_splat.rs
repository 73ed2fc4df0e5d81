use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactType;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::InputPath;
use crate::splat;

/// Params of `load_splat`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LoadSplatParams {
    /// Splat file to read, relative to the graph file: INRIA .ply, PlayCanvas compressed .ply,
    /// antimatter15 .splat or Niantic .spz (detected from the contents).
    pub path: InputPath,
}

pub struct LoadSplat;

impl Node for LoadSplat {
    type Params = LoadSplatParams;
    const NAME: &'static str = "load_splat";
    const DOC: &'static str = "Read a Gaussian splat file (INRIA .ply, compressed .ply, .splat, .spz or .ksplat, \
detected from its contents) into a Splat of raw INRIA parameters. Malformed files and non-finite or absurd values are errors.";

    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("splat", ArtifactType::Splat, "the Gaussians, SH degree as stored")]
    }
    fn run(p: &LoadSplatParams, _: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let (g, format) = splat::read(&p.path.0)?;
        ctx.progress.log(&format!("{} Gaussians, SH degree {}, {}", g.len(), g.sh_degree, format.description()));
        Ok(Outputs::new().with("splat", g))
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Read a .splat file and write it as a .ply.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "save": (kind: "save_splat", inputs: { "splat": "scene.splat" }, params: (path: "out/blobs.ply")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::NoProgress;
    use crate::splat::{Gaussians, SplatFormat};

    #[test]
    fn loads_what_save_wrote_and_names_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let g = Gaussians {
            sh_degree: 0,
            means: vec![[1.0, 2.0, 3.0]],
            log_scales: vec![[-2.0; 3]],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]],
            opacity_logits: vec![0.5],
            sh: vec![0.1, 0.2, 0.3],
        };
        let path = dir.path().join("a.ply");
        splat::write(&path, &g, SplatFormat::Ply).unwrap();
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let out = LoadSplat::run(&LoadSplatParams { path: InputPath(path) }, &Inputs::default(), &ctx).unwrap();
        assert_eq!(out.map["splat"], crate::Artifact::Splat(g));

        let bad = dir.path().join("bad.spz");
        std::fs::write(&bad, b"NGSP nonsense").unwrap();
        let err = LoadSplat::run(&LoadSplatParams { path: InputPath(bad) }, &Inputs::default(), &ctx).unwrap_err();
        assert!(format!("{err:#}").contains("bad.spz"), "{err:#}");
    }
}
