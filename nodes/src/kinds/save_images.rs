use anyhow::{Result, ensure};
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifact::{ArtifactType, NamedImage};
use crate::imaging::io::write_image;
use crate::node::{Example, Inputs, Node, Outputs, Port, RunContext};
use crate::params::OutputPath;

#[derive(Serialize, Deserialize, JsonSchema, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum ImageFileFormat {
    Png,
    Jpg,
}

/// Params of `save_images`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveImagesParams {
    /// Folder to write into (created if missing), relative to the graph file.
    /// Each image becomes `<name>.<format>`; other files there are left alone.
    pub dir: OutputPath,
    /// File format of every image.
    #[serde(default = "png")]
    pub format: ImageFileFormat,
    /// Write 16-bit PNGs instead of 8-bit.
    #[serde(default)]
    pub sixteen_bit: bool,
}

fn png() -> ImageFileFormat {
    ImageFileFormat::Png
}

pub struct SaveImages;

/// An image name as a file name: path separators and other awkward characters become '_'.
fn file_stem(name: &str) -> String {
    let stem: String =
        name.chars().map(|c| if c.is_alphanumeric() || matches!(c, '-' | '_' | '.') { c } else { '_' }).collect();
    match stem.trim_matches('.') {
        "" => "image".to_string(),
        s => s.to_string(),
    }
}

impl Node for SaveImages {
    type Params = SaveImagesParams;
    const NAME: &'static str = "save_images";
    const DOC: &'static str = "Write every image of an ImageSet (e.g. rendered views) into a folder, \
one file per image named after it; each file is written atomically.";

    fn inputs() -> Vec<Port> {
        vec![Port::required("images", ArtifactType::ImageSet, "images to write")]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn check(p: &SaveImagesParams) -> Result<(), (String, String)> {
        if p.sixteen_bit && p.format == ImageFileFormat::Jpg {
            return Err(("sixteen_bit".into(), "16-bit output needs format png".into()));
        }
        Ok(())
    }
    fn run(p: &SaveImagesParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let images = inputs.get::<Vec<NamedImage>>("images")?;
        let ext = match p.format {
            ImageFileFormat::Png => "png",
            ImageFileFormat::Jpg => "jpg",
        };
        let paths: Vec<_> = images.iter().map(|n| p.dir.0.join(format!("{}.{ext}", file_stem(&n.name)))).collect();
        let mut unique = paths.clone();
        unique.sort();
        unique.dedup();
        ensure!(
            unique.len() == paths.len(),
            "two images of the set map to the same file name in {}",
            p.dir.0.display()
        );
        ctx.progress.set_steps(images.len() as u64);
        let done = std::sync::atomic::AtomicU64::new(0);
        images.par_iter().zip(&paths).try_for_each(|(n, path)| {
            write_image(&n.image, path, p.sixteen_bit)?;
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            ctx.progress.step(d, &n.name);
            anyhow::Ok(())
        })?;
        Ok(Outputs::new())
    }
    fn examples() -> Vec<Example> {
        vec![Example {
            description: "Render a splat from three orbit cameras and write one PNG per view.",
            graph: r##"(
  nodes: {
    "scene": (kind: "load_splat", params: (path: "data/blobs.splat")),
    "orbit": (kind: "orbit_views", inputs: { "splat": "scene.splat" }, params: (count: 3, width: 32, height: 32)),
    "render": (kind: "render_views", inputs: { "splat": "scene.splat", "views": "orbit.views" }),
    "save": (kind: "save_images", inputs: { "images": "render.images" }, params: (dir: "out/views")),
  },
)"##,
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::{Artifact, Image};
    use crate::node::NoProgress;

    #[test]
    fn writes_one_file_per_image_with_safe_names() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("views");
        let mut a = Image::new(3, 2, 3);
        a.data[0] = 1.0;
        let set = vec![
            NamedImage { name: "r_0".into(), image: a.clone() },
            NamedImage { name: "../evil/name".into(), image: a },
        ];
        let mut inputs = Inputs::default();
        inputs.insert("images", std::sync::Arc::new(Artifact::ImageSet(set)));
        let p = SaveImagesParams { dir: OutputPath(out.clone()), format: ImageFileFormat::Png, sixteen_bit: false };
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        SaveImages::run(&p, &inputs, &ctx).unwrap();
        let back = crate::imaging::io::read_image(&out.join("r_0.png")).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        assert_eq!(back.data[0], 1.0);
        assert!(out.join("_evil_name.png").exists(), "separators must not escape the folder");
        assert!(!dir.path().join("evil").exists());
    }

    #[test]
    fn colliding_names_are_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let img = Image::new(1, 1, 3);
        let set =
            vec![NamedImage { name: "a/b".into(), image: img.clone() }, NamedImage { name: "a_b".into(), image: img }];
        let mut inputs = Inputs::default();
        inputs.insert("images", std::sync::Arc::new(Artifact::ImageSet(set)));
        let p = SaveImagesParams {
            dir: OutputPath(dir.path().join("o")),
            format: ImageFileFormat::Png,
            sixteen_bit: false,
        };
        let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
        let err = SaveImages::run(&p, &inputs, &ctx).unwrap_err().to_string();
        assert!(err.contains("same file name"), "{err}");
    }
}
