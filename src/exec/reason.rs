//! Why a node has to run.

use std::fmt;

use super::lastrun::NodeRecord;

#[derive(Clone, Debug, PartialEq)]
pub enum Reason {
    Forced,
    NeverRun,
    KindVersionChanged {
        old: u32,
        new: u32,
    },
    /// The source the kind's code reaches (or a dependency version) changed.
    CodeChanged,
    /// What of the machine the node depends on changed (say, the rasteriser backend).
    EnvironmentChanged {
        old: String,
        new: String,
    },
    ParamChanged {
        name: String,
        old: String,
        new: String,
    },
    InputChanged {
        port: String,
        from: String,
    },
    InputFileChanged {
        path: String,
    },
    InputFileMissing {
        path: String,
    },
    UpstreamWillRun {
        nodes: Vec<String>,
    },
    OutputFileMissing {
        path: String,
    },
    OutputFileChanged {
        path: String,
    },
    ObjectMissing {
        port: String,
    },
    /// Same key as last time but no usable entry (gc'd or cleaned).
    NotInCache,
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::Forced => write!(f, "forced"),
            Reason::NeverRun => write!(f, "never run"),
            Reason::KindVersionChanged { old, new } => {
                write!(f, "kind version changed {old} -> {new}")
            }
            Reason::CodeChanged => write!(f, "node code changed"),
            Reason::EnvironmentChanged { old, new } => write!(f, "environment {old} -> {new}"),
            Reason::ParamChanged { name, old, new } => write!(f, "param {name}: {old} -> {new}"),
            Reason::InputChanged { port, from } => write!(f, "input {port} (from {from}) changed"),
            Reason::InputFileChanged { path } => write!(f, "input file {path} changed"),
            Reason::InputFileMissing { path } => write!(f, "input file {path} is missing"),
            Reason::UpstreamWillRun { nodes } => {
                write!(f, "upstream will run: {}", nodes.join(", "))
            }
            Reason::OutputFileMissing { path } => write!(f, "output file {path} is missing"),
            Reason::OutputFileChanged { path } => write!(f, "output file {path} changed"),
            Reason::ObjectMissing { port } => write!(f, "cached output {port} is missing"),
            Reason::NotInCache => write!(f, "not in cache"),
        }
    }
}

/// Explain a key miss by comparing what the key is made of now with the
/// node's last record. `from` names the node feeding each input port.
pub fn diff(last: Option<&NodeRecord>, now: &NodeRecord, from: &dyn Fn(&str) -> String) -> Vec<Reason> {
    let Some(last) = last else {
        return vec![Reason::NeverRun];
    };
    let mut out = Vec::new();
    if last.kind != now.kind {
        return vec![Reason::NeverRun];
    }
    if last.version != now.version {
        out.push(Reason::KindVersionChanged { old: last.version, new: now.version });
    }
    if last.code != now.code {
        out.push(Reason::CodeChanged);
    }
    if last.environment != now.environment {
        let show = |e: &Option<String>| e.clone().unwrap_or_else(|| "none".to_string());
        out.push(Reason::EnvironmentChanged { old: show(&last.environment), new: show(&now.environment) });
    }
    diff_json("", &last.params, &now.params, &mut out);
    let ports: std::collections::BTreeSet<&String> = last.inputs.keys().chain(now.inputs.keys()).collect();
    for port in ports {
        if last.inputs.get(port) != now.inputs.get(port) {
            out.push(Reason::InputChanged { port: port.clone(), from: from(port) });
        }
    }
    for (path, hash) in &now.files {
        if hash == MISSING_FILE {
            out.push(Reason::InputFileMissing { path: path.clone() });
        } else if last.files.get(path) != Some(hash) {
            out.push(Reason::InputFileChanged { path: path.clone() });
        }
    }
    if out.is_empty() {
        out.push(Reason::NotInCache);
    }
    out
}

/// Key component for an input file that does not exist.
pub const MISSING_FILE: &str = "missing";

fn diff_json(path: &str, old: &serde_json::Value, new: &serde_json::Value, out: &mut Vec<Reason>) {
    use serde_json::Value as J;
    if let (J::Object(a), J::Object(b)) = (old, new) {
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        for k in keys {
            let sub = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
            let null = J::Null;
            diff_json(&sub, a.get(k).unwrap_or(&null), b.get(k).unwrap_or(&null), out);
        }
    } else if old != new {
        let name = if path.is_empty() { "params".to_string() } else { path.to_string() };
        out.push(Reason::ParamChanged { name, old: old.to_string(), new: new.to_string() });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;
    use std::collections::BTreeMap;

    fn rec(params: serde_json::Value, input: &str, file: &str) -> NodeRecord {
        NodeRecord {
            kind: "resize".into(),
            version: 1,
            code: "c1".into(),
            key: String::new(),
            params,
            inputs: BTreeMap::from([("image".into(), input.into())]),
            files: BTreeMap::from([("/a.png".into(), file.into())]),
            environment: None,
        }
    }

    #[test]
    fn diff_names_what_changed() {
        let from = |_: &str| "photo".to_string();
        let old = rec(json!({"width": 64, "filter": "triangle"}), "h1", "f1");
        assert_eq!(diff(None, &old, &from), vec![Reason::NeverRun]);
        let now = rec(json!({"width": 32, "filter": "triangle"}), "h2", "f2");
        let reasons: Vec<String> = diff(Some(&old), &now, &from).iter().map(|r| r.to_string()).collect();
        assert_eq!(reasons, ["param width: 64 -> 32", "input image (from photo) changed", "input file /a.png changed"]);
        assert_eq!(diff(Some(&old), &old, &from), vec![Reason::NotInCache]);
        let gone = rec(json!({"width": 64, "filter": "triangle"}), "h1", MISSING_FILE);
        assert_eq!(diff(Some(&old), &gone, &from), vec![Reason::InputFileMissing { path: "/a.png".into() }]);
        let rebuilt = NodeRecord { code: "c2".into(), ..old.clone() };
        assert_eq!(diff(Some(&old), &rebuilt, &from), vec![Reason::CodeChanged]);
        let elsewhere = NodeRecord { environment: Some("raster=gpu".into()), ..old.clone() };
        let reasons: Vec<String> = diff(Some(&old), &elsewhere, &from).iter().map(|r| r.to_string()).collect();
        assert_eq!(reasons, ["environment none -> raster=gpu"]);
    }
}
