//! A parsed param value that remembers where in the graph file it came from,
//! and deserialisation of typed params from it with errors that carry spans.
//!
//! (Placeholder deserialiser: goes through serde_json and reports the whole
//! value's span. To be replaced by a span-precise serde Deserializer.)

use serde::de::DeserializeOwned;

/// Byte range in the source file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Span {
    pub start: usize,
    pub end: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Value {
    pub kind: ValueKind,
    pub span: Span,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ValueKind {
    Unit,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    List(Vec<Value>),
    /// `{ key: value }` maps and `(field: value)` structs, in source order.
    Map(Vec<(Value, Value)>),
}

#[derive(Clone, Debug, PartialEq)]
pub struct ParamError {
    pub span: Option<Span>,
    pub message: String,
}

impl ParamError {
    pub fn new(span: Option<Span>, message: impl Into<String>) -> Self {
        ParamError { span, message: message.into() }
    }

    /// An error about one field of a struct-like value (span of that field's value if present).
    pub fn at_field(value: &Value, field: &str, message: impl Into<String>) -> Self {
        let span = match &value.kind {
            ValueKind::Map(entries) => entries
                .iter()
                .find(|(k, _)| matches!(&k.kind, ValueKind::Str(s) if s == field))
                .map(|(_, v)| v.span)
                .or(Some(value.span)),
            _ => Some(value.span),
        };
        ParamError { span, message: message.into() }
    }
}

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}
impl std::error::Error for ParamError {}

impl Value {
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value as J;
        match &self.kind {
            ValueKind::Unit => J::Null,
            ValueKind::Bool(b) => J::Bool(*b),
            ValueKind::Int(i) => J::from(*i),
            ValueKind::Float(f) => serde_json::Number::from_f64(*f).map(J::Number).unwrap_or(J::Null),
            ValueKind::Str(s) => J::String(s.clone()),
            ValueKind::List(items) => J::Array(items.iter().map(Value::to_json).collect()),
            ValueKind::Map(entries) => J::Object(
                entries
                    .iter()
                    .map(|(k, v)| {
                        let key = match &k.kind {
                            ValueKind::Str(s) => s.clone(),
                            _ => k.to_json().to_string(),
                        };
                        (key, v.to_json())
                    })
                    .collect(),
            ),
        }
    }
}

pub fn from_value<T: DeserializeOwned>(value: &Value) -> Result<T, ParamError> {
    serde_json::from_value(value.to_json()).map_err(|e| ParamError::new(Some(value.span), e.to_string()))
}
