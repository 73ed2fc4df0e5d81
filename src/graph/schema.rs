//! What the engine needs from a kind's params JSON schema: which top-level
//! fields are input / output paths, and numeric ranges. Read once per kind.

use iceg_nodes::params::{INPUT_PATH_FORMAT, OUTPUT_PATH_FORMAT};
use serde_json::{Map, Value as J};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathRole {
    Input,
    Output,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Range {
    pub minimum: Option<f64>,
    pub maximum: Option<f64>,
    pub exclusive_minimum: Option<f64>,
    pub exclusive_maximum: Option<f64>,
}

impl Range {
    fn is_empty(&self) -> bool {
        *self == Range::default()
    }

    /// Why `x` is outside the range, if it is.
    pub fn violation(&self, x: f64) -> Option<String> {
        if let Some(m) = self.minimum
            && x < m
        {
            return Some(format!("must be at least {m}"));
        }
        if let Some(m) = self.exclusive_minimum
            && x <= m
        {
            return Some(format!("must be greater than {m}"));
        }
        if let Some(m) = self.maximum
            && x > m
        {
            return Some(format!("must be at most {m}"));
        }
        if let Some(m) = self.exclusive_maximum
            && x >= m
        {
            return Some(format!("must be less than {m}"));
        }
        None
    }
}

#[derive(Clone, Debug, Default)]
pub struct ParamsInfo {
    pub paths: Vec<(String, PathRole)>,
    pub ranges: Vec<(String, Range)>,
}

pub fn analyse(schema: &schemars::Schema) -> ParamsInfo {
    let root = schema.as_value();
    let defs = root.get("$defs").or_else(|| root.get("definitions")).and_then(J::as_object);
    let mut info = ParamsInfo::default();
    let Some(props) = root.get("properties").and_then(J::as_object) else {
        return info;
    };
    for (name, prop) in props {
        let prop = deref(prop, defs);
        if let Some(role) = path_role(prop, defs) {
            info.paths.push((name.clone(), role));
        }
        let range = numeric_range(prop, defs);
        if !range.is_empty() {
            info.ranges.push((name.clone(), range));
        }
    }
    info
}

fn deref<'a>(s: &'a J, defs: Option<&'a Map<String, J>>) -> &'a J {
    let target = s.get("$ref").and_then(J::as_str).and_then(|r| r.rsplit('/').next()).and_then(|name| defs?.get(name));
    target.unwrap_or(s)
}

/// The schema itself and its `anyOf` / `oneOf` alternatives (`Option<T>` is one of them).
fn alternatives<'a>(s: &'a J, defs: Option<&'a Map<String, J>>) -> Vec<&'a J> {
    let mut out = vec![s];
    for key in ["anyOf", "oneOf"] {
        if let Some(alts) = s.get(key).and_then(J::as_array) {
            out.extend(alts.iter().map(|a| deref(a, defs)));
        }
    }
    out
}

fn path_role(s: &J, defs: Option<&Map<String, J>>) -> Option<PathRole> {
    for alt in alternatives(s, defs) {
        let role = match alt.get("format").and_then(J::as_str) {
            Some(INPUT_PATH_FORMAT) => Some(PathRole::Input),
            Some(OUTPUT_PATH_FORMAT) => Some(PathRole::Output),
            _ => alt.get("items").and_then(|items| path_role(deref(items, defs), defs)),
        };
        if role.is_some() {
            return role;
        }
    }
    None
}

fn numeric_range(s: &J, defs: Option<&Map<String, J>>) -> Range {
    let num = |alt: &J, key: &str| alt.get(key).and_then(J::as_f64);
    for alt in alternatives(s, defs) {
        let r = Range {
            minimum: num(alt, "minimum"),
            maximum: num(alt, "maximum"),
            exclusive_minimum: num(alt, "exclusiveMinimum"),
            exclusive_maximum: num(alt, "exclusiveMaximum"),
        };
        if !r.is_empty() {
            return r;
        }
    }
    Range::default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceg_nodes::params::{InputPath, OutputPath};
    use schemars::JsonSchema;

    #[allow(dead_code)]
    #[derive(JsonSchema)]
    struct P {
        #[schemars(range(min = 1, max = 10))]
        plain: u32,
        #[schemars(range(min = -1.0, max = 1.0))]
        maybe: Option<f32>,
        input: InputPath,
        optional_output: Option<OutputPath>,
        many: Vec<InputPath>,
        name: String,
    }

    #[test]
    fn finds_paths_and_ranges_through_options_and_arrays() {
        let info = analyse(&schemars::schema_for!(P));
        let mut paths = info.paths.clone();
        paths.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(
            paths,
            vec![
                ("input".into(), PathRole::Input),
                ("many".into(), PathRole::Input),
                ("optional_output".into(), PathRole::Output)
            ]
        );
        let range = |n: &str| info.ranges.iter().find(|r| r.0 == n).map(|r| r.1);
        assert_eq!(range("plain").unwrap().maximum, Some(10.0));
        assert_eq!(range("plain").unwrap().minimum, Some(1.0));
        assert_eq!(range("maybe").unwrap().minimum, Some(-1.0));
        assert!(range("name").is_none());
        assert_eq!(range("plain").unwrap().violation(0.0).as_deref(), Some("must be at least 1"));
        assert_eq!(range("plain").unwrap().violation(11.0).as_deref(), Some("must be at most 10"));
        assert_eq!(range("plain").unwrap().violation(5.0), None);
        let excl = Range { exclusive_minimum: Some(0.0), ..Range::default() };
        assert_eq!(excl.violation(0.0).as_deref(), Some("must be greater than 0"));
    }
}
