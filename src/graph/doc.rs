//! The shape of one graph file, read from its parsed [`Value`] with every
//! name and link kept with its span. Structural mistakes become diagnostics;
//! the offending entry is skipped so later checks still run.

use std::collections::HashMap;
use std::sync::Arc;

use iceg_nodes::ArtifactType;
use iceg_nodes::value::{Span, Value, ValueKind, closest};

use super::error::Diagnostic;
use super::source::SourceFile;

/// The node id that names a subgraph's declared inputs in its links.
pub const INPUTS_NODE: &str = "in";

/// `"node.port"` as written in `inputs:` or `outputs:`.
#[derive(Clone, Debug)]
pub struct LinkRef {
    pub node: String,
    pub port: String,
    pub span: Span,
}

impl LinkRef {
    pub fn text(&self) -> String {
        format!("{}.{}", self.node, self.port)
    }
}

#[derive(Clone, Debug)]
pub struct Named<T> {
    pub name: String,
    pub name_span: Span,
    pub value: T,
}

#[derive(Debug)]
pub struct NodeDoc {
    pub id: String,
    pub id_span: Span,
    pub kind: String,
    pub kind_span: Span,
    pub inputs: Vec<Named<LinkRef>>,
    /// A struct-like value (`Unit` when absent, spanning the whole node).
    pub params: Value,
}

#[derive(Debug, Default)]
pub struct GraphDoc {
    pub params: Vec<Named<Value>>,
    pub inputs: Vec<Named<ArtifactType>>,
    /// Span of the `inputs` key, when the graph declares inputs.
    pub inputs_key: Option<Span>,
    pub nodes: Vec<NodeDoc>,
    pub outputs: Vec<Named<LinkRef>>,
}

impl GraphDoc {
    pub fn param(&self, name: &str) -> Option<&Named<Value>> {
        self.params.iter().find(|p| p.name == name)
    }
    pub fn input(&self, name: &str) -> Option<&Named<ArtifactType>> {
        self.inputs.iter().find(|p| p.name == name)
    }
    pub fn output(&self, name: &str) -> Option<&Named<LinkRef>> {
        self.outputs.iter().find(|p| p.name == name)
    }
}

const GRAPH_FIELDS: [&str; 4] = ["params", "inputs", "nodes", "outputs"];
const NODE_FIELDS: [&str; 3] = ["kind", "inputs", "params"];

struct Reader<'a> {
    file: &'a Arc<SourceFile>,
    diags: &'a mut Vec<Diagnostic>,
}

pub fn read(value: &Value, file: &Arc<SourceFile>, diags: &mut Vec<Diagnostic>) -> GraphDoc {
    let mut r = Reader { file, diags };
    let mut doc = GraphDoc::default();
    let Some(fields) = r.string_map(value, "graph field", &GRAPH_FIELDS) else {
        return doc;
    };
    let mut has_nodes = false;
    for (name, name_span, v) in fields {
        match name {
            "params" => {
                for (n, s, p) in r.string_map(v, "graph param", &[]).unwrap_or_default() {
                    doc.params.push(Named { name: n.to_string(), name_span: s, value: p.clone() });
                }
            }
            "inputs" => {
                doc.inputs_key = Some(name_span);
                for (n, s, ty) in r.string_map(v, "graph input", &[]).unwrap_or_default() {
                    if let Some(ty) = r.artifact_type(ty) {
                        doc.inputs.push(Named { name: n.to_string(), name_span: s, value: ty });
                    }
                }
            }
            "nodes" => {
                has_nodes = true;
                for (id, id_span, node) in r.string_map(v, "node id", &[]).unwrap_or_default() {
                    if r.node_id_ok(id, id_span)
                        && let Some(n) = r.node(id, id_span, node)
                    {
                        doc.nodes.push(n);
                    }
                }
            }
            "outputs" => {
                for (n, s, link) in r.string_map(v, "graph output", &[]).unwrap_or_default() {
                    if let Some(link) = r.link(link) {
                        doc.outputs.push(Named { name: n.to_string(), name_span: s, value: link });
                    }
                }
            }
            _ => unreachable!("string_map only returns known fields"),
        }
    }
    if !has_nodes {
        r.diags.push(
            Diagnostic::at(file, value.span, "this graph", "graph has no `nodes` field")
                .with_help("a graph file is `( nodes: { \"id\": (kind: \"...\", params: (...)) } )`"),
        );
    }
    doc
}

impl Reader<'_> {
    fn error(&mut self, span: Span, label: &str, message: String) {
        self.diags.push(Diagnostic::at(self.file, span, label, message));
    }

    /// Entries of a map or struct with string keys. Duplicate keys are reported
    /// (and the repeat dropped); with `allowed` non-empty, other keys are too.
    fn string_map<'v>(
        &mut self,
        v: &'v Value,
        what: &str,
        allowed: &[&str],
    ) -> Option<Vec<(&'v str, Span, &'v Value)>> {
        let entries = match &v.kind {
            ValueKind::Map(entries) => entries.as_slice(),
            ValueKind::Unit => &[],
            other => {
                let msg = format!("expected a map of {what}s, found {}", other.describe());
                self.error(v.span, "expected `{ ... }` or `( ... )`", msg);
                return None;
            }
        };
        let mut seen: HashMap<&str, Span> = HashMap::with_capacity(entries.len());
        let mut out = Vec::with_capacity(entries.len());
        for (k, val) in entries {
            let Some(name) = k.as_str() else {
                let msg = format!("{what} must be a string, found {}", k.kind.describe());
                self.error(k.span, "expected a string", msg);
                continue;
            };
            if !allowed.is_empty() && !allowed.contains(&name) {
                let help = closest(name, allowed.iter().copied()).map(|c| format!("did you mean `{c}`?"));
                let list = allowed.iter().map(|a| format!("`{a}`")).collect::<Vec<_>>().join(", ");
                let d = Diagnostic::at(
                    self.file,
                    k.span,
                    "unknown",
                    format!("unknown {what} `{name}` (expected one of {list})"),
                );
                self.diags.push(d.with_help_opt(help));
                continue;
            }
            if let Some(&first) = seen.get(name) {
                let d = Diagnostic::at(self.file, k.span, "defined again here", format!("duplicate {what} `{name}`"))
                    .with_label(first, "first defined here");
                self.diags.push(d);
                continue;
            }
            seen.insert(name, k.span);
            out.push((name, k.span, val));
        }
        Some(out)
    }

    fn node_id_ok(&mut self, id: &str, span: Span) -> bool {
        let bad_char = id.chars().find(|c| matches!(c, '.' | '/' | '$') || c.is_whitespace());
        let problem = if id.is_empty() {
            "node id is empty".to_string()
        } else if id == INPUTS_NODE {
            format!("node id `{INPUTS_NODE}` is reserved (links `in.port` name a subgraph's inputs)")
        } else if let Some(c) = bad_char {
            format!("node id `{id}` contains `{}`; ids may not contain `.`, `/`, `$` or spaces", c.escape_debug())
        } else {
            return true;
        };
        self.error(span, "invalid id", problem);
        false
    }

    fn node(&mut self, id: &str, id_span: Span, v: &Value) -> Option<NodeDoc> {
        let fields = match &v.kind {
            ValueKind::Map(_) => self.string_map(v, "node field", &NODE_FIELDS)?,
            other => {
                let msg = format!(
                    "node `{id}` must be `(kind: \"...\", inputs: {{...}}, params: (...))`, found {}",
                    other.describe()
                );
                self.error(v.span, "expected a node", msg);
                return None;
            }
        };
        let mut kind = None;
        let mut inputs = Vec::new();
        let mut params = Value::new(ValueKind::Unit, v.span);
        for (name, _, fv) in fields {
            match name {
                "kind" => match fv.as_str() {
                    Some(k) => kind = Some((k.to_string(), fv.span)),
                    None => {
                        let msg = format!("node kind must be a string, found {}", fv.kind.describe());
                        self.error(fv.span, "expected a string", msg)
                    }
                },
                "inputs" => {
                    for (port, port_span, link) in self.string_map(fv, "input port", &[]).unwrap_or_default() {
                        if let Some(link) = self.link(link) {
                            inputs.push(Named { name: port.to_string(), name_span: port_span, value: link });
                        }
                    }
                }
                "params" => {
                    // Duplicate params are reported here, where the key spans are.
                    params = fv.clone();
                    if let ValueKind::Map(all) = &fv.kind {
                        let unique = self.string_map(fv, "param", &[]).unwrap_or_default();
                        if unique.len() != all.len() {
                            let entries = unique
                                .into_iter()
                                .map(|(k, s, v)| (Value::new(ValueKind::Str(k.into()), s), v.clone()))
                                .collect();
                            params = Value::new(ValueKind::Map(entries), fv.span);
                        }
                    }
                }
                _ => unreachable!("string_map only returns known fields"),
            }
        }
        let Some((kind, kind_span)) = kind else {
            self.error(id_span, "this node", format!("node `{id}` has no `kind`"));
            return None;
        };
        Some(NodeDoc { id: id.to_string(), id_span, kind, kind_span, inputs, params })
    }

    fn link(&mut self, v: &Value) -> Option<LinkRef> {
        let Some(text) = v.as_str() else {
            let msg = format!("a link must be a string \"node.port\", found {}", v.kind.describe());
            self.error(v.span, "expected \"node.port\"", msg);
            return None;
        };
        match text.split_once('.') {
            Some((node, port)) if !node.is_empty() && !port.is_empty() && !port.contains('.') => {
                Some(LinkRef { node: node.to_string(), port: port.to_string(), span: v.span })
            }
            _ => {
                self.error(v.span, "expected \"node.port\"", format!("link \"{text}\" must be \"node.port\""));
                None
            }
        }
    }

    fn artifact_type(&mut self, v: &Value) -> Option<ArtifactType> {
        let names = ArtifactType::ALL.map(|t| t.name());
        let found = v.as_str().and_then(|s| ArtifactType::ALL.into_iter().find(|t| t.name() == s));
        if found.is_none() {
            let what = v.as_str().map_or_else(|| v.kind.describe().to_string(), |s| format!("`{s}`"));
            let help = v.as_str().and_then(|s| closest(s, names)).map(|c| format!("did you mean `{c}`?"));
            let d = Diagnostic::at(
                self.file,
                v.span,
                "unknown type",
                format!("unknown artifact type {what} (expected one of {})", names.join(", ")),
            );
            self.diags.push(d.with_help_opt(help));
        }
        found
    }
}
