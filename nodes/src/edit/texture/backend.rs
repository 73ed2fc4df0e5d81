//! Texture synthesis backends behind one trait, so a learned one (Texture Reformer's VGG19
//! encoder/decoders, given weights) can stand beside the weight-free quilting.

use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::quilt::{QuiltOptions, Synthesis, quilt};
use super::source::TextureSource;

/// Expands a texture source onto a larger canvas.
pub trait TextureSynth: Send + Sync {
    /// What made the canvas (for logs and reports).
    fn label(&self) -> &str;
    /// A `width` x `height` RGB canvas made from `source`'s texture pixels only, the same
    /// bytes for the same inputs and seed. `origin` may be empty for a backend that does not copy pixels.
    fn synthesize(&self, source: &TextureSource, width: usize, height: usize, seed: u64) -> Result<Synthesis>;
}

/// The backends a graph can name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// Image quilting with minimum-error boundary cuts (Efros & Freeman 2001); no weights.
    #[default]
    Quilting,
}

pub struct Quilting(pub QuiltOptions);

impl TextureSynth for Quilting {
    fn label(&self) -> &str {
        "image quilting (Efros & Freeman 2001), minimum-error boundary cuts"
    }
    fn synthesize(&self, source: &TextureSource, width: usize, height: usize, seed: u64) -> Result<Synthesis> {
        quilt(source, width, height, &QuiltOptions { seed, ..self.0 })
    }
}

pub fn synth(backend: Backend, opts: QuiltOptions) -> Box<dyn TextureSynth> {
    match backend {
        Backend::Quilting => Box::new(Quilting(opts)),
    }
}
