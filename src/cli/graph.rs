use std::fmt::Write as _;

use clap::Args;

use super::run::GraphSource;
use crate::exec::{Force, PlanItem, PlanState, plan};
use crate::graph::model::FlatGraph;

#[derive(Args, Debug)]
pub struct GraphArgs {
    #[command(flatten)]
    pub source: GraphSource,
    /// Print Graphviz dot, nodes coloured by cache state (green cached, orange will run).
    #[arg(long, required = true)]
    pub dot: bool,
}

pub fn run(args: GraphArgs) -> i32 {
    let graph = match args.source.load() {
        Ok(g) => g,
        Err(code) => return code,
    };
    let cache = match args.source.open_cache() {
        Ok(c) => c,
        Err(code) => return code,
    };
    match plan(&graph, &cache, Force::None) {
        Ok(items) => {
            print!("{}", to_dot(&graph, &items));
            0
        }
        Err(e) => {
            super::report(&e);
            1
        }
    }
}

fn dot_escape(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

fn quote(s: &str) -> String {
    format!("\"{}\"", dot_escape(s))
}

pub fn to_dot(graph: &FlatGraph, items: &[PlanItem]) -> String {
    let mut state = vec![PlanState::WillRun; graph.nodes.len()];
    for it in items {
        state[it.index] = it.state;
    }
    let mut out = String::from(
        "digraph iceg {\n  rankdir=LR;\n  node [shape=box, style=\"rounded,filled\", fontname=\"sans-serif\"];\n",
    );
    for (i, node) in graph.nodes.iter().enumerate() {
        let (fill, tag) = match state[i] {
            PlanState::Cached => ("#b8e0b0", "cached"),
            PlanState::WillRun => ("#f5c38a", "will run"),
        };
        // A literal `\n` in a dot string is a line break.
        let label = format!("{}\\n{} ({tag})", dot_escape(&node.id), node.kind.name());
        let _ = writeln!(out, "  {} [label=\"{label}\", fillcolor=\"{fill}\"];", quote(&node.id));
    }
    for node in &graph.nodes {
        for link in &node.inputs {
            let label = if link.from_port == link.port {
                link.port.clone()
            } else {
                format!("{} -> {}", link.from_port, link.port)
            };
            let _ = writeln!(
                out,
                "  {} -> {} [label={}];",
                quote(&graph.nodes[link.from].id),
                quote(&node.id),
                quote(&label)
            );
        }
    }
    out.push_str("}\n");
    out
}
