//! `iceg check`: validate a graph without running anything.

use std::path::PathBuf;

use clap::Args;

use crate::graph;

#[derive(Args)]
pub struct CheckArgs {
    /// The graph file (.ron).
    pub graph: PathBuf,
    /// Override a graph param: `--set color=#ff0000` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = graph::parse_override)]
    pub set: Vec<(String, String)>,
}

pub fn run(args: CheckArgs) -> i32 {
    match graph::load(&args.graph, &args.set) {
        Ok(g) => {
            println!("ok: {} nodes", g.nodes.len());
            0
        }
        Err(e) => {
            eprint!("{}", e.render());
            2
        }
    }
}
