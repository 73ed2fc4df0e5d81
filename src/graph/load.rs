//! Loading: read graph files, bind graph params, inline subgraphs, resolve
//! links, check types, params and cycles, and build the [`FlatGraph`].
//!
//! Every subgraph instance is a *scope*: its node ids, the links feeding its
//! declared inputs (written in the including scope) and its declared outputs.
//! A link is resolved by walking scopes until it reaches a real node's output.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use iceg_nodes::value::{Span, Value, ValueKind, closest};
use iceg_nodes::{ArtifactType, NodeKind, Port};
use petgraph::graph::{DiGraph, NodeIndex};

use super::doc::{self, GraphDoc, INPUTS_NODE, LinkRef};
use super::error::{Diagnostic, GraphError};
use super::model::{FlatGraph, InputLink, NodeInstance};
use super::overwrite::{self, PathSite};
use super::schema::{self, ParamsInfo, PathRole};
use super::source::SourceFile;
use super::{params, ron};

/// A parsed graph file.
struct Loaded {
    file: Arc<SourceFile>,
    doc: GraphDoc,
    /// Folder relative paths in this file are resolved against.
    dir: PathBuf,
}

/// A graph param's value and where relative paths in it are resolved.
#[derive(Clone)]
pub(super) struct Bound {
    pub value: Value,
    pub origin: PathBuf,
}

pub(super) type Env = HashMap<String, Bound>;

enum Local {
    Real(usize),
    Sub(usize),
    /// Failed to load (already reported): links to it are not reported again.
    Broken,
}

struct Scope {
    loaded: Arc<Loaded>,
    prefix: String,
    parent: Option<usize>,
    locals: HashMap<String, Local>,
    /// Declared input name -> the link feeding it, written in the parent scope.
    input_links: HashMap<String, LinkRef>,
}

/// A real node before its params are parsed.
struct Draft {
    id: String,
    kind: Arc<dyn NodeKind>,
    info: Arc<KindInfo>,
    scope: usize,
    node: usize,
    params: Value,
    /// Spans of substituted `$param` values -> their path origin.
    origins: HashMap<Span, PathBuf>,
    /// False when `$param` substitution failed (already reported).
    params_ok: bool,
    inputs: Vec<InputLink>,
}

/// A kind's ports and schema facts, computed once per kind.
struct KindInfo {
    inputs: Vec<Port>,
    outputs: Vec<Port>,
    params: ParamsInfo,
}

struct Resolved {
    node: usize,
    port: String,
    ty: ArtifactType,
}

pub struct Loader {
    kinds: HashMap<&'static str, Arc<dyn NodeKind>>,
    infos: HashMap<&'static str, Arc<KindInfo>>,
    diags: Vec<Diagnostic>,
    files: Vec<PathBuf>,
    /// Parsed files by canonical path; `None` when the file failed to read or parse.
    parsed: HashMap<PathBuf, Option<Arc<Loaded>>>,
    /// Canonical paths of the files being inlined, outermost first.
    including: Vec<PathBuf>,
    scopes: Vec<Scope>,
    drafts: Vec<Draft>,
    /// Every resolved path param, to check that no output overwrites an input.
    path_sites: Vec<PathSite>,
}

impl Loader {
    pub fn new(kinds: Vec<Arc<dyn NodeKind>>) -> Loader {
        Loader {
            kinds: kinds.into_iter().map(|k| (k.name(), k)).collect(),
            infos: HashMap::new(),
            diags: Vec::new(),
            files: Vec::new(),
            parsed: HashMap::new(),
            including: Vec::new(),
            scopes: Vec::new(),
            drafts: Vec::new(),
            path_sites: Vec::new(),
        }
    }

    pub fn load(mut self, path: &Path, overrides: &[(String, String)]) -> Result<FlatGraph, GraphError> {
        let Some((root, canonical)) = self.read_file(path, None) else {
            return Err(GraphError::new(self.diags).with_files(self.files));
        };
        if let Some(key) = root.doc.inputs_key {
            let d = Diagnostic::at(
                &root.file,
                key,
                "declared here",
                "this graph declares inputs, so it can only run as a subgraph",
            )
            .with_help("include it from another graph with `(kind: \"this_file.ron\", inputs: { ... })`");
            self.diags.push(d);
        }
        let mut env = params::defaults(&root.doc, &root.dir);
        params::apply_overrides(&mut env, &root.doc, overrides, &mut self.diags);
        self.scopes.push(Scope {
            loaded: root,
            prefix: String::new(),
            parent: None,
            locals: HashMap::new(),
            input_links: HashMap::new(),
        });
        self.including.push(canonical);
        self.instantiate(0, &env);
        self.including.pop();
        self.link_all();
        self.check_cycles();
        let nodes = self.parse_all_params();
        let overwrites = overwrite::check(&self.path_sites, &self.files);
        self.diags.extend(overwrites);
        if !self.diags.is_empty() {
            // Read like a compiler: by file (in the order read), then by position.
            let order: HashMap<&PathBuf, usize> = self.files.iter().enumerate().map(|(i, f)| (f, i)).collect();
            let mut keyed: Vec<_> = std::mem::take(&mut self.diags)
                .into_iter()
                .map(|d| {
                    let key = d
                        .location()
                        .map(|(path, line, col)| (order.get(&path).copied().unwrap_or(usize::MAX), line, col));
                    (key, d)
                })
                .collect();
            keyed.sort_by_key(|(key, _)| *key);
            let diags = keyed.into_iter().map(|(_, d)| d).collect();
            return Err(GraphError::new(diags).with_files(self.files));
        }
        Ok(FlatGraph { root: path.to_path_buf(), files: self.files, nodes })
    }

    /// Read and parse a graph file once; `from` is the including node's `kind`.
    fn read_file(&mut self, path: &Path, from: Option<(&Arc<SourceFile>, Span)>) -> Option<(Arc<Loaded>, PathBuf)> {
        let report = |diags: &mut Vec<Diagnostic>, message: String| {
            diags.push(match from {
                Some((file, span)) => Diagnostic::at(file, span, "included here", message),
                None => Diagnostic::new(message),
            })
        };
        let canonical = match path.canonicalize() {
            Ok(c) => c,
            Err(e) => {
                report(&mut self.diags, format!("cannot read graph file {}: {e}", path.display()));
                return None;
            }
        };
        if let Some(done) = self.parsed.get(&canonical) {
            return done.clone().map(|l| (l, canonical));
        }
        let text = match std::fs::read(path) {
            Ok(bytes) => match String::from_utf8(bytes) {
                Ok(t) => t,
                Err(e) => {
                    let at = e.utf8_error().valid_up_to();
                    report(
                        &mut self.diags,
                        format!("graph file {} is not UTF-8 (bad byte at offset {at})", path.display()),
                    );
                    self.parsed.insert(canonical, None);
                    return None;
                }
            },
            Err(e) => {
                report(&mut self.diags, format!("cannot read graph file {}: {e}", path.display()));
                return None;
            }
        };
        self.files.push(path.to_path_buf());
        let file = Arc::new(SourceFile::new(path.to_path_buf(), text));
        let loaded = match ron::parse(&file.text) {
            Ok(value) => {
                let before = self.diags.len();
                let doc = doc::read(&value, &file, &mut self.diags);
                let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
                let ok = self.diags.len() == before || from.is_none();
                // An invalid subgraph is reported once, in its own file; its nodes are not inlined.
                ok.then(|| Arc::new(Loaded { file: file.clone(), doc, dir }))
            }
            Err(e) => {
                self.diags.push(Diagnostic::at(&file, e.span, "here", format!("syntax error: {}", e.message)));
                None
            }
        };
        if from.is_some() && loaded.is_none() {
            report(&mut self.diags, format!("subgraph {} is invalid", path.display()));
        }
        self.parsed.insert(canonical.clone(), loaded.clone());
        loaded.map(|l| (l, canonical))
    }

    fn kind_info(&mut self, kind: &Arc<dyn NodeKind>) -> Arc<KindInfo> {
        self.infos
            .entry(kind.name())
            .or_insert_with(|| {
                Arc::new(KindInfo {
                    inputs: kind.inputs(),
                    outputs: kind.outputs(),
                    params: schema::analyse(&kind.params_schema()),
                })
            })
            .clone()
    }

    /// Create the nodes of `scope` (recursing into subgraphs) with graph params `env`.
    fn instantiate(&mut self, scope: usize, env: &Env) {
        let loaded = self.scopes[scope].loaded.clone();
        let prefix = self.scopes[scope].prefix.clone();
        for (index, node) in loaded.doc.nodes.iter().enumerate() {
            let mut origins = HashMap::new();
            let before = self.diags.len();
            let params = params::substitute(&node.params, env, &loaded.file, &mut origins, &mut self.diags);
            let params_ok = self.diags.len() == before;
            let local = if node.kind.ends_with(".ron") {
                self.instantiate_subgraph(scope, index, params, &origins)
            } else if let Some(kind) = self.kinds.get(node.kind.as_str()).cloned() {
                let info = self.kind_info(&kind);
                self.drafts.push(Draft {
                    id: format!("{prefix}{}", node.id),
                    kind,
                    info,
                    scope,
                    node: index,
                    params,
                    origins,
                    params_ok,
                    inputs: Vec::new(),
                });
                Local::Real(self.drafts.len() - 1)
            } else {
                let help = closest(&node.kind, self.kinds.keys().copied()).map(|c| format!("did you mean `{c}`?"));
                let mut names: Vec<_> = self.kinds.keys().copied().collect();
                names.sort_unstable();
                let d = Diagnostic::at(
                    &loaded.file,
                    node.kind_span,
                    "unknown kind",
                    format!("unknown node kind `{}`", node.kind),
                )
                .with_help(help.unwrap_or_else(|| {
                    format!("known kinds: {}; a subgraph is a path ending in .ron", names.join(", "))
                }));
                self.diags.push(d);
                Local::Broken
            };
            self.scopes[scope].locals.insert(node.id.clone(), local);
        }
    }

    fn instantiate_subgraph(
        &mut self,
        scope: usize,
        index: usize,
        params: Value,
        origins: &HashMap<Span, PathBuf>,
    ) -> Local {
        let outer = self.scopes[scope].loaded.clone();
        let node = &outer.doc.nodes[index];
        let path = outer.dir.join(&node.kind);
        let Some((sub, canonical)) = self.read_file(&path, Some((&outer.file, node.kind_span))) else {
            return Local::Broken;
        };
        if let Some(pos) = self.including.iter().position(|p| *p == canonical) {
            let chain: Vec<String> = self.including[pos..]
                .iter()
                .chain(std::iter::once(&canonical))
                .map(|p| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned()))
                .collect();
            let msg = format!("subgraph {} includes itself: {}", path.display(), chain.join(" -> "));
            self.diags.push(Diagnostic::at(&outer.file, node.kind_span, "included again here", msg));
            return Local::Broken;
        }

        // Node params bind the subgraph's graph params.
        let mut env = params::defaults(&sub.doc, &sub.dir);
        let entries = match &params.kind {
            ValueKind::Map(entries) => entries.as_slice(),
            ValueKind::Unit => &[],
            other => {
                let msg = format!(
                    "params of subgraph node `{}` must be `(name: value, ...)`, found {}",
                    node.id,
                    other.describe()
                );
                self.diags.push(Diagnostic::at(&outer.file, params.span, "expected params", msg));
                &[]
            }
        };
        for (key, value) in entries {
            let name = key.as_str().unwrap_or_default();
            if sub.doc.param(name).is_none() {
                let known = sub.doc.params.iter().map(|p| p.name.as_str());
                let help = closest(name, known.clone()).map(|c| format!("did you mean `{c}`?"));
                let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
                let msg = format!(
                    "subgraph {} has no param `{name}` ({})",
                    node.kind,
                    if list.is_empty() {
                        "it has no params".to_string()
                    } else {
                        format!("its params: {}", list.join(", "))
                    }
                );
                self.diags.push(Diagnostic::at(&outer.file, key.span, "unknown param", msg).with_help_opt(help));
                continue;
            }
            let default = &sub.doc.param(name).expect("checked above").value;
            if !params::same_type(&default.kind, &value.kind) {
                let msg = format!(
                    "param `{name}` of subgraph {}: expected {} like its default, found {}",
                    node.kind,
                    default.kind.describe(),
                    value.kind.describe()
                );
                self.diags.push(Diagnostic::at(&outer.file, value.span, "wrong type", msg));
                continue;
            }
            let origin = origins.get(&value.span).cloned().unwrap_or_else(|| outer.dir.clone());
            env.insert(name.to_string(), Bound { value: value.clone(), origin });
        }

        // Node inputs feed the subgraph's declared inputs.
        let mut input_links = HashMap::new();
        for input in &node.inputs {
            if sub.doc.input(&input.name).is_none() {
                let known = sub.doc.inputs.iter().map(|p| p.name.as_str());
                let help = closest(&input.name, known.clone()).map(|c| format!("did you mean `{c}`?"));
                let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
                let msg = format!(
                    "subgraph {} has no input `{}` ({})",
                    node.kind,
                    input.name,
                    if list.is_empty() {
                        "it declares no inputs".to_string()
                    } else {
                        format!("its inputs: {}", list.join(", "))
                    }
                );
                self.diags.push(Diagnostic::at(&outer.file, input.name_span, "unknown input", msg).with_help_opt(help));
                continue;
            }
            input_links.insert(input.name.clone(), input.value.clone());
        }
        for declared in &sub.doc.inputs {
            if !input_links.contains_key(&declared.name) && !node.inputs.iter().any(|i| i.name == declared.name) {
                let msg = format!(
                    "node `{}` (subgraph {}) is missing input `{}` ({})",
                    node.id, node.kind, declared.name, declared.value
                );
                self.diags.push(Diagnostic::at(&outer.file, node.id_span, "this node", msg));
            }
        }

        let prefix = format!("{}{}/", self.scopes[scope].prefix, node.id);
        self.scopes.push(Scope { loaded: sub, prefix, parent: Some(scope), locals: HashMap::new(), input_links });
        let child = self.scopes.len() - 1;
        self.including.push(canonical);
        self.instantiate(child, &env);
        self.including.pop();
        Local::Sub(child)
    }

    /// Follow `link`, written in `scope`, to the real node output that feeds it.
    fn resolve(&self, scope: usize, link: &LinkRef) -> Result<Resolved, Option<Box<Diagnostic>>> {
        let mut scope = scope;
        let mut link = link.clone();
        // Each hop moves one scope up or down; more hops than that means a loop.
        for _ in 0..=2 * self.scopes.len() + 1 {
            let sc = &self.scopes[scope];
            let file = &sc.loaded.file;
            if link.node == INPUTS_NODE {
                let Some(parent) = sc.parent else {
                    if sc.loaded.doc.inputs_key.is_some() {
                        return Err(None);
                    }
                    let msg = format!(
                        "link \"{}\": `in` names a subgraph's inputs, and this graph declares none",
                        link.text()
                    );
                    return Err(Some(Box::new(Diagnostic::at(file, link.span, "no graph inputs", msg))));
                };
                if sc.loaded.doc.input(&link.port).is_none() {
                    let known = sc.loaded.doc.inputs.iter().map(|i| i.name.as_str());
                    let help = closest(&link.port, known).map(|c| format!("did you mean `in.{c}`?"));
                    let msg = format!("link \"{}\": this graph declares no input `{}`", link.text(), link.port);
                    return Err(Some(Box::new(
                        Diagnostic::at(file, link.span, "unknown graph input", msg).with_help_opt(help),
                    )));
                }
                // Unfed inputs were reported where the subgraph is included.
                link = sc.input_links.get(&link.port).ok_or(None)?.clone();
                scope = parent;
                continue;
            }
            match sc.locals.get(&link.node) {
                None => {
                    let mut names: Vec<&str> = sc.locals.keys().map(String::as_str).collect();
                    if sc.parent.is_some() {
                        names.push(INPUTS_NODE);
                    }
                    let help = closest(&link.node, names.iter().copied()).map(|c| format!("did you mean `{c}`?"));
                    let msg = format!("link \"{}\": there is no node `{}`", link.text(), link.node);
                    return Err(Some(Box::new(
                        Diagnostic::at(file, link.span, "unknown node", msg).with_help_opt(help),
                    )));
                }
                Some(Local::Broken) => return Err(None),
                Some(Local::Real(i)) => {
                    let d = &self.drafts[*i];
                    return match d.info.outputs.iter().find(|p| p.name == link.port) {
                        Some(p) => Ok(Resolved { node: *i, port: link.port.clone(), ty: p.ty }),
                        None => {
                            let known = d.info.outputs.iter().map(|p| p.name);
                            let help = closest(&link.port, known.clone())
                                .map(|c| format!("did you mean `{}.{c}`?", link.node));
                            let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
                            let msg = format!(
                                "link \"{}\": node `{}` ({}) has no output `{}` ({})",
                                link.text(),
                                link.node,
                                d.kind.name(),
                                link.port,
                                if list.is_empty() {
                                    "it has no outputs".into()
                                } else {
                                    format!("its outputs: {}", list.join(", "))
                                }
                            );
                            Err(Some(Box::new(
                                Diagnostic::at(file, link.span, "unknown output", msg).with_help_opt(help),
                            )))
                        }
                    };
                }
                Some(Local::Sub(t)) => {
                    let sub = &self.scopes[*t].loaded;
                    match sub.doc.output(&link.port) {
                        Some(out) => {
                            link = out.value.clone();
                            scope = *t;
                        }
                        None => {
                            let known = sub.doc.outputs.iter().map(|o| o.name.as_str());
                            let help = closest(&link.port, known.clone())
                                .map(|c| format!("did you mean `{}.{c}`?", link.node));
                            let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
                            let msg = format!(
                                "link \"{}\": subgraph `{}` ({}) has no output `{}` ({})",
                                link.text(),
                                link.node,
                                sub.file.path.display(),
                                link.port,
                                if list.is_empty() {
                                    "it declares no outputs".into()
                                } else {
                                    format!("its outputs: {}", list.join(", "))
                                }
                            );
                            return Err(Some(Box::new(
                                Diagnostic::at(file, link.span, "unknown output", msg).with_help_opt(help),
                            )));
                        }
                    }
                }
            }
        }
        let msg = format!("link \"{}\" loops through subgraph inputs and outputs", link.text());
        Err(Some(Box::new(Diagnostic::at(&self.scopes[scope].loaded.file, link.span, "loops", msg))))
    }

    /// The type a link delivers as seen where it is written: a subgraph input's declared type.
    fn visible_type(&self, scope: usize, link: &LinkRef, resolved: &Resolved) -> ArtifactType {
        if link.node == INPUTS_NODE
            && let Some(input) = self.scopes[scope].loaded.doc.input(&link.port)
        {
            return input.value;
        }
        resolved.ty
    }

    fn type_mismatch(
        &self,
        scope: usize,
        link: &LinkRef,
        from: ArtifactType,
        to: ArtifactType,
        target: String,
    ) -> Diagnostic {
        let msg = format!("type mismatch: \"{}\" is {from}, but {target} takes {to}", link.text());
        Diagnostic::at(&self.scopes[scope].loaded.file, link.span, format!("this is {from}"), msg)
    }

    fn link_all(&mut self) {
        let mut diags = Vec::new();
        for i in 0..self.drafts.len() {
            let d = &self.drafts[i];
            let scope = d.scope;
            let loaded = self.scopes[scope].loaded.clone();
            let node = &loaded.doc.nodes[d.node];
            let mut links = Vec::new();
            for input in &node.inputs {
                let Some(port) = d.info.inputs.iter().find(|p| p.name == input.name) else {
                    let known = d.info.inputs.iter().map(|p| p.name);
                    let help = closest(&input.name, known.clone()).map(|c| format!("did you mean `{c}`?"));
                    let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
                    let msg = format!(
                        "node `{}` ({}) has no input `{}` ({})",
                        node.id,
                        d.kind.name(),
                        input.name,
                        if list.is_empty() {
                            "it takes no inputs".into()
                        } else {
                            format!("its inputs: {}", list.join(", "))
                        }
                    );
                    diags.push(Diagnostic::at(&loaded.file, input.name_span, "unknown input", msg).with_help_opt(help));
                    continue;
                };
                match self.resolve(scope, &input.value) {
                    Ok(r) => {
                        let seen = self.visible_type(scope, &input.value, &r);
                        if seen != port.ty {
                            let target = format!("input `{}` of `{}` ({})", port.name, node.id, d.kind.name());
                            diags.push(self.type_mismatch(scope, &input.value, seen, port.ty, target));
                        }
                        links.push(InputLink { port: port.name.to_string(), from: r.node, from_port: r.port });
                    }
                    Err(e) => diags.extend(e.map(|d| *d)),
                }
            }
            for port in d.info.inputs.iter().filter(|p| p.required) {
                if !node.inputs.iter().any(|i| i.name == port.name) {
                    let msg = format!(
                        "node `{}` ({}) is missing required input `{}` ({})",
                        node.id,
                        d.kind.name(),
                        port.name,
                        port.ty
                    );
                    let d = Diagnostic::at(&loaded.file, node.id_span, "this node", msg)
                        .with_help(format!("add `inputs: {{ \"{}\": \"other_node.port\" }}`", port.name));
                    diags.push(d);
                }
            }
            self.drafts[i].inputs = links;
        }
        // Subgraph boundaries: what feeds each declared input, and every declared output.
        for s in 0..self.scopes.len() {
            if let Some(parent) = self.scopes[s].parent {
                let sub = self.scopes[s].loaded.clone();
                for input in &sub.doc.inputs {
                    if let Some(link) = self.scopes[s].input_links.get(&input.name) {
                        match self.resolve(parent, link) {
                            Ok(r) => {
                                let seen = self.visible_type(parent, link, &r);
                                if seen != input.value {
                                    let target =
                                        format!("subgraph input `{}` of {}", input.name, sub.file.path.display());
                                    diags.push(self.type_mismatch(parent, link, seen, input.value, target));
                                }
                            }
                            Err(e) => diags.extend(e.map(|d| *d)),
                        }
                    }
                }
            }
            let outputs = self.scopes[s].loaded.clone();
            for out in &outputs.doc.outputs {
                if let Err(Some(e)) = self.resolve(s, &out.value) {
                    diags.push(*e);
                }
            }
        }
        self.diags.extend(diags);
    }

    fn check_cycles(&mut self) {
        let mut g: DiGraph<(), ()> = DiGraph::with_capacity(self.drafts.len(), self.drafts.len());
        for _ in &self.drafts {
            g.add_node(());
        }
        for (i, d) in self.drafts.iter().enumerate() {
            for l in &d.inputs {
                g.add_edge(NodeIndex::new(l.from), NodeIndex::new(i), ());
            }
        }
        let mut cycles = Vec::new();
        // kosaraju_scc walks with explicit stacks; petgraph's tarjan_scc recurses per node.
        for scc in petgraph::algo::kosaraju_scc(&g) {
            let first = scc.iter().copied().min().expect("components are never empty");
            if scc.len() > 1 || g.contains_edge(first, first) {
                cycles.push(cycle_through(&g, &scc, first));
            }
        }
        cycles.sort();
        for cycle in cycles {
            let names: Vec<&str> = cycle.iter().chain(cycle.first()).map(|&i| self.drafts[i].id.as_str()).collect();
            let head = &self.drafts[cycle[0]];
            let loaded = &self.scopes[head.scope].loaded;
            let node = &loaded.doc.nodes[head.node];
            let msg = format!("cycle: {}", names.join(" -> "));
            let mut d = Diagnostic::at(&loaded.file, node.id_span, "this node depends on itself", msg);
            // The message names every node; labels beyond a screenful only slow
            // miette's drawing down (a 10,000-node cycle took seconds).
            const MAX_CYCLE_LABELS: usize = 16;
            for &i in cycle[1..].iter().take(MAX_CYCLE_LABELS) {
                let other = &self.drafts[i];
                if other.scope == head.scope {
                    d = d.with_label(loaded.doc.nodes[other.node].id_span, "on the cycle");
                }
            }
            self.diags.push(d.with_help("a node's inputs must not depend on its own outputs"));
        }
    }

    fn parse_all_params(&mut self) -> Vec<NodeInstance> {
        let drafts = std::mem::take(&mut self.drafts);
        let mut nodes = Vec::with_capacity(drafts.len());
        for d in drafts {
            let loaded = self.scopes[d.scope].loaded.clone();
            let file = &loaded.file;
            let node = &loaded.doc.nodes[d.node];
            if !d.params_ok {
                continue;
            }
            let before = self.diags.len();
            let mut params = d.params;
            // Schema ranges are checked on the raw numbers, before the kind parses them,
            // so every kind reports them the same way; a value of the wrong type is
            // left to the deserialiser.
            for (field, range) in &d.info.params.ranges {
                let Some(v) = params.field(field) else {
                    continue;
                };
                let x = match v.kind {
                    ValueKind::Int(i) => i as f64,
                    ValueKind::Float(f) => f,
                    _ => continue,
                };
                if let Some(why) = range.violation(x) {
                    let msg = format!(
                        "param `{field}` of `{}` ({}) is out of range: {} {why}",
                        node.id,
                        d.kind.name(),
                        fmt_number(&v.kind)
                    );
                    self.diags.push(Diagnostic::at(file, v.span, why.clone(), msg));
                }
            }
            let (input_files, output_files) =
                self.resolve_paths(&mut params, &d.info.params, &d.origins, &loaded.dir, file, &d.id);
            if self.diags.len() > before {
                continue;
            }
            match d.kind.parse_params(&params) {
                Ok(parsed) => nodes.push(NodeInstance {
                    id: d.id,
                    kind: d.kind,
                    params: parsed,
                    inputs: d.inputs,
                    input_files,
                    output_files,
                }),
                Err(e) => {
                    let msg = format!("invalid params for `{}` ({}): {}", node.id, d.kind.name(), e.message);
                    self.diags.push(Diagnostic::at(file, e.span.unwrap_or(params.span), e.message, msg));
                }
            }
        }
        nodes
    }

    /// Rewrite relative path params against their origin folder; return (inputs, outputs).
    fn resolve_paths(
        &mut self,
        params: &mut Value,
        info: &ParamsInfo,
        origins: &HashMap<Span, PathBuf>,
        dir: &Path,
        file: &Arc<SourceFile>,
        node_id: &str,
    ) -> (Vec<PathBuf>, Vec<PathBuf>) {
        let (mut inputs, mut outputs) = (Vec::new(), Vec::new());
        let ValueKind::Map(entries) = &mut params.kind else {
            return (inputs, outputs);
        };
        for (key, value) in entries.iter_mut() {
            let Some(role) = info.paths.iter().find(|(f, _)| Some(f.as_str()) == key.as_str()).map(|p| p.1) else {
                continue;
            };
            let list_origin = origins.get(&value.span).cloned();
            let items: Vec<&mut Value> = match &mut value.kind {
                ValueKind::List(items) => items.iter_mut().collect(),
                _ => vec![value],
            };
            for item in items {
                let span = item.span;
                let ValueKind::Str(s) = &mut item.kind else {
                    continue;
                };
                // "" names no file: it stays empty, and the kind says what none means.
                if s.is_empty() {
                    continue;
                }
                let base =
                    origins.get(&span).cloned().or_else(|| list_origin.clone()).unwrap_or_else(|| dir.to_path_buf());
                let resolved = base.join(&*s);
                match resolved.to_str() {
                    Some(r) => *s = r.to_string(),
                    None => {
                        let msg = format!("path {} is not valid UTF-8", resolved.display());
                        self.diags.push(Diagnostic::at(file, span, "this path", msg));
                        continue;
                    }
                }
                // A missing input is a graph error like any other: found before anything runs.
                if role == PathRole::Input && !resolved.exists() {
                    let msg = format!("input file {} of `{node_id}` does not exist", resolved.display());
                    self.diags.push(Diagnostic::at(file, span, "no such file or folder", msg));
                    continue;
                }
                self.path_sites.push(PathSite {
                    path: resolved.clone(),
                    role,
                    node: node_id.to_string(),
                    file: file.clone(),
                    span,
                });
                match role {
                    PathRole::Input => inputs.push(resolved),
                    PathRole::Output => outputs.push(resolved),
                }
            }
        }
        (inputs, outputs)
    }
}

fn fmt_number(v: &ValueKind) -> String {
    match v {
        ValueKind::Int(i) => i.to_string(),
        ValueKind::Float(f) => f.to_string(),
        _ => String::new(),
    }
}

/// One cycle inside a strongly connected component, starting at `start`, in data-flow order.
fn cycle_through(g: &DiGraph<(), ()>, scc: &[NodeIndex], start: NodeIndex) -> Vec<usize> {
    let members: HashSet<NodeIndex> = scc.iter().copied().collect();
    let mut came_from: HashMap<NodeIndex, NodeIndex> = HashMap::new();
    let mut queue = std::collections::VecDeque::from([start]);
    let mut last = None;
    'search: while let Some(n) = queue.pop_front() {
        let mut next: Vec<NodeIndex> = g.neighbors(n).filter(|m| members.contains(m)).collect();
        next.sort();
        for m in next {
            if m == start {
                last = Some(n);
                break 'search;
            }
            if m != start && !came_from.contains_key(&m) {
                came_from.insert(m, n);
                queue.push_back(m);
            }
        }
    }
    let mut path = vec![];
    let mut at = last.expect("a strongly connected component has a cycle through each member");
    while at != start {
        path.push(at.index());
        at = came_from[&at];
    }
    path.push(start.index());
    path.reverse();
    path
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceg_nodes::node::Kind;
    use iceg_nodes::{Inputs, Node, Outputs, RunContext};
    use schemars::JsonSchema;
    use serde::{Deserialize, Serialize};

    #[derive(Serialize, Deserialize, JsonSchema)]
    #[serde(deny_unknown_fields)]
    struct NoParams {}

    /// Produces Json; `take_image` below consumes an Image.
    struct MakeJson;
    impl Node for MakeJson {
        type Params = NoParams;
        const NAME: &'static str = "make_json";
        const VERSION: u32 = 1;
        const DOC: &'static str = "test";
        fn inputs() -> Vec<Port> {
            vec![]
        }
        fn outputs() -> Vec<Port> {
            vec![Port::output("doc", ArtifactType::Json, "")]
        }
        fn run(_: &NoParams, _: &Inputs, _: &RunContext) -> anyhow::Result<Outputs> {
            Ok(Outputs::new())
        }
    }

    struct TakeImage;
    impl Node for TakeImage {
        type Params = NoParams;
        const NAME: &'static str = "take_image";
        const VERSION: u32 = 1;
        const DOC: &'static str = "test";
        fn inputs() -> Vec<Port> {
            vec![Port::required("image", ArtifactType::Image, ""), Port::optional("extra", ArtifactType::Json, "")]
        }
        fn outputs() -> Vec<Port> {
            vec![Port::output("image", ArtifactType::Image, "")]
        }
        fn run(_: &NoParams, _: &Inputs, _: &RunContext) -> anyhow::Result<Outputs> {
            Ok(Outputs::new())
        }
    }

    struct MakeImage;
    impl Node for MakeImage {
        type Params = NoParams;
        const NAME: &'static str = "make_image";
        const VERSION: u32 = 1;
        const DOC: &'static str = "test";
        fn inputs() -> Vec<Port> {
            vec![]
        }
        fn outputs() -> Vec<Port> {
            vec![Port::output("image", ArtifactType::Image, "")]
        }
        fn run(_: &NoParams, _: &Inputs, _: &RunContext) -> anyhow::Result<Outputs> {
            Ok(Outputs::new())
        }
    }

    fn kinds() -> Vec<Arc<dyn NodeKind>> {
        vec![Kind::<MakeJson>::shared(), Kind::<TakeImage>::shared(), Kind::<MakeImage>::shared()]
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn output_feeding_an_input_of_another_type_names_both() {
        let dir = tempfile::tempdir().unwrap();
        let text = "(nodes: {\n \"j\": (kind: \"make_json\"),\n \"t\": (kind: \"take_image\", inputs: { \"image\": \"j.doc\", \"extra\": \"j.doc\" }),\n})";
        let path = write(dir.path(), "g.ron", text);
        let e = Loader::new(kinds()).load(&path, &[]).err().expect("type mismatch");
        let lines: Vec<String> = e.diagnostics().iter().map(|d| d.line()).collect();
        assert_eq!(
            lines,
            [format!(
                "{}:3:47: type mismatch: \"j.doc\" is Json, but input `image` of `t` (take_image) takes Image",
                path.display()
            )]
        );
    }

    const INNER: &str = r#"(inputs: { "x": "Image" }, nodes: { "t": (kind: "take_image", inputs: { "image": "in.x" }) }, outputs: { "same": "in.x", "done": "t.image" })"#;
    const MIDDLE: &str = r#"(inputs: { "x": "Image" }, nodes: { "deep": (kind: "inner.ron", inputs: { "x": "in.x" }) }, outputs: { "out": "deep.done", "raw": "deep.same" })"#;

    fn links(g: &FlatGraph, id: &str) -> Vec<(String, String, String)> {
        let n = g.nodes.iter().find(|n| n.id == id).unwrap_or_else(|| panic!("no node {id}"));
        let mut l: Vec<_> =
            n.inputs.iter().map(|l| (l.port.clone(), g.nodes[l.from].id.clone(), l.from_port.clone())).collect();
        l.sort();
        l
    }
    fn link(port: &str, from: &str, from_port: &str) -> (String, String, String) {
        (port.into(), from.into(), from_port.into())
    }

    #[test]
    fn nested_subgraphs_and_pass_through_outputs_flatten() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "inner.ron", INNER);
        write(dir.path(), "middle.ron", MIDDLE);
        let root = write(
            dir.path(),
            "root.ron",
            r#"(nodes: {
                "src": (kind: "make_image"),
                "m": (kind: "middle.ron", inputs: { "x": "src.image" }),
                "raw": (kind: "take_image", inputs: { "image": "m.raw" }),
                "done": (kind: "take_image", inputs: { "image": "m.out" }),
            })"#,
        );
        let g = Loader::new(kinds()).load(&root, &[]).unwrap_or_else(|e| panic!("{e}"));
        let ids: Vec<&str> = g.nodes.iter().map(|n| n.id.as_str()).collect();
        assert_eq!(ids, ["src", "m/deep/t", "raw", "done"]);
        assert_eq!(links(&g, "m/deep/t"), [link("image", "src", "image")]);
        // `m.raw` passes `src.image` straight through two levels.
        assert_eq!(links(&g, "raw"), [link("image", "src", "image")]);
        assert_eq!(links(&g, "done"), [link("image", "m/deep/t", "image")]);
        assert_eq!(g.files.len(), 3);
    }

    #[test]
    fn cycles_through_subgraph_levels_name_flattened_ids() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "inner.ron", INNER);
        write(dir.path(), "middle.ron", MIDDLE);
        let root = write(
            dir.path(),
            "root.ron",
            r#"(nodes: {
                "m": (kind: "middle.ron", inputs: { "x": "first.image" }),
                "first": (kind: "take_image", inputs: { "image": "other.image" }),
                "other": (kind: "take_image", inputs: { "image": "m.out" }),
            })"#,
        );
        let e = Loader::new(kinds()).load(&root, &[]).err().expect("cycle");
        let msgs: Vec<&str> = e.diagnostics().iter().map(|d| d.message.as_str()).collect();
        assert_eq!(msgs, ["cycle: m/deep/t -> other -> first -> m/deep/t"]);
        // A node fed by itself through a pass-through output.
        let root = write(
            dir.path(),
            "root.ron",
            r#"(nodes: { "a": (kind: "take_image", inputs: { "image": "m.raw" }), "m": (kind: "middle.ron", inputs: { "x": "a.image" }) })"#,
        );
        let e = Loader::new(kinds()).load(&root, &[]).err().expect("self cycle");
        let msgs: Vec<&str> = e.diagnostics().iter().map(|d| d.message.as_str()).collect();
        assert_eq!(msgs, ["cycle: a -> a"]);
    }

    #[test]
    fn subgraph_boundary_errors() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "inner.ron", INNER);
        write(
            dir.path(),
            "typed.ron",
            r#"(params: { "level": 1, "scale": 1.0 }, nodes: { "m": (kind: "make_json") })"#,
        );
        let root = write(
            dir.path(),
            "root.ron",
            r#"(nodes: {
                "j": (kind: "make_json"),
                "a": (kind: "inner.ron", inputs: { "x": "j.doc", "y": "j.doc" }, params: (size: 3)),
                "typed": (kind: "typed.ron", params: (level: "high", scale: 2)),
                "b": (kind: "inner.ron"),
                "c": (kind: "take_image", inputs: { "image": "a.nope" }),
            })"#,
        );
        let e = Loader::new(kinds()).load(&root, &[]).err().expect("invalid");
        let msgs: Vec<&str> = e.diagnostics().iter().map(|d| d.message.as_str()).collect();
        for expected in [
            "subgraph inner.ron has no param `size` (it has no params)",
            "subgraph inner.ron has no input `y` (its inputs: `x`)",
            "node `b` (subgraph inner.ron) is missing input `x` (Image)",
            "param `level` of subgraph typed.ron: expected integer like its default, found string",
        ] {
            assert!(msgs.contains(&expected), "{expected:?} not in {msgs:?}");
        }
        assert!(
            msgs.iter().any(|m| m.starts_with("type mismatch: \"j.doc\" is Json, but subgraph input `x` of")),
            "{msgs:?}"
        );
        assert!(
            msgs.iter().any(|m| m.starts_with("link \"a.nope\": subgraph `a`")
                && m.ends_with("has no output `nope` (its outputs: `same`, `done`)")),
            "{msgs:?}"
        );
    }
}
