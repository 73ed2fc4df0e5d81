//! Graph params: defaults, `--set` overrides, and `$name` substitution into
//! node params.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use iceg_nodes::value::{Span, Value, ValueKind, closest};

use super::doc::GraphDoc;
use super::error::Diagnostic;
use super::load::{Bound, Env};
use super::ron;
use super::source::SourceFile;

/// `--set key=value` split at the first `=`.
pub fn parse_override(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.to_string())),
        _ => Err(format!("expected KEY=VALUE, got `{s}`")),
    }
}

/// The graph's params with their defaults; relative paths in them resolve against `dir`.
pub fn defaults(doc: &GraphDoc, dir: &Path) -> Env {
    doc.params.iter().map(|p| (p.name.clone(), Bound { value: p.value.clone(), origin: dir.to_path_buf() })).collect()
}

/// Can a value of kind `new` replace default `old`? (Integers may stand for floats;
/// a `None` / `()` default accepts anything.)
pub(super) fn same_type(old: &ValueKind, new: &ValueKind) -> bool {
    matches!((old, new), (ValueKind::Unit, _) | (ValueKind::Float(_), ValueKind::Int(_)))
        || std::mem::discriminant(old) == std::mem::discriminant(new)
}

/// Apply `--set` overrides. String params take the text literally; others parse it
/// as RON and must keep the default's type. Relative paths resolve against the
/// current directory.
pub fn apply_overrides(env: &mut Env, doc: &GraphDoc, overrides: &[(String, String)], diags: &mut Vec<Diagnostic>) {
    for (key, text) in overrides {
        let Some(param) = doc.param(key) else {
            let known = doc.params.iter().map(|p| p.name.as_str());
            let help = closest(key, known.clone()).map(|c| format!("did you mean `{c}`?"));
            let list: Vec<_> = known.map(|k| format!("`{k}`")).collect();
            let msg = format!(
                "--set {key}={text}: the graph has no param `{key}` ({})",
                if list.is_empty() {
                    "it has no params".to_string()
                } else {
                    format!("its params: {}", list.join(", "))
                }
            );
            diags.push(Diagnostic::new(msg).with_help_opt(help));
            continue;
        };
        let value = if let ValueKind::Str(_) = param.value.kind {
            Value::new(ValueKind::Str(text.clone()), Span::new(0, text.len()))
        } else {
            // The text becomes its own little source so errors can point into it.
            let file = Arc::new(SourceFile::new(PathBuf::from(format!("--set {key}")), text.clone()));
            match ron::parse(text) {
                Ok(v) if same_type(&param.value.kind, &v.kind) => v,
                Ok(v) => {
                    let msg = format!(
                        "--set {key}={text}: expected {} like the default, found {}",
                        param.value.kind.describe(),
                        v.kind.describe()
                    );
                    diags.push(Diagnostic::at(&file, v.span, "wrong type", msg));
                    continue;
                }
                Err(e) => {
                    diags.push(Diagnostic::at(
                        &file,
                        e.span,
                        "here",
                        format!("--set {key}: syntax error: {}", e.message),
                    ));
                    continue;
                }
            }
        };
        env.insert(key.clone(), Bound { value, origin: PathBuf::new() });
    }
}

/// Replace `"$name"` strings anywhere in `value` by graph param `name`. The copy takes
/// the span of the reference (so errors point where it is used) and `origins` records
/// where relative paths in it resolve. `"$$..."` is a literal `"$..."`.
pub fn substitute(
    value: &Value,
    env: &Env,
    file: &Arc<SourceFile>,
    origins: &mut HashMap<Span, PathBuf>,
    diags: &mut Vec<Diagnostic>,
) -> Value {
    let kind = match &value.kind {
        ValueKind::Str(s) if s.starts_with("$$") => ValueKind::Str(s[1..].to_string()),
        ValueKind::Str(s) if s.starts_with('$') => {
            let name = &s[1..];
            let is_name = !name.is_empty() && name.chars().all(|c| c.is_alphanumeric() || c == '_' || c == '-');
            match env.get(name) {
                Some(bound) if is_name => {
                    origins.insert(value.span, bound.origin.clone());
                    return with_span(&bound.value, value.span);
                }
                _ if !is_name => {
                    let msg = format!("\"{s}\" is not a graph param reference");
                    diags.push(Diagnostic::at(file, value.span, "here", msg).with_help("write `$$` for a literal `$`"));
                    value.kind.clone()
                }
                _ => {
                    let help = closest(name, env.keys().map(String::as_str)).map(|c| format!("did you mean `${c}`?"));
                    let mut names: Vec<_> = env.keys().map(|k| format!("`{k}`")).collect();
                    names.sort();
                    let list = if names.is_empty() {
                        "the graph has no params".into()
                    } else {
                        format!("graph params: {}", names.join(", "))
                    };
                    let msg = format!("unknown graph param `${name}` ({list})");
                    diags.push(Diagnostic::at(file, value.span, "unknown param", msg).with_help_opt(help));
                    value.kind.clone()
                }
            }
        }
        ValueKind::List(items) => {
            ValueKind::List(items.iter().map(|v| substitute(v, env, file, origins, diags)).collect())
        }
        ValueKind::Map(entries) => {
            ValueKind::Map(entries.iter().map(|(k, v)| (k.clone(), substitute(v, env, file, origins, diags))).collect())
        }
        other => other.clone(),
    };
    Value::new(kind, value.span)
}

fn with_span(value: &Value, span: Span) -> Value {
    let kind = match &value.kind {
        ValueKind::List(items) => ValueKind::List(items.iter().map(|v| with_span(v, span)).collect()),
        ValueKind::Map(entries) => {
            ValueKind::Map(entries.iter().map(|(k, v)| (with_span(k, span), with_span(v, span))).collect())
        }
        other => other.clone(),
    };
    Value::new(kind, span)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_parsing() {
        assert_eq!(parse_override("color=#ff0000"), Ok(("color".into(), "#ff0000".into())));
        assert_eq!(parse_override("expr=a=b"), Ok(("expr".into(), "a=b".into())));
        assert_eq!(parse_override(" width =256"), Ok(("width".into(), "256".into())));
        assert_eq!(parse_override("empty="), Ok(("empty".into(), "".into())));
        assert!(parse_override("novalue").is_err());
        assert!(parse_override("=5").is_err());
    }

    #[test]
    fn types_of_overrides() {
        assert!(same_type(&ValueKind::Float(1.0), &ValueKind::Int(2)));
        assert!(!same_type(&ValueKind::Int(1), &ValueKind::Float(2.0)));
        assert!(same_type(&ValueKind::Unit, &ValueKind::Str("x".into())));
        assert!(!same_type(&ValueKind::Bool(true), &ValueKind::Str("x".into())));
    }
}
