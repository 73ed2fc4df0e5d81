//! Per graph, what each node's key was made of the last time it resolved, so
//! `plan` can explain a miss (which param, input or file changed).

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::cache::Cache;

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct NodeRecord {
    pub kind: String,
    pub version: u32,
    /// The kind's code fingerprint (absent in records written before it existed).
    #[serde(default)]
    pub code: String,
    pub key: String,
    pub params: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub files: BTreeMap<String, String>,
    /// `NodeKind::environment` when the kind has one (absent in older records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<String>,
}

#[derive(Default, Serialize, Deserialize)]
pub struct LastRun {
    pub graph: String,
    pub nodes: BTreeMap<String, NodeRecord>,
}

fn record_path(cache: &Cache, graph: &Path) -> std::path::PathBuf {
    let abs = fs::canonicalize(graph).unwrap_or_else(|_| graph.to_path_buf());
    let id = blake3::hash(abs.as_os_str().as_encoded_bytes()).to_hex();
    cache.runs_dir().join(format!("{}.json", &id[..32]))
}

impl LastRun {
    /// The record for `graph`, empty when there is none or it is unreadable.
    pub fn load(cache: &Cache, graph: &Path) -> LastRun {
        fs::read(record_path(cache, graph)).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default()
    }

    /// Merge `nodes` into the stored record (re-read first, so a concurrent
    /// run's other nodes are kept) and write it atomically.
    pub fn update(cache: &Cache, graph: &Path, nodes: BTreeMap<String, NodeRecord>) -> Result<()> {
        let mut rec = LastRun::load(cache, graph);
        rec.graph = graph.to_string_lossy().into_owned();
        rec.nodes.extend(nodes);
        cache.write_atomic(&record_path(cache, graph), &serde_json::to_vec(&rec)?)
    }
}
