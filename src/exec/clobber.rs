//! Files a run would clobber: an output file that a node of the same graph
//! reads (input files are never modified), or one written by two nodes.
//! Checked before anything runs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::graph::model::FlatGraph;

use super::resolve::stable_path;

/// One message per conflict, naming the file and the nodes; empty if none.
pub fn output_conflicts(graph: &FlatGraph) -> Vec<String> {
    let mut writers: BTreeMap<PathBuf, Vec<&str>> = BTreeMap::new();
    for node in &graph.nodes {
        for f in &node.output_files {
            let w = writers.entry(PathBuf::from(stable_path(f))).or_default();
            if !w.contains(&node.id.as_str()) {
                w.push(&node.id);
            }
        }
    }
    let mut out = Vec::new();
    for (path, ids) in &writers {
        if ids.len() > 1 {
            out.push(format!(
                "output file {} is written by several nodes: {}",
                path.display(),
                ids.join(", ")
            ));
        }
    }
    for node in &graph.nodes {
        for f in &node.input_files {
            let read = PathBuf::from(stable_path(f));
            for (path, ids) in &writers {
                // An input folder holds the file too.
                if path.starts_with(&read) {
                    out.push(format!(
                        "output file {} of {} would overwrite {}, an input of {}",
                        path.display(),
                        ids.join(", "),
                        read.display(),
                        node.id
                    ));
                }
            }
        }
    }
    out
}
