//! Command-line interface. One file per subcommand; each returns the exit code
//! (0 ok, 1 a node or command failed, 2 invalid graph or usage).

use clap::{Parser, Subcommand};

pub mod cache;
pub mod check;
pub mod graph;
pub mod info;
pub mod nodes;
pub mod param_flag;
pub mod plan;
pub mod progress;
pub mod render;
pub mod run;
pub mod train;
pub mod watch;

#[derive(Parser)]
#[command(name = "iceg", version, about = "Edit 3D Gaussian splats from reference images, as cached dataflow graphs")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a graph, executing only nodes whose inputs or params changed.
    Run(run::RunArgs),
    /// Validate a graph without running it.
    Check(check::CheckArgs),
    /// Show, for each node, whether it is cached or will run, and why.
    Plan(plan::PlanArgs),
    /// Re-plan and re-run whenever the graph or a file it reads changes.
    Watch(watch::WatchArgs),
    /// List node kinds with their ports, params, docs and defaults.
    Nodes(nodes::NodesArgs),
    /// Export a graph (Graphviz with --dot).
    Graph(graph::GraphArgs),
    /// Inspect or trim the artifact cache.
    #[command(subcommand)]
    Cache(cache::CacheCommand),
    /// Describe a splat file: format, Gaussian count, SH degree, bounds.
    Info(info::InfoArgs),
    /// Render a splat from the cameras of a dataset.
    Render(render::RenderArgs),
    /// Train a splat from a dataset of posed images.
    Train(train::TrainArgs),
}

pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    match cli.command {
        Command::Run(a) => run::run(a),
        Command::Check(a) => check::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Watch(a) => watch::run(a),
        Command::Nodes(a) => nodes::run(a),
        Command::Graph(a) => graph::run(a),
        Command::Cache(a) => cache::run(a),
        Command::Info(a) => info::run(a),
        Command::Render(a) => render::run(a),
        Command::Train(a) => train::run(a),
    }
}

/// Refuse, before anything is written, outputs that would replace one of `inputs`
/// (users' files are never modified). `flag` names the option the outputs come from.
pub fn refuse_overwrite<'a>(
    flag: &str,
    outputs: impl IntoIterator<Item = &'a std::path::Path>,
    inputs: &[std::path::PathBuf],
) -> anyhow::Result<()> {
    use crate::graph::normalise;
    let inputs: std::collections::HashMap<_, _> = inputs.iter().map(|p| (normalise(p), p)).collect();
    for out in outputs {
        if let Some(input) = inputs.get(&normalise(out)) {
            anyhow::bail!("{flag}: writing {} would overwrite the input file {}", out.display(), input.display());
        }
    }
    Ok(())
}

/// Print an error chain the way every subcommand does.
pub fn report(err: &anyhow::Error) {
    let causes = crate::exec::distinct_causes(err);
    eprintln!("error: {}", causes[0]);
    for cause in &causes[1..] {
        eprintln!("  caused by: {cause}");
    }
}

/// `--backend cpu|gpu|auto`, spelled as the kinds' `backend` param.
pub fn backend_flag(s: &str) -> Result<iceg_nodes::raster::backend::Backend, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string()))
        .map_err(|_| format!("\"{s}\" is not a backend (cpu, gpu or auto)"))
}
