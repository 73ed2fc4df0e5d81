//! The validated, flattened graph: what loading produces and execution consumes.

use std::path::PathBuf;
use std::sync::Arc;

use iceg_nodes::NodeKind;
use iceg_nodes::node::ParsedParams;

pub struct FlatGraph {
    /// The graph file given on the command line.
    pub root: PathBuf,
    /// Every graph file read (root and subgraphs), for `watch`.
    pub files: Vec<PathBuf>,
    /// Node instances; subgraph nodes are inlined with ids "outer/inner".
    pub nodes: Vec<NodeInstance>,
}

pub struct NodeInstance {
    pub id: String,
    pub kind: Arc<dyn NodeKind>,
    pub params: ParsedParams,
    pub inputs: Vec<InputLink>,
    /// Resolved paths of input-path params (keyed by content).
    pub input_files: Vec<PathBuf>,
    /// Resolved paths of output-path params (re-created when missing or changed).
    pub output_files: Vec<PathBuf>,
}

/// Input `port` of this node is fed by output `from_port` of node index `from`.
pub struct InputLink {
    pub port: String,
    pub from: usize,
    pub from_port: String,
}
