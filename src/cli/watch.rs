use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use clap::Args;
use notify_debouncer_full::notify::{EventKind, RecursiveMode};
use notify_debouncer_full::{DebounceEventResult, new_debouncer};
use serde_json::json;

use super::progress::{Reporter, json_line, summary_json, summary_line};
use super::run::{GraphSource, execute_reported};
use crate::exec::{Force, RunOptions, default_jobs};
use crate::graph::model::FlatGraph;

#[derive(Args, Debug)]
pub struct WatchArgs {
    #[command(flatten)]
    pub source: GraphSource,
    /// Nodes run in parallel [default: number of cores].
    #[arg(long, short = 'j', value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub jobs: Option<u32>,
    /// After a failure, still run the nodes that do not depend on it.
    #[arg(long, short = 'k')]
    pub keep_going: bool,
    /// JSON lines on stdout: node events, then one summary per run (with its run number).
    #[arg(long)]
    pub json: bool,
    /// Wait this long after the last change before re-running.
    #[arg(long, value_name = "MS", default_value_t = 200)]
    pub debounce_ms: u64,
    /// Stop after this many runs (for tests).
    #[arg(long, hide = true)]
    pub max_runs: Option<u64>,
}

enum Wake {
    Changed(Vec<PathBuf>),
    WatchError(String),
    Quit,
}

/// Files whose change triggers a re-run: graph files (exactly) and input
/// files or folders (anything below them). Outputs and the cache are not here.
#[derive(Default)]
struct Interest {
    files: BTreeSet<PathBuf>,
    folders: BTreeSet<PathBuf>,
}

impl Interest {
    fn of(graph: &FlatGraph) -> Interest {
        let mut it = Interest::default();
        it.files.insert(absolute(&graph.root));
        for f in &graph.files {
            it.files.insert(absolute(f));
        }
        for node in &graph.nodes {
            for f in &node.input_files {
                let p = absolute(f);
                if p.is_dir() {
                    it.folders.insert(p);
                } else {
                    it.files.insert(p);
                }
            }
        }
        it
    }

    fn matches(&self, path: &Path) -> bool {
        let p = absolute(path);
        self.files.contains(&p) || self.folders.iter().any(|d| p.starts_with(d))
    }

    /// Folders to watch: each file's parent (not recursive; editors replace
    /// files by rename), each input folder (recursive).
    fn watch_roots(&self) -> BTreeSet<(PathBuf, bool)> {
        let mut roots: BTreeSet<(PathBuf, bool)> = self.folders.iter().map(|d| (d.clone(), true)).collect();
        for f in &self.files {
            if let Some(parent) = f.parent()
                && !self.folders.iter().any(|d| parent.starts_with(d))
            {
                roots.insert((parent.to_path_buf(), false));
            }
        }
        roots
    }
}

/// Absolute, with symlinks in the folder part resolved (the file may not exist).
fn absolute(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    match (abs.parent().and_then(|d| std::fs::canonicalize(d).ok()), abs.file_name()) {
        (Some(dir), Some(name)) => dir.join(name),
        _ => abs,
    }
}

pub fn run(args: WatchArgs) -> i32 {
    // A malformed --set cannot be fixed by editing a file: a usage error now.
    if let Err(e) = args.source.overrides() {
        eprintln!("error: {e}");
        return 2;
    }
    let (tx, rx) = mpsc::channel::<Wake>();
    let fs_tx = tx.clone();
    let debouncer = new_debouncer(Duration::from_millis(args.debounce_ms), None, move |res: DebounceEventResult| {
        let wake = match res {
            Ok(events) => Wake::Changed(
                events
                    .into_iter()
                    .filter(|e| {
                        matches!(e.event.kind, EventKind::Create(_) | EventKind::Modify(_) | EventKind::Remove(_))
                    })
                    .flat_map(|e| e.event.paths.clone())
                    .collect(),
            ),
            Err(errors) => Wake::WatchError(errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; ")),
        };
        let _ = fs_tx.send(wake);
    });
    let mut debouncer = match debouncer {
        Ok(d) => d,
        Err(e) => {
            eprintln!("error: cannot watch files: {e}");
            return 1;
        }
    };
    // Stdin closing (Ctrl-D, or a parent closing the pipe) stops watching, as
    // does SIGINT. Stdin from /dev/null or a file (a background job, a
    // service) is at its end from the start, so it must not stop anything.
    if stdin_can_close() {
        std::thread::spawn(move || {
            let mut sink = [0u8; 256];
            let mut stdin = std::io::stdin();
            while matches!(stdin.read(&mut sink), Ok(n) if n > 0) {}
            let _ = tx.send(Wake::Quit);
        });
    }

    let opts_base = RunOptions {
        jobs: args.jobs.map(|j| j as usize).unwrap_or_else(default_jobs),
        force: Force::None,
        keep_going: args.keep_going,
    };
    let mut interest = Interest::default();
    let mut watched: BTreeSet<(PathBuf, bool)> = BTreeSet::new();
    let mut runs = 0u64;
    loop {
        runs += 1;
        let loaded = args.source.load();
        match &loaded {
            Ok(graph) => interest = Interest::of(graph),
            // Keep watching what we knew, plus the graph file itself.
            Err(_) => {
                interest.files.insert(absolute(&args.source.graph));
            }
        }
        // Watch before running, so a change made during the run is seen.
        let roots = interest.watch_roots();
        for old in watched.difference(&roots) {
            let _ = debouncer.unwatch(&old.0);
        }
        for new in roots.difference(&watched) {
            let mode = if new.1 { RecursiveMode::Recursive } else { RecursiveMode::NonRecursive };
            if let Err(e) = debouncer.watch(&new.0, mode) {
                eprintln!("warning: cannot watch {}: {e}", new.0.display());
            }
        }
        watched = roots;
        match loaded {
            Ok(graph) => run_once(&args, &graph, &opts_base, runs),
            // The diagnostics are on stderr already.
            Err(_) if args.json => json_line(&json!({"event": "invalid", "run": runs, "graph": args.source.graph})),
            Err(_) => eprintln!("[run {runs}] graph is invalid; waiting for changes"),
        }
        if args.max_runs.is_some_and(|m| runs >= m) {
            return 0;
        }
        loop {
            match rx.recv() {
                Ok(Wake::Changed(paths)) => {
                    if let Some(p) = paths.iter().find(|p| interest.matches(p)) {
                        if !args.json {
                            eprintln!("changed: {}", p.display());
                        }
                        break;
                    }
                }
                Ok(Wake::WatchError(e)) => eprintln!("warning: file watching: {e}"),
                Ok(Wake::Quit) | Err(_) => return 0,
            }
        }
    }
}

/// Whether stdin is something that ends on purpose: a terminal or a pipe.
fn stdin_can_close() -> bool {
    use std::io::IsTerminal;
    std::io::stdin().is_terminal() || stdin_is_pipe()
}

#[cfg(unix)]
fn stdin_is_pipe() -> bool {
    use std::os::fd::AsFd;
    use std::os::unix::fs::FileTypeExt;
    let Ok(fd) = std::io::stdin().as_fd().try_clone_to_owned() else {
        return false;
    };
    std::fs::File::from(fd).metadata().is_ok_and(|m| m.file_type().is_fifo() || m.file_type().is_socket())
}

#[cfg(not(unix))]
fn stdin_is_pipe() -> bool {
    true
}

fn run_once(args: &WatchArgs, graph: &FlatGraph, opts: &RunOptions, run: u64) {
    let cache = match args.source.open_cache() {
        Ok(c) => c,
        Err(_) => return,
    };
    let mut reporter = Reporter::new(args.json);
    match execute_reported(graph, &cache, opts, &mut reporter) {
        Ok(summary) if args.json => {
            let mut v = summary_json(&summary);
            v["run"] = json!(run);
            json_line(&v);
        }
        Ok(summary) => eprintln!("[run {run}] {}", summary_line(&summary)),
        Err(e) => {
            if args.json {
                json_line(&json!({"event": "error", "run": run, "error": crate::exec::error_chain(&e)}));
            }
            super::report(&e);
        }
    }
}
