use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use clap::Args;

use super::progress::{Reporter, json_line};
use crate::exec::{Cache, Force, LockMode, RunOptions, Summary, default_jobs, execute};
use crate::graph::model::FlatGraph;

/// The graph to work on and how to find its cache (shared by run, plan, watch, graph).
#[derive(Args, Clone, Debug)]
pub struct GraphSource {
    /// Graph file (.ron).
    pub graph: PathBuf,
    /// Override a graph param, `--set name=value` (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Cache folder [default: .iceg/ beside the graph file].
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub source: GraphSource,
    /// Nodes run in parallel [default: number of cores].
    #[arg(long, short = 'j', value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub jobs: Option<u32>,
    /// Run NODE even if cached (a subgraph id forces its inner nodes); `all` forces every node.
    #[arg(long, value_name = "NODE|all")]
    pub force: Vec<String>,
    /// After a failure, still run the nodes that do not depend on it.
    #[arg(long, short = 'k')]
    pub keep_going: bool,
    /// One JSON object per line on stdout per node event, then a summary.
    #[arg(long)]
    pub json: bool,
}

impl GraphSource {
    pub fn overrides(&self) -> Result<Vec<(String, String)>, String> {
        self.set.iter().map(|s| crate::graph::parse_override(s).map_err(|e| format!("--set {s}: {e}"))).collect()
    }

    /// Load and validate the graph; on failure print diagnostics and give exit code 2.
    pub fn load(&self) -> Result<FlatGraph, i32> {
        let overrides = self.overrides().map_err(|e| {
            eprintln!("error: {e}");
            2
        })?;
        crate::graph::load(&self.graph, &overrides).map_err(|e| {
            eprint!("{}", e.render());
            2
        })
    }

    pub fn cache_dir(&self) -> PathBuf {
        self.cache.clone().unwrap_or_else(|| default_cache_dir(&self.graph))
    }

    /// Load the graph, parse `--force` against it and open the cache: what `run` and `plan` share.
    pub fn prepare(&self, force: &[String]) -> Result<(FlatGraph, Force, Cache), i32> {
        let graph = self.load()?;
        let force = parse_force(force, &graph)?;
        let cache = self.open_cache()?;
        Ok((graph, force, cache))
    }

    pub fn open_cache(&self) -> Result<Cache, i32> {
        let dir = self.cache_dir();
        Cache::open(&dir, LockMode::Shared).map_err(|e| {
            super::report(&e.context(format!("cannot open the cache {}", dir.display())));
            1
        })
    }
}

/// `.iceg/` in the folder of the graph file.
pub fn default_cache_dir(graph: &Path) -> PathBuf {
    graph.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).join(".iceg")
}

/// `--force` values as a [`Force`]; an unknown node id is a usage error (exit 2).
pub fn parse_force(values: &[String], graph: &FlatGraph) -> Result<Force, i32> {
    if values.is_empty() {
        return Ok(Force::None);
    }
    if values.iter().any(|v| v == "all") {
        return Ok(Force::All);
    }
    let mut ids = HashSet::new();
    for v in values {
        let prefix = format!("{v}/");
        if !graph.nodes.iter().any(|n| n.id == *v || n.id.starts_with(&prefix)) {
            match iceg_nodes::value::closest(v, graph.nodes.iter().map(|n| n.id.as_str())) {
                Some(id) => eprintln!("error: --force {v}: no such node; did you mean `{id}`?"),
                None => eprintln!("error: --force {v}: no such node"),
            }
            return Err(2);
        }
        ids.insert(v.clone());
    }
    Ok(Force::Nodes(ids))
}

/// Run a loaded graph, reporting events; the summary, or an engine error.
pub fn execute_reported(
    graph: &FlatGraph,
    cache: &Cache,
    opts: &RunOptions,
    reporter: &mut Reporter,
) -> anyhow::Result<Summary> {
    let (tx, rx) = mpsc::channel();
    std::thread::scope(|s| {
        let worker = s.spawn(move || execute(graph, cache, opts, &tx));
        for event in rx {
            reporter.event(&event);
        }
        worker.join().unwrap_or_else(|_| Err(anyhow::anyhow!("the executor panicked")))
    })
}

pub fn exit_code(summary: &Summary) -> i32 {
    if summary.failed > 0 { 1 } else { 0 }
}

pub fn run(args: RunArgs) -> i32 {
    let (graph, force, cache) = match args.source.prepare(&args.force) {
        Ok(prepared) => prepared,
        Err(code) => return code,
    };
    let opts = RunOptions {
        jobs: args.jobs.map(|j| j as usize).unwrap_or_else(default_jobs),
        force,
        keep_going: args.keep_going,
    };
    let mut reporter = Reporter::new(args.json);
    match execute_reported(&graph, &cache, &opts, &mut reporter) {
        Ok(summary) => {
            reporter.summary(&summary);
            exit_code(&summary)
        }
        Err(e) => {
            if reporter.is_json() {
                json_line(&serde_json::json!({"event": "error", "error": crate::exec::error_chain(&e)}));
            }
            super::report(&e);
            1
        }
    }
}
