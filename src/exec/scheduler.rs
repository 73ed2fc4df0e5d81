//! Running a graph: nodes are resolved in dependency order; a hit costs a
//! key and a few stats (its artifacts are not loaded), a miss is sent to one
//! of `jobs` worker threads. Artifacts are loaded from the cache only when a
//! node that consumes them has to run.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc::{self, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime};

use anyhow::{Context, Result, anyhow, bail};
use iceg_nodes::node::NodeTiming;
use iceg_nodes::{Artifact, Inputs, Outputs, RunContext};

use crate::graph::model::{FlatGraph, NodeInstance};

use super::cache::{Cache, Entry, ObjectRef};
use super::events::{ExecEvent, NodeEvent, NodeProgress, Status, Summary};
use super::lastrun::{LastRun, NodeRecord};
use super::resolve::{Force, Lookup, Resolver, input_hashes};
use super::topo::topo_order;

#[derive(Clone, Debug)]
pub struct RunOptions {
    pub jobs: usize,
    pub force: Force,
    /// After a failure, still run nodes that do not depend on it.
    pub keep_going: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions { jobs: default_jobs(), force: Force::None, keep_going: false }
    }
}

pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// State the worker threads share.
struct Shared<'a> {
    graph: &'a FlatGraph,
    cache: &'a Cache,
    resolver: &'a Resolver<'a>,
    outputs: Mutex<Vec<Option<BTreeMap<String, ObjectRef>>>>,
    /// Artifacts already in memory, by content hash.
    loaded: Mutex<HashMap<String, Arc<Artifact>>>,
    has_consumers: Vec<bool>,
    tx: Sender<ExecEvent>,
    /// Per node, once finished: what it took (handed to the nodes downstream of it).
    timings: Mutex<Vec<Option<NodeTiming>>>,
}

/// Run `graph`. Node failures are counted in the summary (and reported as
/// events); an `Err` means the engine itself could not go on.
pub fn execute(graph: &FlatGraph, cache: &Cache, opts: &RunOptions, tx: &Sender<ExecEvent>) -> Result<Summary> {
    let t0 = Instant::now();
    let order = topo_order(graph)?;
    let n = graph.nodes.len();
    let mut consumers: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut deps_left: Vec<usize> = vec![0; n];
    for (i, node) in graph.nodes.iter().enumerate() {
        for link in &node.inputs {
            consumers[link.from].push(i);
            deps_left[i] += 1;
        }
    }
    let resolver = Resolver::new(cache, graph, opts.force.clone());
    let shared = Shared {
        graph,
        cache,
        resolver: &resolver,
        outputs: Mutex::new(vec![None; n]),
        loaded: Mutex::new(HashMap::new()),
        has_consumers: consumers.iter().map(|c| !c.is_empty()).collect(),
        tx: tx.clone(),
        timings: Mutex::new(vec![None; n]),
    };
    let mut summary = Summary::default();
    let mut records: BTreeMap<String, NodeRecord> = BTreeMap::new();
    let jobs = opts.jobs.max(1);

    std::thread::scope(|scope| -> Result<()> {
        let (done_tx, done_rx) = mpsc::channel::<(usize, NodeRecord, Vec<String>, f64, Result<Entry>)>();
        let mut ready: VecDeque<usize> = order.iter().copied().filter(|&i| deps_left[i] == 0).collect();
        let mut to_run: VecDeque<(usize, NodeRecord, Vec<String>)> = VecDeque::new();
        let mut running = 0usize;
        let mut stop = false;
        // Links still to be consumed per node: at zero its artifacts leave memory.
        let mut uses_left: Vec<usize> = consumers.iter().map(Vec::len).collect();
        let done_with = |i: usize, uses_left: &mut Vec<usize>| {
            for link in &graph.nodes[i].inputs {
                uses_left[link.from] -= 1;
                if uses_left[link.from] == 0
                    && let Some(outs) = &shared.outputs.lock().unwrap()[link.from]
                {
                    let mut loaded = shared.loaded.lock().unwrap();
                    for r in outs.values() {
                        loaded.remove(&r.hash);
                    }
                }
            }
        };
        let release = |i: usize, deps_left: &mut Vec<usize>, ready: &mut VecDeque<usize>| {
            for &c in &consumers[i] {
                deps_left[c] -= 1;
                if deps_left[c] == 0 {
                    ready.push_back(c);
                }
            }
        };
        loop {
            while !stop && let Some(i) = ready.pop_front() {
                let started = Instant::now();
                let node = &graph.nodes[i];
                let inputs = {
                    let outs = shared.outputs.lock().unwrap();
                    input_hashes(node, &outs).with_context(|| format!("node {}: an input is unresolved", node.id))?
                };
                let rec = resolver.record(node, inputs);
                match resolver.lookup(graph, node, &rec) {
                    Lookup::Hit(entry) => {
                        cache.touch_entry(&rec.key);
                        shared.finished(i, entry.seconds, true);
                        shared.outputs.lock().unwrap()[i] = Some(entry.outputs);
                        records.insert(node.id.clone(), rec);
                        summary.cached += 1;
                        send_finished(tx, i, node, Status::Cached, started.elapsed().as_secs_f64(), None, vec![]);
                        release(i, &mut deps_left, &mut ready);
                        done_with(i, &mut uses_left);
                    }
                    Lookup::Miss(reasons) => {
                        to_run.push_back((i, rec, reasons.iter().map(|r| r.to_string()).collect()));
                    }
                }
            }
            while !stop
                && running < jobs
                && let Some((i, rec, reasons)) = to_run.pop_front()
            {
                let _ =
                    tx.send(ExecEvent::Started { index: i, id: graph.nodes[i].id.clone(), reasons: reasons.clone() });
                let done_tx = done_tx.clone();
                let shared = &shared;
                running += 1;
                std::thread::Builder::new()
                    .name(format!("node {}", graph.nodes[i].id))
                    .spawn_scoped(scope, move || {
                        let started = Instant::now();
                        let result = shared.run_node(i, &rec.key);
                        let _ = done_tx.send((i, rec, reasons, started.elapsed().as_secs_f64(), result));
                    })
                    .context("cannot start a worker thread")?;
            }
            if running == 0 {
                break;
            }
            let (i, rec, reasons, seconds, result) = done_rx.recv().context("a worker thread vanished")?;
            running -= 1;
            done_with(i, &mut uses_left);
            let node = &graph.nodes[i];
            match result {
                Ok(entry) => {
                    shared.finished(i, entry.seconds, false);
                    shared.outputs.lock().unwrap()[i] = Some(entry.outputs);
                    records.insert(node.id.clone(), rec);
                    summary.ran += 1;
                    send_finished(tx, i, node, Status::Ran, seconds, None, reasons);
                    release(i, &mut deps_left, &mut ready);
                }
                Err(e) => {
                    summary.failed += 1;
                    send_finished(tx, i, node, Status::Failed, seconds, Some(super::events::error_chain(&e)), reasons);
                    // Without keep_going nothing new starts; running nodes finish.
                    // With it, only this node's dependents never become ready.
                    stop |= !opts.keep_going;
                }
            }
        }
        Ok(())
    })?;

    summary.skipped = n - summary.ran - summary.cached - summary.failed;
    // A null re-run changes no record: skip the write (and its fsync).
    if records.iter().any(|(id, r)| resolver.last.nodes.get(id) != Some(r)) {
        LastRun::update(cache, &graph.root, records).context("cannot record the last run")?;
    }
    summary.seconds = t0.elapsed().as_secs_f64();
    Ok(summary)
}

fn send_finished(
    tx: &Sender<ExecEvent>,
    index: usize,
    node: &NodeInstance,
    status: Status,
    seconds: f64,
    error: Option<String>,
    reasons: Vec<String>,
) {
    let _ = tx.send(ExecEvent::Finished(NodeEvent {
        index,
        id: node.id.clone(),
        kind: node.kind.name().to_string(),
        status,
        seconds,
        error,
        reasons,
    }));
}

impl Shared<'_> {
    fn finished(&self, i: usize, seconds: f64, cached: bool) {
        let node = &self.graph.nodes[i];
        self.timings.lock().unwrap()[i] =
            Some(NodeTiming { node: node.id.clone(), kind: node.kind.name().to_string(), seconds, cached });
    }

    /// The timings of every node `i` depends on, in graph order.
    fn upstream_of(&self, i: usize) -> Vec<NodeTiming> {
        let mut seen = vec![false; self.graph.nodes.len()];
        let mut stack: Vec<usize> = self.graph.nodes[i].inputs.iter().map(|l| l.from).collect();
        while let Some(j) = stack.pop() {
            if !std::mem::replace(&mut seen[j], true) {
                stack.extend(self.graph.nodes[j].inputs.iter().map(|l| l.from));
            }
        }
        let timings = self.timings.lock().unwrap();
        (0..seen.len()).filter(|&j| seen[j]).filter_map(|j| timings[j].clone()).collect()
    }

    /// Run node `i` (its upstream is resolved), store its outputs, write its entry.
    fn run_node(&self, i: usize, key: &str) -> Result<Entry> {
        let node = &self.graph.nodes[i];
        let started = Instant::now();
        let outputs = self.compute(i)?;
        let mut refs = BTreeMap::new();
        let written = outputs.written;
        for (port, artifact) in outputs.map {
            let r = self.cache.put_object(&artifact).with_context(|| format!("cannot store output {port}"))?;
            if self.has_consumers[i] {
                self.loaded.lock().unwrap().insert(r.hash.clone(), Arc::new(artifact));
            }
            refs.insert(port, r);
        }
        let mut output_files = BTreeMap::new();
        // Output-path params and the files the node reports deriving itself, checked on every hit.
        for path in node.output_files.iter().chain(&written) {
            let hash = self
                .resolver
                .hasher
                .hash_path(path)
                .with_context(|| format!("the node did not write its output file {}", path.display()))?;
            output_files.insert(super::resolve::stable_path(path), hash);
        }
        let entry = Entry {
            kind: node.kind.name().to_string(),
            node: node.id.clone(),
            outputs: refs,
            output_files,
            created: SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0),
            seconds: started.elapsed().as_secs_f64(),
        };
        self.cache.write_entry(key, &entry).context("cannot write the cache entry")?;
        Ok(entry)
    }

    /// Gather node `i`'s inputs and run its kind in a scratch folder, with
    /// panics turned into errors and outputs checked against its ports.
    fn compute(&self, i: usize) -> Result<Outputs> {
        let node = &self.graph.nodes[i];
        let mut inputs = Inputs::default();
        for link in &node.inputs {
            inputs.insert(link.port.clone(), self.materialize(link.from, &link.from_port)?);
        }
        let scratch = tempfile::Builder::new()
            .prefix("scratch-")
            .tempdir_in(self.cache.tmp_dir())
            .context("cannot create a scratch folder")?;
        let progress = NodeProgress { index: i, tx: self.tx.clone() };
        let upstream = self.upstream_of(i);
        let ctx = RunContext { progress: &progress, scratch: scratch.path(), upstream: &upstream };
        let outputs = match catch_unwind(AssertUnwindSafe(|| node.kind.run(&node.params, &inputs, &ctx))) {
            Ok(r) => r?,
            Err(payload) => bail!("node panicked: {}", panic_message(payload.as_ref())),
        };
        drop(scratch);
        check_outputs(node, &outputs)?;
        Ok(outputs)
    }

    /// Output `port` of resolved node `from`: from memory, else from the cache;
    /// a missing or corrupt object makes `from` run again here.
    fn materialize(&self, from: usize, port: &str) -> Result<Arc<Artifact>> {
        let r = self.outputs.lock().unwrap()[from]
            .as_ref()
            .and_then(|o| o.get(port).cloned())
            .ok_or_else(|| anyhow!("output {port} of {} is not available", self.graph.nodes[from].id))?;
        if let Some(a) = self.loaded.lock().unwrap().get(&r.hash) {
            return Ok(a.clone());
        }
        match self.cache.load_object(&r.hash) {
            Ok(a) => {
                let a = Arc::new(a);
                self.loaded.lock().unwrap().insert(r.hash.clone(), a.clone());
                Ok(a)
            }
            Err(e) => {
                let id = &self.graph.nodes[from].id;
                let _ = self.tx.send(ExecEvent::Log {
                    index: from,
                    message: format!("{}; running {id} again", super::events::error_chain(&e)),
                });
                self.recompute(from)?;
                self.loaded.lock().unwrap().get(&r.hash).cloned().ok_or_else(|| anyhow!("lost output {port} of {id}"))
            }
        }
    }

    /// Re-run a node whose cached object could not be read, and rewrite its objects.
    fn recompute(&self, i: usize) -> Result<()> {
        let node = &self.graph.nodes[i];
        let expected = self.outputs.lock().unwrap()[i].clone().unwrap_or_default();
        let outputs = self.compute(i).with_context(|| format!("re-running {}", node.id))?;
        for (port, artifact) in outputs.map {
            let r = self.cache.replace_object(&artifact)?;
            if expected.get(&port) != Some(&r) {
                bail!(
                    "{} gave different bytes for {port} than its cache entry records (is it deterministic?)",
                    node.id
                );
            }
            self.loaded.lock().unwrap().insert(r.hash, Arc::new(artifact));
        }
        Ok(())
    }
}

fn check_outputs(node: &NodeInstance, outputs: &Outputs) -> Result<()> {
    let declared = node.kind.outputs();
    for port in &declared {
        match outputs.map.get(port.name) {
            None => bail!("kind {} did not produce its output {}", node.kind.name(), port.name),
            Some(a) if a.ty() != port.ty => {
                bail!("kind {} produced {} for output {}, declared {}", node.kind.name(), a.ty(), port.name, port.ty)
            }
            Some(_) => {}
        }
    }
    if let Some(extra) = outputs.map.keys().find(|k| !declared.iter().any(|p| p.name == k.as_str())) {
        bail!("kind {} produced undeclared output {extra}", node.kind.name());
    }
    Ok(())
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}
