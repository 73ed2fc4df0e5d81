//! The one onnxruntime environment of the process, loaded from a library the user points to,
//! and a small wrapper around an ONNX session that checks a file against an I/O contract.
//!
//! Where the library comes from, first found wins:
//! 1. env `ORT_DYLIB_PATH` (a path to `libonnxruntime.so*`; an error if it does not exist),
//! 2. `libonnxruntime.so.1.32.0` next to the running executable (for a shipped binary),
//! 3. `target/onnxruntime/onnxruntime/capi/libonnxruntime.so.1.32.0` in this source tree, where
//!    `scripts/test-deps.sh` installs it (so `cargo test` finds it without any env).

use std::borrow::Cow;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use anyhow::{Context, Result, anyhow, bail};
use ort::environment::Environment;
use ort::session::{Session, SessionInputValue};
use ort::value::{DynValue, Tensor, TensorElementType, ValueType};

/// The onnxruntime release the project is tested with (PyPI wheel `onnxruntime`).
pub const ORT_VERSION: &str = "1.32.0";
const LIB_NAME: &str = "libonnxruntime.so.1.32.0";

/// How a user installs the library; every "not found" error says this.
pub fn install_hint() -> String {
    format!(
        "install it with `pip install --no-deps --target DIR onnxruntime=={ORT_VERSION}` and set \
         ORT_DYLIB_PATH=DIR/onnxruntime/capi/{LIB_NAME} (or run scripts/test-deps.sh, which installs it \
         into target/onnxruntime/ where iceg finds it)"
    )
}

fn source_tree_library() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/onnxruntime/onnxruntime/capi").join(LIB_NAME)
}

/// The library file to load, or an error saying where iceg looked and how to install it.
pub fn library_path() -> Result<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf)) {
        candidates.push(dir.join(LIB_NAME));
    }
    candidates.push(source_tree_library());
    find_library(std::env::var_os("ORT_DYLIB_PATH"), &candidates)
}

/// `from_env` if set (it must exist), else the first existing candidate.
fn find_library(from_env: Option<std::ffi::OsString>, candidates: &[PathBuf]) -> Result<PathBuf> {
    if let Some(p) = from_env.filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("ORT_DYLIB_PATH is {} but no such file exists; {}", p.display(), install_hint());
        }
        return Ok(p);
    }
    if let Some(found) = candidates.iter().find(|p| p.is_file()) {
        return Ok(found.clone());
    }
    let list: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
    bail!(
        "the ONNX backends need onnxruntime {ORT_VERSION}, which was not found (ORT_DYLIB_PATH is unset; looked at {}); {}",
        list.join(", "),
        install_hint()
    )
}

static ENVIRONMENT: OnceLock<Environment> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());

/// The process's onnxruntime environment, loading the library on first use. A missing or
/// incompatible library is an error (and a later call tries again).
pub fn environment() -> Result<&'static Environment> {
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    let path = library_path()?;
    let builder = ort::init_from(&path)
        .map_err(|e| anyhow!("loading onnxruntime from {}: {e}; {}", path.display(), install_hint()))?;
    let env = builder.with_name("iceg").build().map_err(|e| anyhow!("starting onnxruntime: {e}"))?;
    Ok(ENVIRONMENT.get_or_init(|| env))
}

/// Element types the contracts use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F32,
    I32,
    I64,
    Other,
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Dtype::F32 => "float32",
            Dtype::I32 => "int32",
            Dtype::I64 => "int64",
            Dtype::Other => "other",
        })
    }
}

/// One input or output of a model: name, element type and shape (`-1` = dynamic).
#[derive(Clone, Debug, PartialEq)]
pub struct Port {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<i64>,
}

impl Port {
    pub fn new(name: &str, dtype: Dtype, shape: &[i64]) -> Port {
        Port { name: name.to_string(), dtype, shape: shape.to_vec() }
    }

    fn from_outlet(name: &str, ty: &ValueType) -> Port {
        match ty {
            ValueType::Tensor { ty, shape, .. } => {
                let dtype = match ty {
                    TensorElementType::Float32 => Dtype::F32,
                    TensorElementType::Int32 => Dtype::I32,
                    TensorElementType::Int64 => Dtype::I64,
                    _ => Dtype::Other,
                };
                Port { name: name.to_string(), dtype, shape: shape.to_vec() }
            }
            _ => Port { name: name.to_string(), dtype: Dtype::Other, shape: Vec::new() },
        }
    }

    /// Whether a model port of this description satisfies `want` (a `-1` in `want` matches any
    /// dimension; a dynamic dimension in the model matches any wanted one).
    pub fn satisfies(&self, want: &Port) -> bool {
        self.name == want.name
            && self.dtype == want.dtype
            && self.shape.len() == want.shape.len()
            && self.shape.iter().zip(&want.shape).all(|(&have, &w)| w < 0 || have < 0 || have == w)
    }
}

impl fmt::Display for Port {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dims: Vec<String> =
            self.shape.iter().map(|&d| if d < 0 { "?".to_string() } else { d.to_string() }).collect();
        write!(f, "{} {} [{}]", self.name, self.dtype, dims.join(","))
    }
}

/// `a [1,2], b [3]` for error messages.
pub fn list_ports(ports: &[Port]) -> String {
    if ports.is_empty() {
        return "none".to_string();
    }
    ports.iter().map(Port::to_string).collect::<Vec<_>>().join("; ")
}

/// A tensor handed to or returned by a model.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    F32(Vec<i64>, Vec<f32>),
    I32(Vec<i64>, Vec<i32>),
    I64(Vec<i64>, Vec<i64>),
}

impl TensorData {
    /// As an onnxruntime value, to hand to [`OnnxModel::run_values`] many times.
    pub fn into_value(self) -> Result<DynValue> {
        let v = match self {
            TensorData::F32(s, d) => Tensor::from_array((s, d))?.into_dyn(),
            TensorData::I32(s, d) => Tensor::from_array((s, d))?.into_dyn(),
            TensorData::I64(s, d) => Tensor::from_array((s, d))?.into_dyn(),
        };
        Ok(v)
    }
}

/// An output as float32: its shape and values.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// An opened ONNX file.
pub struct OnnxModel {
    pub path: PathBuf,
    pub inputs: Vec<Port>,
    pub outputs: Vec<Port>,
    session: Session,
}

impl fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OnnxModel").field("path", &self.path).field("inputs", &self.inputs).finish()
    }
}

impl OnnxModel {
    /// Opens `path` (`role` names it in errors, like "SAM encoder").
    pub fn open(path: &Path, role: &str) -> Result<OnnxModel> {
        if !path.is_file() {
            bail!("{role} model {} does not exist", path.display());
        }
        let env = environment()?;
        let mut builder = Session::builder(env).map_err(|e| anyhow!("creating an onnxruntime session: {e}"))?;
        let session = builder.commit_from_file(path).map_err(|e| {
            anyhow!("{role} model {} could not be loaded as ONNX (is it an .onnx file?): {e}", path.display())
        })?;
        let inputs = session.inputs().iter().map(|o| Port::from_outlet(o.name(), o.dtype())).collect();
        let outputs = session.outputs().iter().map(|o| Port::from_outlet(o.name(), o.dtype())).collect();
        Ok(OnnxModel { path: path.to_path_buf(), inputs, outputs, session })
    }

    pub fn has_input(&self, name: &str) -> bool {
        self.inputs.iter().any(|p| p.name == name)
    }

    pub fn input(&self, name: &str) -> Option<&Port> {
        self.inputs.iter().find(|p| p.name == name)
    }

    pub fn output(&self, name: &str) -> Option<&Port> {
        self.outputs.iter().find(|p| p.name == name)
    }

    /// Errors unless the model's inputs are exactly `want` (any order) and it has every output
    /// in `want_outputs`; the message names the file and lists what was expected and found.
    pub fn check(&self, role: &str, contract: &str, want: &[Port], want_outputs: &[Port]) -> Result<()> {
        let inputs_ok =
            want.len() == self.inputs.len() && want.iter().all(|w| self.inputs.iter().any(|have| have.satisfies(w)));
        let outputs_ok = want_outputs.iter().all(|w| self.outputs.iter().any(|have| have.satisfies(w)));
        if inputs_ok && outputs_ok {
            return Ok(());
        }
        bail!(
            "{role} model {} does not have the {contract} contract:\n  inputs expected: {}\n  inputs found:    {}\n  outputs expected: {}\n  outputs found:    {}",
            self.path.display(),
            list_ports(want),
            list_ports(&self.inputs),
            list_ports(want_outputs),
            list_ports(&self.outputs)
        )
    }

    /// Runs the model on named inputs and returns the named outputs as float32.
    pub fn run(&mut self, inputs: Vec<(&str, TensorData)>, outputs: &[&str]) -> Result<Vec<Output>> {
        let mut values = Vec::with_capacity(inputs.len());
        for (name, data) in inputs {
            values.push((name, data.into_value()?));
        }
        let refs: Vec<(&str, &DynValue)> = values.iter().map(|(n, v)| (*n, v)).collect();
        self.run_values(&refs, outputs)
    }

    /// As [`OnnxModel::run`] on values made once (no copy of large inputs per call).
    pub fn run_values(&mut self, inputs: &[(&str, &DynValue)], outputs: &[&str]) -> Result<Vec<Output>> {
        let values: Vec<(Cow<'_, str>, SessionInputValue<'_>)> =
            inputs.iter().map(|&(name, v)| (Cow::Borrowed(name), SessionInputValue::from(v))).collect();
        let path = self.path.display().to_string();
        let result = self.session.run(values).map_err(|e| anyhow!("running {path}: {e}"))?;
        let mut out = Vec::with_capacity(outputs.len());
        for &name in outputs {
            let value = result.get(name).with_context(|| format!("{path} has no output '{name}'"))?;
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| anyhow!("{path}: output '{name}' is not a float32 tensor: {e}"))?;
            let shape = shape.iter().map(|&d| d as usize).collect();
            out.push(Output { name: name.to_string(), shape, data: data.to_vec() });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_library_is_an_error_with_the_install_line() {
        let dir = tempfile::tempdir().unwrap();
        let nowhere = dir.path().join("libonnxruntime.so.1.32.0");
        let e = find_library(None, std::slice::from_ref(&nowhere)).unwrap_err().to_string();
        assert!(e.contains(&nowhere.display().to_string()), "{e}");
        assert!(e.contains("pip install --no-deps --target DIR onnxruntime==1.32.0"), "{e}");
        let e = find_library(Some(nowhere.clone().into()), &[]).unwrap_err().to_string();
        assert!(e.contains("ORT_DYLIB_PATH is") && e.contains("pip install"), "{e}");
        std::fs::write(&nowhere, b"").unwrap();
        assert_eq!(find_library(None, std::slice::from_ref(&nowhere)).unwrap(), nowhere);
        assert_eq!(find_library(Some("".into()), std::slice::from_ref(&nowhere)).unwrap(), nowhere);
    }

    #[test]
    fn ports_match_dynamic_dimensions_either_way() {
        let model = Port::new("x", Dtype::F32, &[1, -1, 64]);
        assert!(model.satisfies(&Port::new("x", Dtype::F32, &[1, 5, 64])));
        assert!(model.satisfies(&Port::new("x", Dtype::F32, &[-1, -1, -1])));
        assert!(!model.satisfies(&Port::new("x", Dtype::F32, &[1, 5, 32])));
        assert!(!model.satisfies(&Port::new("x", Dtype::I32, &[1, 5, 64])));
        assert!(!model.satisfies(&Port::new("y", Dtype::F32, &[1, 5, 64])));
        assert_eq!(model.to_string(), "x float32 [1,?,64]");
    }
}
