use clap::Args;
use serde_json::json;

use super::progress::json_line;
use super::run::GraphSource;
use crate::exec::{PlanState, plan};

#[derive(Args, Debug)]
pub struct PlanArgs {
    #[command(flatten)]
    pub source: GraphSource,
    /// Plan as if NODE (or `all`) were forced.
    #[arg(long, value_name = "NODE|all")]
    pub force: Vec<String>,
    /// One JSON object per node on stdout, then a summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PlanArgs) -> i32 {
    let (graph, force, cache) = match args.source.prepare(&args.force) {
        Ok(prepared) => prepared,
        Err(code) => return code,
    };
    let items = match plan(&graph, &cache, force) {
        Ok(items) => items,
        Err(e) => {
            super::report(&e);
            return 1;
        }
    };
    let will_run = items.iter().filter(|it| it.state == PlanState::WillRun).count();
    for it in &items {
        let node = &graph.nodes[it.index];
        let reasons: Vec<String> = it.reasons.iter().map(|r| r.to_string()).collect();
        if args.json {
            json_line(&json!({
                "event": "plan",
                "node": node.id,
                "kind": node.kind.name(),
                "state": it.state.as_str(),
                "reasons": reasons,
            }));
        } else {
            let state = if it.state == PlanState::Cached { "cached" } else { "run" };
            let why = if reasons.is_empty() { String::new() } else { format!(": {}", reasons.join("; ")) };
            println!("{state:<7}{} ({}){why}", node.id, node.kind.name());
        }
    }
    if args.json {
        json_line(&json!({"event": "summary", "cached": items.len() - will_run, "will_run": will_run}));
    } else {
        println!("{will_run} of {} nodes will run", items.len());
    }
    0
}
