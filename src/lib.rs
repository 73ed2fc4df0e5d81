//! The iceg engine: graph files (parse, validate, flatten subgraphs), the plan,
//! the parallel executor, the content-addressed cache, and the CLI. It knows
//! node kinds only through `iceg_nodes::NodeKind` and never names one.

pub mod cli;
pub mod exec;
pub mod graph;
pub mod huge_pages;
