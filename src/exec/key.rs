//! Cache keys: what a node's result depends on, hashed. Kept apart from the
//! cache store and the scheduler so the rule is visible in one place.

use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Everything a node's outputs are a function of.
pub struct KeyInputs<'a> {
    pub kind: &'a str,
    pub version: u32,
    /// Fingerprint of the kind's source and dependency versions (`NodeKind::code_fingerprint`).
    pub code: &'a str,
    pub params: &'a serde_json::Value,
    /// Input port -> content hash of the artifact feeding it.
    pub inputs: &'a BTreeMap<String, String>,
    /// Input file path (as resolved) -> content hash.
    pub files: &'a BTreeMap<String, String>,
    /// What of the machine the outputs depend on (`NodeKind::environment`); None adds nothing.
    pub environment: Option<&'a str>,
}

/// Hex blake3 of a length-prefixed encoding of [`KeyInputs`]; maps are sorted
/// so neither param order in the file nor link order changes the key.
pub fn node_key(k: &KeyInputs) -> String {
    let mut h = blake3::Hasher::new();
    field(&mut h, b"iceg-key-v1");
    field(&mut h, k.kind.as_bytes());
    field(&mut h, &k.version.to_le_bytes());
    field(&mut h, k.code.as_bytes());
    field(&mut h, canonical_json(k.params).as_bytes());
    h.update(&(k.inputs.len() as u64).to_le_bytes());
    for (port, hash) in k.inputs {
        field(&mut h, port.as_bytes());
        field(&mut h, hash.as_bytes());
    }
    h.update(&(k.files.len() as u64).to_le_bytes());
    for (path, hash) in k.files {
        field(&mut h, path.as_bytes());
        field(&mut h, hash.as_bytes());
    }
    // Appended only when present, so kinds without one keep their keys.
    if let Some(env) = k.environment {
        field(&mut h, b"environment");
        field(&mut h, env.as_bytes());
    }
    h.finalize().to_hex().to_string()
}

fn field(h: &mut blake3::Hasher, bytes: &[u8]) {
    h.update(&(bytes.len() as u64).to_le_bytes());
    h.update(bytes);
}

/// JSON with object keys sorted at every level, whatever map type serde_json
/// was built with (its `preserve_order` feature would keep file order).
pub fn canonical_json(v: &serde_json::Value) -> String {
    let mut out = String::new();
    write_canonical(v, &mut out);
    out
}

fn write_canonical(v: &serde_json::Value, out: &mut String) {
    use serde_json::Value as J;
    match v {
        J::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                let _ = write!(out, "{}", J::String(k.clone()));
                out.push(':');
                write_canonical(&map[k], out);
            }
            out.push('}');
        }
        J::Array(items) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(item, out);
            }
            out.push(']');
        }
        scalar => {
            let _ = write!(out, "{scalar}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn key(params: serde_json::Value, inputs: &[(&str, &str)], files: &[(&str, &str)]) -> String {
        key_with_code("c1", params, inputs, files)
    }

    fn key_with_code(code: &str, params: serde_json::Value, inputs: &[(&str, &str)], files: &[(&str, &str)]) -> String {
        let inputs = inputs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect();
        let files = files.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect();
        node_key(&KeyInputs {
            kind: "resize",
            version: 1,
            code,
            params: &params,
            inputs: &inputs,
            files: &files,
            environment: None,
        })
    }

    #[test]
    fn canonical_json_sorts_keys_at_every_level() {
        let a: serde_json::Value = serde_json::from_str(r#"{"b":1,"a":{"y":[2,{"d":1,"c":0}],"x":null}}"#).unwrap();
        assert_eq!(canonical_json(&a), r#"{"a":{"x":null,"y":[2,{"c":0,"d":1}]},"b":1}"#);
    }

    #[test]
    fn key_tracks_every_component() {
        let base = key(json!({"width": 4}), &[("image", "h1")], &[("/a.png", "f1")]);
        assert_eq!(base, key(json!({"width": 4}), &[("image", "h1")], &[("/a.png", "f1")]));
        assert_ne!(base, key(json!({"width": 5}), &[("image", "h1")], &[("/a.png", "f1")]));
        assert_ne!(base, key(json!({"width": 4}), &[("image", "h2")], &[("/a.png", "f1")]));
        assert_ne!(base, key(json!({"width": 4}), &[("mask", "h1")], &[("/a.png", "f1")]));
        assert_ne!(base, key(json!({"width": 4}), &[("image", "h1")], &[("/a.png", "f2")]));
        assert_ne!(base, key(json!({"width": 4}), &[("image", "h1")], &[]));
        assert_ne!(base, key_with_code("c2", json!({"width": 4}), &[("image", "h1")], &[("/a.png", "f1")]));
        let inputs = BTreeMap::from([("image".to_string(), "h1".to_string())]);
        let files = BTreeMap::from([("/a.png".to_string(), "f1".to_string())]);
        let params = json!({"width": 4});
        let with_env = |environment| {
            node_key(&KeyInputs {
                kind: "resize",
                version: 1,
                code: "c1",
                params: &params,
                inputs: &inputs,
                files: &files,
                environment,
            })
        };
        assert_eq!(base, with_env(None), "no environment keeps the key");
        assert_ne!(base, with_env(Some("raster=cpu")));
        assert_ne!(with_env(Some("raster=cpu")), with_env(Some("raster=gpu")));
        // Length prefixes keep field boundaries apart.
        assert_ne!(key(json!({}), &[("ab", "c")], &[]), key(json!({}), &[("a", "bc")], &[]));
    }
}
