//! What a run would do, without running: per node cached or will run, and why.

use std::collections::BTreeMap;

use anyhow::Result;

use crate::graph::model::FlatGraph;

use super::cache::{Cache, ObjectRef};
use super::reason::Reason;
use super::resolve::{Force, Lookup, Resolver, input_hashes};
use super::topo::topo_order;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanState {
    Cached,
    WillRun,
}

impl PlanState {
    pub fn as_str(self) -> &'static str {
        match self {
            PlanState::Cached => "cached",
            PlanState::WillRun => "will_run",
        }
    }
}

#[derive(Clone, Debug)]
pub struct PlanItem {
    pub index: usize,
    pub state: PlanState,
    pub reasons: Vec<Reason>,
}

/// One item per node, in dependency order. A node below one that will run is
/// reported as will-run (it may still turn out cached if that node's output
/// comes out byte-identical).
pub fn plan(graph: &FlatGraph, cache: &Cache, force: Force) -> Result<Vec<PlanItem>> {
    let resolver = Resolver::new(cache, graph, force);
    let mut outputs: Vec<Option<BTreeMap<String, ObjectRef>>> = vec![None; graph.nodes.len()];
    let mut items = Vec::with_capacity(graph.nodes.len());
    for i in topo_order(graph)? {
        let node = &graph.nodes[i];
        let item = match input_hashes(node, &outputs) {
            None => {
                let mut upstream: Vec<String> = node
                    .inputs
                    .iter()
                    .filter(|l| outputs[l.from].is_none())
                    .map(|l| graph.nodes[l.from].id.clone())
                    .collect();
                upstream.dedup();
                PlanItem {
                    index: i,
                    state: PlanState::WillRun,
                    reasons: vec![Reason::UpstreamWillRun { nodes: upstream }],
                }
            }
            Some(inputs) => {
                let rec = resolver.record(node, inputs);
                match resolver.lookup(graph, node, &rec) {
                    Lookup::Hit(entry) => {
                        outputs[i] = Some(entry.outputs);
                        PlanItem { index: i, state: PlanState::Cached, reasons: vec![] }
                    }
                    Lookup::Miss(reasons) => PlanItem { index: i, state: PlanState::WillRun, reasons },
                }
            }
        };
        items.push(item);
    }
    Ok(items)
}
