//! Dependency order of a flat graph (petgraph; iterative, so deep graphs are fine).

use anyhow::{Result, bail};
use petgraph::graph::{DiGraph, NodeIndex};

use crate::graph::model::FlatGraph;

pub fn dag(graph: &FlatGraph) -> DiGraph<usize, ()> {
    let mut g = DiGraph::with_capacity(graph.nodes.len(), graph.nodes.len());
    for i in 0..graph.nodes.len() {
        g.add_node(i);
    }
    for (i, node) in graph.nodes.iter().enumerate() {
        for link in &node.inputs {
            g.add_edge(NodeIndex::new(link.from), NodeIndex::new(i), ());
        }
    }
    g
}

/// Node indices, every node after the nodes feeding it.
pub fn topo_order(graph: &FlatGraph) -> Result<Vec<usize>> {
    for node in &graph.nodes {
        if let Some(l) = node.inputs.iter().find(|l| l.from >= graph.nodes.len()) {
            bail!("node {} links to node index {} which does not exist", node.id, l.from);
        }
    }
    match petgraph::algo::toposort(&dag(graph), None) {
        Ok(order) => Ok(order.into_iter().map(|ix| ix.index()).collect()),
        Err(cycle) => bail!("graph has a cycle through node {}", graph.nodes[cycle.node_id().index()].id),
    }
}
