//! A parsed param value that remembers where in the graph file it came from,
//! and a serde Deserializer over it whose errors carry the span of the
//! innermost value or key they concern.
//!
//! Errors bubble out through the access types below; each one attaches the
//! span of the value it was deserialising if the error has none yet, so the
//! first (innermost) span wins.

use serde::de::{self, DeserializeOwned, DeserializeSeed, IntoDeserializer, Visitor};

/// Byte range in the source file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Span {
    pub start: usize,
    pub end: usize,
}

impl Span {
    pub fn new(start: usize, end: usize) -> Span {
        Span { start, end }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Value {
    pub kind: ValueKind,
    pub span: Span,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ValueKind {
    /// `()` and `None`.
    Unit,
    Bool(bool),
    Int(i64),
    Float(f64),
    /// Strings, and bare identifiers (enum variants such as `lanczos3`).
    Str(String),
    /// `[a, b]` lists and `(a, b)` tuples.
    List(Vec<Value>),
    /// `{ key: value }` maps and `(field: value)` structs, in source order,
    /// repeated keys kept (so duplicates can be reported).
    Map(Vec<(Value, Value)>),
}

impl ValueKind {
    /// What a diagnostic calls this kind of value.
    pub fn describe(&self) -> &'static str {
        match self {
            ValueKind::Unit => "unit",
            ValueKind::Bool(_) => "boolean",
            ValueKind::Int(_) => "integer",
            ValueKind::Float(_) => "float",
            ValueKind::Str(_) => "string",
            ValueKind::List(_) => "list",
            ValueKind::Map(_) => "map",
        }
    }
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

    fn or_span(mut self, span: Span) -> Self {
        if self.span.is_none() {
            self.span = Some(span);
        }
        self
    }
}

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}
impl std::error::Error for ParamError {}

impl de::Error for ParamError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        ParamError::new(None, msg.to_string())
    }

    fn invalid_type(unexp: de::Unexpected, exp: &dyn de::Expected) -> Self {
        ParamError::new(None, format!("expected {exp}, found {unexp}"))
    }

    fn invalid_value(unexp: de::Unexpected, exp: &dyn de::Expected) -> Self {
        ParamError::new(None, format!("expected {exp}, found {unexp}"))
    }

    fn unknown_field(field: &str, expected: &'static [&'static str]) -> Self {
        ParamError::new(None, unknown_name_message("field", field, expected))
    }

    fn unknown_variant(variant: &str, expected: &'static [&'static str]) -> Self {
        ParamError::new(None, unknown_name_message("variant", variant, expected))
    }

    fn missing_field(field: &'static str) -> Self {
        ParamError::new(None, format!("missing field `{field}`"))
    }

    fn duplicate_field(field: &'static str) -> Self {
        ParamError::new(None, format!("field `{field}` is given twice"))
    }
}

/// "unknown field `widht`, did you mean `width`? (expected one of `width`, `height`)".
fn unknown_name_message(what: &str, name: &str, expected: &[&str]) -> String {
    let mut msg = format!("unknown {what} `{name}`");
    if let Some(best) = closest(name, expected.iter().copied()) {
        msg.push_str(&format!(", did you mean `{best}`?"));
    }
    if expected.is_empty() {
        msg.push_str(&format!(" (no {what}s are accepted)"));
    } else {
        let list: Vec<String> = expected.iter().map(|e| format!("`{e}`")).collect();
        msg.push_str(&format!(" (expected one of {})", list.join(", ")));
    }
    msg
}

/// The candidate closest to `name`, if it is plausibly a typo of it.
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (strsim::jaro_winkler(name, c), c))
        .filter(|(score, _)| *score >= 0.8)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

impl Value {
    pub fn new(kind: ValueKind, span: Span) -> Value {
        Value { kind, span }
    }

    pub fn as_str(&self) -> Option<&str> {
        match &self.kind {
            ValueKind::Str(s) => Some(s),
            _ => None,
        }
    }

    /// The value of field `name` of a struct-like value.
    pub fn field(&self, name: &str) -> Option<&Value> {
        match &self.kind {
            ValueKind::Map(entries) => entries.iter().find(|(k, _)| k.as_str() == Some(name)).map(|(_, v)| v),
            _ => None,
        }
    }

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

    fn unexpected(&self) -> de::Unexpected<'_> {
        match &self.kind {
            ValueKind::Unit => de::Unexpected::Unit,
            ValueKind::Bool(b) => de::Unexpected::Bool(*b),
            ValueKind::Int(i) => de::Unexpected::Signed(*i),
            ValueKind::Float(f) => de::Unexpected::Float(*f),
            ValueKind::Str(s) => de::Unexpected::Str(s),
            ValueKind::List(_) => de::Unexpected::Seq,
            ValueKind::Map(_) => de::Unexpected::Map,
        }
    }
}

/// Deserialise a typed value; every error carries the span it concerns.
pub fn from_value<T: DeserializeOwned>(value: &Value) -> Result<T, ParamError> {
    T::deserialize(value).map_err(|e| e.or_span(value.span))
}

fn in_span<'de, S: DeserializeSeed<'de>>(seed: S, value: &'de Value) -> Result<S::Value, ParamError> {
    seed.deserialize(value).map_err(|e| e.or_span(value.span))
}

struct SeqAccess<'a> {
    items: std::slice::Iter<'a, Value>,
}

impl<'de> de::SeqAccess<'de> for SeqAccess<'de> {
    type Error = ParamError;
    fn next_element_seed<S: DeserializeSeed<'de>>(&mut self, seed: S) -> Result<Option<S::Value>, ParamError> {
        self.items.next().map(|v| in_span(seed, v)).transpose()
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.items.len())
    }
}

struct MapAccess<'a> {
    entries: std::slice::Iter<'a, (Value, Value)>,
    value: Option<&'a Value>,
}

impl<'de> de::MapAccess<'de> for MapAccess<'de> {
    type Error = ParamError;
    fn next_key_seed<K: DeserializeSeed<'de>>(&mut self, seed: K) -> Result<Option<K::Value>, ParamError> {
        match self.entries.next() {
            None => Ok(None),
            Some((k, v)) => {
                self.value = Some(v);
                in_span(seed, k).map(Some)
            }
        }
    }
    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, ParamError> {
        let v = self.value.take().ok_or_else(|| ParamError::new(None, "map value requested before its key"))?;
        in_span(seed, v)
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.entries.len())
    }
}

/// `{ "variant": value }` as an enum with data.
struct EnumAccess<'a> {
    variant: &'a Value,
    value: &'a Value,
}

impl<'de> de::EnumAccess<'de> for EnumAccess<'de> {
    type Error = ParamError;
    type Variant = &'de Value;
    fn variant_seed<V: DeserializeSeed<'de>>(self, seed: V) -> Result<(V::Value, &'de Value), ParamError> {
        Ok((in_span(seed, self.variant)?, self.value))
    }
}

impl<'de> de::VariantAccess<'de> for &'de Value {
    type Error = ParamError;
    fn unit_variant(self) -> Result<(), ParamError> {
        match self.kind {
            ValueKind::Unit => Ok(()),
            _ => Err(ParamError::new(
                Some(self.span),
                format!("expected no data for a unit variant, found {}", self.kind.describe()),
            )),
        }
    }
    fn newtype_variant_seed<T: DeserializeSeed<'de>>(self, seed: T) -> Result<T::Value, ParamError> {
        in_span(seed, self)
    }
    fn tuple_variant<V: Visitor<'de>>(self, _len: usize, visitor: V) -> Result<V::Value, ParamError> {
        de::Deserializer::deserialize_seq(self, visitor)
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        _fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, ParamError> {
        de::Deserializer::deserialize_map(self, visitor)
    }
}

fn invalid<'de, V: Visitor<'de>, T>(value: &Value, visitor: &V) -> Result<T, ParamError> {
    Err(de::Error::invalid_type(value.unexpected(), visitor))
}

macro_rules! exact {
    ($method:ident, $variant:ident, $visit:ident) => {
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
            match &self.kind {
                ValueKind::$variant(x) => visitor.$visit(x.clone()),
                _ => invalid(self, &visitor),
            }
        }
    };
}

macro_rules! integer {
    ($($method:ident)*) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
            match self.kind {
                ValueKind::Int(i) => visitor.visit_i64(i),
                _ => invalid(self, &visitor),
            }
        }
    )*};
}

impl<'de> de::Deserializer<'de> for &'de Value {
    type Error = ParamError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match &self.kind {
            ValueKind::Unit => visitor.visit_unit(),
            ValueKind::Bool(b) => visitor.visit_bool(*b),
            ValueKind::Int(i) => visitor.visit_i64(*i),
            ValueKind::Float(f) => visitor.visit_f64(*f),
            ValueKind::Str(s) => visitor.visit_str(s),
            ValueKind::List(items) => visitor.visit_seq(SeqAccess { items: items.iter() }),
            ValueKind::Map(entries) => visitor.visit_map(MapAccess { entries: entries.iter(), value: None }),
        }
    }

    exact!(deserialize_bool, Bool, visit_bool);
    integer!(deserialize_i8 deserialize_i16 deserialize_i32 deserialize_i64
             deserialize_u8 deserialize_u16 deserialize_u32 deserialize_u64);

    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_f64(visitor)
    }
    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match self.kind {
            ValueKind::Float(f) => visitor.visit_f64(f),
            // Integers coerce to floats: `strength: 1` means 1.0.
            ValueKind::Int(i) => visitor.visit_f64(i as f64),
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_str(visitor)
    }
    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match &self.kind {
            ValueKind::Str(s) => visitor.visit_str(s),
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_str(visitor)
    }
    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_any(visitor)
    }
    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_any(visitor)
    }
    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match self.kind {
            ValueKind::Unit => visitor.visit_none(),
            _ => visitor.visit_some(self),
        }
    }
    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match self.kind {
            ValueKind::Unit => visitor.visit_unit(),
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_unit_struct<V: Visitor<'de>>(self, _name: &'static str, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_unit(visitor)
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, ParamError> {
        visitor.visit_newtype_struct(self)
    }
    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match &self.kind {
            ValueKind::List(items) => visitor.visit_seq(SeqAccess { items: items.iter() }),
            ValueKind::Unit => visitor.visit_seq(SeqAccess { items: [].iter() }),
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_tuple<V: Visitor<'de>>(self, _len: usize, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_seq(visitor)
    }
    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _len: usize,
        visitor: V,
    ) -> Result<V::Value, ParamError> {
        self.deserialize_seq(visitor)
    }
    fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        match &self.kind {
            ValueKind::Map(entries) => visitor.visit_map(MapAccess { entries: entries.iter(), value: None }),
            // `()` is an empty struct: `params: ()`.
            ValueKind::Unit => visitor.visit_map(MapAccess { entries: [].iter(), value: None }),
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, ParamError> {
        self.deserialize_map(visitor)
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, ParamError> {
        match &self.kind {
            ValueKind::Str(s) => {
                visitor.visit_enum(s.as_str().into_deserializer()).map_err(|e: ParamError| e.or_span(self.span))
            }
            ValueKind::Map(entries) if entries.len() == 1 => {
                visitor.visit_enum(EnumAccess { variant: &entries[0].0, value: &entries[0].1 })
            }
            _ => invalid(self, &visitor),
        }
    }
    fn deserialize_identifier<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        self.deserialize_str(visitor)
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, ParamError> {
        visitor.visit_unit()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    fn s(start: usize, end: usize) -> Span {
        Span::new(start, end)
    }
    fn v(kind: ValueKind, start: usize) -> Value {
        Value::new(kind, s(start, start + 1))
    }
    fn key(name: &str, start: usize) -> Value {
        v(ValueKind::Str(name.into()), start)
    }

    #[derive(Deserialize, Debug, PartialEq)]
    #[serde(rename_all = "snake_case")]
    enum Filter {
        Nearest,
        Lanczos3,
    }

    #[derive(Deserialize, Debug, PartialEq)]
    struct Meters(f64);

    #[derive(Deserialize, Debug, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct P {
        width: u32,
        #[serde(default)]
        height: Option<u32>,
        #[serde(default = "nearest")]
        filter: Filter,
        #[serde(default)]
        scale: Option<Meters>,
        #[serde(default)]
        list: Vec<f32>,
    }
    fn nearest() -> Filter {
        Filter::Nearest
    }

    fn map(entries: Vec<(Value, Value)>) -> Value {
        Value::new(ValueKind::Map(entries), s(0, 100))
    }

    #[test]
    fn deserialises_fields_options_enums_newtypes_and_coercion() {
        let value = map(vec![
            (key("width", 1), v(ValueKind::Int(4), 2)),
            (key("height", 3), v(ValueKind::Int(5), 4)),
            (key("filter", 5), v(ValueKind::Str("lanczos3".into()), 6)),
            (key("scale", 7), v(ValueKind::Int(2), 8)),
            (
                key("list", 9),
                Value::new(ValueKind::List(vec![v(ValueKind::Int(1), 10), v(ValueKind::Float(0.5), 11)]), s(9, 12)),
            ),
        ]);
        let p: P = from_value(&value).unwrap();
        assert_eq!(
            p,
            P { width: 4, height: Some(5), filter: Filter::Lanczos3, scale: Some(Meters(2.0)), list: vec![1.0, 0.5] }
        );
        let minimal = map(vec![(key("width", 1), v(ValueKind::Int(4), 2)), (key("height", 3), v(ValueKind::Unit, 4))]);
        let p: P = from_value(&minimal).unwrap();
        assert_eq!((p.height, p.filter, p.scale), (None, Filter::Nearest, None));
    }

    #[test]
    fn errors_carry_the_innermost_span() {
        let wrong_type = map(vec![(key("width", 1), v(ValueKind::Str("abc".into()), 20))]);
        let e = from_value::<P>(&wrong_type).unwrap_err();
        assert_eq!(e.span, Some(s(20, 21)));
        assert_eq!(e.message, "expected u32, found string \"abc\"");

        let negative = map(vec![(key("width", 1), v(ValueKind::Int(-3), 30))]);
        let e = from_value::<P>(&negative).unwrap_err();
        assert_eq!((e.span, e.message.as_str()), (Some(s(30, 31)), "expected u32, found integer `-3`"));

        let unknown =
            map(vec![(key("width", 1), v(ValueKind::Int(1), 2)), (key("heigth", 40), v(ValueKind::Int(1), 41))]);
        let e = from_value::<P>(&unknown).unwrap_err();
        assert_eq!(e.span, Some(s(40, 41)));
        assert!(e.message.starts_with("unknown field `heigth`, did you mean `height`?"), "{}", e.message);

        let missing = map(vec![]);
        let e = from_value::<P>(&missing).unwrap_err();
        assert_eq!((e.span, e.message.as_str()), (Some(s(0, 100)), "missing field `width`"));

        let variant = map(vec![
            (key("width", 1), v(ValueKind::Int(1), 2)),
            (key("filter", 3), v(ValueKind::Str("lanczos".into()), 50)),
        ]);
        let e = from_value::<P>(&variant).unwrap_err();
        assert_eq!(e.span, Some(s(50, 51)));
        assert!(e.message.contains("unknown variant `lanczos`, did you mean `lanczos3`?"), "{}", e.message);

        let list = Value::new(ValueKind::List(vec![v(ValueKind::Int(1), 10), v(ValueKind::Bool(true), 60)]), s(9, 70));
        let in_list = map(vec![(key("width", 1), v(ValueKind::Int(1), 2)), (key("list", 9), list)]);
        let e = from_value::<P>(&in_list).unwrap_err();
        assert_eq!((e.span, e.message.as_str()), (Some(s(60, 61)), "expected f32, found boolean `true`"));
    }

    #[test]
    fn maps_deserialise_with_value_keys() {
        let m = map(vec![(key("a", 1), v(ValueKind::Int(1), 2)), (key("b", 3), v(ValueKind::Int(2), 4))]);
        let got: std::collections::BTreeMap<String, i32> = from_value(&m).unwrap();
        assert_eq!(got.into_iter().collect::<Vec<_>>(), vec![("a".into(), 1), ("b".into(), 2)]);
    }
}
