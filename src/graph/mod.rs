//! Graph files: RON syntax with spans, validation with diagnostics, subgraph
//! flattening. The result is a [`model::FlatGraph`] the executor runs.
//! The file format is documented in `docs/graph-format.md`.

mod doc;
mod error;
mod load;
pub mod model;
mod overwrite;
pub use overwrite::normalise;
mod params;
pub mod ron;
pub mod schema;
mod source;

use std::path::Path;

pub use error::{Diagnostic, GraphError};
pub use model::FlatGraph;
pub use params::parse_override;
pub use source::SourceFile;

/// Read, validate and flatten the graph at `path` with every registered node kind.
/// `overrides` are `--set` pairs for the root graph's params.
pub fn load(path: &Path, overrides: &[(String, String)]) -> Result<FlatGraph, GraphError> {
    load_with(iceg_nodes::registry::all(), path, overrides)
}

/// [`load`] with an explicit set of node kinds (tests, embedding).
pub fn load_with(
    kinds: Vec<std::sync::Arc<dyn iceg_nodes::NodeKind>>,
    path: &Path,
    overrides: &[(String, String)],
) -> Result<FlatGraph, GraphError> {
    load::Loader::new(kinds).load(path, overrides)
}
