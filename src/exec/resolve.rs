//! Deciding, for one node whose inputs are resolved, its cache key and
//! whether a usable entry exists. Shared by `run` and `plan`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Component, Path, PathBuf};

use crate::graph::model::{FlatGraph, NodeInstance};

use super::cache::{Cache, Entry, ObjectRef};
use super::filehash::FileHasher;
use super::key::{KeyInputs, node_key};
use super::lastrun::{LastRun, NodeRecord};
use super::reason::{self, MISSING_FILE, Reason};

/// Which nodes to run even on a cache hit.
#[derive(Clone, Debug, Default)]
pub enum Force {
    #[default]
    None,
    All,
    /// Node ids; an id also forces every node inside a subgraph of that id.
    Nodes(HashSet<String>),
}

impl Force {
    pub fn applies(&self, id: &str) -> bool {
        match self {
            Force::None => false,
            Force::All => true,
            Force::Nodes(ids) => ids.contains(id) || id.match_indices('/').any(|(i, _)| ids.contains(&id[..i])),
        }
    }
}

pub enum Lookup {
    Hit(Entry),
    Miss(Vec<Reason>),
}

pub struct Resolver<'a> {
    pub cache: &'a Cache,
    pub hasher: FileHasher,
    pub last: LastRun,
    pub force: Force,
}

impl<'a> Resolver<'a> {
    pub fn new(cache: &'a Cache, graph: &FlatGraph, force: Force) -> Self {
        Resolver {
            cache,
            hasher: FileHasher::new(cache.files_dir(), cache.tmp_dir()),
            last: LastRun::load(cache, &graph.root),
            force,
        }
    }

    /// The key and what it is made of, given the hashes feeding each input port.
    pub fn record(&self, node: &NodeInstance, inputs: BTreeMap<String, String>) -> NodeRecord {
        let files: BTreeMap<String, String> = node
            .input_files
            .iter()
            .map(|p| {
                let hash = self.hasher.hash_path(p).unwrap_or_else(|| MISSING_FILE.to_string());
                (stable_path(p), hash)
            })
            .collect();
        // Paths reach the node relative to the current directory; the key
        // must not change with it, so it sees them absolute.
        let spelled: HashMap<String, String> = node
            .input_files
            .iter()
            .chain(&node.output_files)
            .map(|p| (p.to_string_lossy().into_owned(), stable_path(p)))
            .collect();
        let params = with_stable_paths(&node.params.canonical, &spelled);
        let kind = node.kind.name();
        let version = node.kind.version();
        let code = node.kind.code_fingerprint();
        let environment = node.kind.environment(&node.params);
        let key = node_key(&KeyInputs {
            kind,
            version,
            code,
            params: &params,
            inputs: &inputs,
            files: &files,
            environment: environment.as_deref(),
        });
        NodeRecord { kind: kind.to_string(), version, code: code.to_string(), key, params, inputs, files, environment }
    }

    pub fn lookup(&self, graph: &FlatGraph, node: &NodeInstance, rec: &NodeRecord) -> Lookup {
        if self.force.applies(&node.id) {
            return Lookup::Miss(vec![Reason::Forced]);
        }
        let Some(entry) = self.cache.read_entry(&rec.key) else {
            let from = |port: &str| {
                node.inputs
                    .iter()
                    .find(|l| l.port == port)
                    .map(|l| graph.nodes[l.from].id.clone())
                    .unwrap_or_else(|| "nothing".to_string())
            };
            return Lookup::Miss(reason::diff(self.last.nodes.get(&node.id), rec, &from));
        };
        for port in node.kind.outputs() {
            if !entry.outputs.get(port.name).is_some_and(|o| self.cache.object_ok(o)) {
                return Lookup::Miss(vec![Reason::ObjectMissing { port: port.name.to_string() }]);
            }
        }
        for path in &node.output_files {
            let name = stable_path(path);
            match self.hasher.hash_path(path) {
                None => return Lookup::Miss(vec![Reason::OutputFileMissing { path: name }]),
                Some(h) if entry.output_files.get(&name) != Some(&h) => {
                    return Lookup::Miss(vec![Reason::OutputFileChanged { path: name }]);
                }
                Some(_) => {}
            }
        }
        // The files the node reported writing itself: recorded under their stable (absolute) paths.
        for (name, recorded) in &entry.output_files {
            match self.hasher.hash_path(Path::new(name)) {
                None => return Lookup::Miss(vec![Reason::OutputFileMissing { path: name.clone() }]),
                Some(h) if &h != recorded => {
                    return Lookup::Miss(vec![Reason::OutputFileChanged { path: name.clone() }]);
                }
                Some(_) => {}
            }
        }
        Lookup::Hit(entry)
    }
}

/// Hashes feeding `node`'s input ports, from its upstream nodes' outputs.
/// None if an upstream is not resolved yet.
pub fn input_hashes(
    node: &NodeInstance,
    outputs: &[Option<BTreeMap<String, ObjectRef>>],
) -> Option<BTreeMap<String, String>> {
    node.inputs
        .iter()
        .map(|l| {
            let hash = outputs[l.from].as_ref()?.get(&l.from_port)?.hash.clone();
            Some((l.port.clone(), hash))
        })
        .collect()
}

/// `path` made absolute against the current directory, with `.` and `..`
/// removed lexically: the same file gets the same text from any directory.
pub fn stable_path(path: &Path) -> String {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out.to_string_lossy().into_owned()
}

/// `params` with every string that spells one of the node's file paths
/// replaced by its stable form.
fn with_stable_paths(params: &serde_json::Value, spelled: &HashMap<String, String>) -> serde_json::Value {
    use serde_json::Value as J;
    match params {
        J::String(s) => match spelled.get(s) {
            Some(stable) => J::String(stable.clone()),
            None => params.clone(),
        },
        J::Array(items) => J::Array(items.iter().map(|v| with_stable_paths(v, spelled)).collect()),
        J::Object(map) => J::Object(map.iter().map(|(k, v)| (k.clone(), with_stable_paths(v, spelled))).collect()),
        other => other.clone(),
    }
}
