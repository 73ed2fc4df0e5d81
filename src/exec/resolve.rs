//! Deciding, for one node whose inputs are resolved, its cache key and
//! whether a usable entry exists. Shared by `run` and `plan`.

use std::collections::{BTreeMap, HashSet};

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
            Force::Nodes(ids) => {
                ids.contains(id) || id.match_indices('/').any(|(i, _)| ids.contains(&id[..i]))
            }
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
                let hash = self
                    .hasher
                    .hash_path(p)
                    .unwrap_or_else(|| MISSING_FILE.to_string());
                (p.to_string_lossy().into_owned(), hash)
            })
            .collect();
        let kind = node.kind.name();
        let version = node.kind.version();
        let key = node_key(&KeyInputs {
            kind,
            version,
            params: &node.params.canonical,
            inputs: &inputs,
            files: &files,
        });
        NodeRecord {
            kind: kind.to_string(),
            version,
            key,
            params: node.params.canonical.clone(),
            inputs,
            files,
        }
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
            if !entry
                .outputs
                .get(port.name)
                .is_some_and(|o| self.cache.object_ok(o))
            {
                return Lookup::Miss(vec![Reason::ObjectMissing {
                    port: port.name.to_string(),
                }]);
            }
        }
        for path in &node.output_files {
            let name = path.to_string_lossy().into_owned();
            match self.hasher.hash_path(path) {
                None => return Lookup::Miss(vec![Reason::OutputFileMissing { path: name }]),
                Some(h) if entry.output_files.get(&name) != Some(&h) => {
                    return Lookup::Miss(vec![Reason::OutputFileChanged { path: name }]);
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
