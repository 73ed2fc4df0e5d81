//! Graph files: RON syntax with spans, validation with diagnostics, subgraph
//! flattening. The result is a [`model::FlatGraph`] the executor runs.

pub mod model;
