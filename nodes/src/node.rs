//! The node API. A node kind is one struct implementing [`Node`]: its name,
//! version, ports, a params struct (serde + schemars, doc comments become
//! `iceg nodes` help) and `run`. The engine sees kinds only as `dyn NodeKind`.

use std::any::Any;
use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::artifact::{Artifact, ArtifactKind, ArtifactType};
use crate::value::{ParamError, Value};

/// A typed input or output port.
#[derive(Clone, Debug)]
pub struct Port {
    pub name: &'static str,
    pub ty: ArtifactType,
    /// Inputs only: must the graph link it?
    pub required: bool,
    pub doc: &'static str,
}

impl Port {
    pub const fn required(name: &'static str, ty: ArtifactType, doc: &'static str) -> Port {
        Port { name, ty, required: true, doc }
    }
    pub const fn optional(name: &'static str, ty: ArtifactType, doc: &'static str) -> Port {
        Port { name, ty, required: false, doc }
    }
    pub const fn output(name: &'static str, ty: ArtifactType, doc: &'static str) -> Port {
        Port { name, ty, required: true, doc }
    }
}

/// How a running node reports progress. The engine turns it into bars or JSON events.
pub trait Progress: Send + Sync {
    /// Total number of steps of the current phase (0 = unknown).
    fn set_steps(&self, total: u64);
    /// Steps done so far (absolute), with a short status message (may be empty).
    fn step(&self, done: u64, message: &str);
    /// A free-form line (e.g. final PSNR).
    fn log(&self, message: &str);
}

/// A progress sink that drops everything (library use, tests).
pub struct NoProgress;
impl Progress for NoProgress {
    fn set_steps(&self, _: u64) {}
    fn step(&self, _: u64, _: &str) {}
    fn log(&self, _: &str) {}
}

/// How long a finished node took, as the engine measured it: for reports only (it never
/// enters a cache key, and a result must not depend on it).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NodeTiming {
    pub node: String,
    pub kind: String,
    /// Seconds of its computation (for a cache hit: of the run that made the entry).
    pub seconds: f64,
    pub cached: bool,
}

/// What a node gets besides inputs and params.
pub struct RunContext<'a> {
    pub progress: &'a dyn Progress,
    /// An empty folder private to this run of this node; removed afterwards.
    pub scratch: &'a Path,
    /// Every node this one depends on (transitively), finished, in graph order.
    pub upstream: &'a [NodeTiming],
}

/// Input artifacts by port name.
#[derive(Default, Clone)]
pub struct Inputs {
    map: BTreeMap<String, Arc<Artifact>>,
}

impl Inputs {
    pub fn insert(&mut self, port: impl Into<String>, a: Arc<Artifact>) {
        self.map.insert(port.into(), a);
    }

    pub fn raw(&self, port: &str) -> Option<&Artifact> {
        self.map.get(port).map(|a| a.as_ref())
    }

    /// A required input of type `T`; the engine has checked types already, so a
    /// mismatch here is a bug in the kind's port declaration.
    pub fn get<T: ArtifactKind>(&self, port: &str) -> Result<&T> {
        self.opt::<T>(port)?.with_context(|| format!("input '{port}' is not connected"))
    }

    pub fn opt<T: ArtifactKind>(&self, port: &str) -> Result<Option<&T>> {
        match self.map.get(port) {
            None => Ok(None),
            Some(a) => T::from_artifact(a)
                .map(Some)
                .with_context(|| format!("input '{port}' is {}, expected {}", a.ty(), T::TYPE)),
        }
    }
}

/// Output artifacts by port name, and the files the node wrote beyond its output-path params.
#[derive(Default, Debug)]
pub struct Outputs {
    pub map: BTreeMap<String, Artifact>,
    /// Files (or folders) the node wrote at paths it derived itself (a report folder next to
    /// its output, extra formats): the engine records their hashes like output-path params',
    /// so a cache hit whose file is gone or changed re-runs the node.
    pub written: Vec<PathBuf>,
}

impl Outputs {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn with(mut self, port: &str, a: impl ArtifactKind) -> Self {
        self.map.insert(port.to_string(), a.into_artifact());
        self
    }
    /// Reports a file the node wrote (see [`Outputs::written`]).
    pub fn wrote(mut self, path: impl Into<PathBuf>) -> Self {
        self.written.push(path.into());
        self
    }
}

/// A small graph that uses a kind: documentation that is also a test. `graph` is
/// RON in the format of `graphs/*.ron`; it runs in a folder holding a copy of
/// `examples/data/` as `data/` (so it reads `data/photo.png`) and writes under `out/`.
#[derive(Clone, Copy, Debug)]
pub struct Example {
    pub description: &'static str,
    pub graph: &'static str,
}

/// A node kind, written once per kind as a plain struct.
pub trait Node: Send + Sync + 'static {
    type Params: DeserializeOwned + Serialize + schemars::JsonSchema + Send + Sync + 'static;
    const NAME: &'static str;
    /// Bump only when the output changes for a reason the code fingerprint cannot see
    /// (a system library loaded at run time, such as onnxruntime); source edits in this
    /// crate and dependency versions already change the key (`code_identity`).
    const VERSION: u32 = 1;
    /// One-paragraph description for `iceg nodes`.
    const DOC: &'static str;
    fn inputs() -> Vec<Port>;
    fn outputs() -> Vec<Port>;
    /// Checks across fields that serde cannot express: Err((field, message)).
    fn check(_params: &Self::Params) -> std::result::Result<(), (String, String)> {
        Ok(())
    }
    fn run(params: &Self::Params, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs>;
    /// What of the machine, beyond params and inputs, the outputs depend on (for example
    /// which rasteriser backend and GPU adapter a `backend: auto` param resolves to); it
    /// enters the cache key, so a result made on one is not reused on another.
    fn environment(_params: &Self::Params) -> Option<String> {
        None
    }
    /// At least one runnable example (a test fails for a registered kind without one).
    fn examples() -> Vec<Example> {
        Vec::new()
    }
}

/// Params after validation: the typed struct (opaque to the engine) and its
/// canonical JSON form (defaults filled in, field order fixed) for cache keys.
pub struct ParsedParams {
    pub canonical: serde_json::Value,
    typed: Box<dyn Any + Send + Sync>,
}

/// Object-safe face of a kind, what the engine and registry hold.
pub trait NodeKind: Send + Sync {
    fn name(&self) -> &'static str;
    fn version(&self) -> u32;
    /// Blake3 (hex) of the source this kind's code reaches and of Cargo.lock, from build.rs.
    fn code_fingerprint(&self) -> &'static str;
    fn doc(&self) -> &'static str;
    fn inputs(&self) -> Vec<Port>;
    fn outputs(&self) -> Vec<Port>;
    fn params_schema(&self) -> schemars::Schema;
    fn parse_params(&self, value: &Value) -> std::result::Result<ParsedParams, ParamError>;
    fn run(&self, params: &ParsedParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs>;
    /// `Node::environment` of these params (None when they were parsed by another kind).
    fn environment(&self, params: &ParsedParams) -> Option<String>;
    fn examples(&self) -> Vec<Example>;
}

pub struct Kind<N>(PhantomData<N>);

impl<N: Node> Kind<N> {
    pub fn shared() -> Arc<dyn NodeKind> {
        Arc::new(Kind::<N>(PhantomData))
    }
}

impl<N: Node> NodeKind for Kind<N> {
    fn name(&self) -> &'static str {
        N::NAME
    }
    fn version(&self) -> u32 {
        N::VERSION
    }
    fn code_fingerprint(&self) -> &'static str {
        crate::code_identity::for_type(std::any::type_name::<N>())
    }
    fn doc(&self) -> &'static str {
        N::DOC
    }
    fn inputs(&self) -> Vec<Port> {
        N::inputs()
    }
    fn outputs(&self) -> Vec<Port> {
        N::outputs()
    }
    fn params_schema(&self) -> schemars::Schema {
        schemars::schema_for!(N::Params)
    }
    fn parse_params(&self, value: &Value) -> std::result::Result<ParsedParams, ParamError> {
        let typed: N::Params = crate::value::from_value(value)?;
        if let Err((field, message)) = N::check(&typed) {
            return Err(ParamError::at_field(value, &field, message));
        }
        let canonical = serde_json::to_value(&typed)
            .map_err(|e| ParamError::new(Some(value.span), format!("params do not serialise: {e}")))?;
        Ok(ParsedParams { canonical, typed: Box::new(typed) })
    }
    fn run(&self, params: &ParsedParams, inputs: &Inputs, ctx: &RunContext) -> Result<Outputs> {
        let typed = params.typed.downcast_ref::<N::Params>().context("params were parsed by a different kind")?;
        N::run(typed, inputs, ctx)
    }
    fn environment(&self, params: &ParsedParams) -> Option<String> {
        N::environment(params.typed.downcast_ref::<N::Params>()?)
    }
    fn examples(&self) -> Vec<Example> {
        N::examples()
    }
}
