use clap::Args;
use iceg_nodes::value::closest;
use iceg_nodes::{NodeKind, Port, registry};
use serde_json::{Value as J, json};

#[derive(Args, Debug)]
pub struct NodesArgs {
    /// Show only this kind.
    pub kind: Option<String>,
    /// Print JSON (a list of kinds, or one kind) on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: NodesArgs) -> i32 {
    let mut kinds = registry::all();
    kinds.sort_by_key(|k| k.name());
    if let Some(name) = &args.kind {
        let Some(kind) = kinds.iter().find(|k| k.name() == name) else {
            match closest(name, kinds.iter().map(|k| k.name())) {
                Some(n) => eprintln!("error: no node kind `{name}`; did you mean `{n}`?"),
                None => eprintln!("error: no node kind `{name}`; `iceg nodes` lists them"),
            }
            return 2;
        };
        kinds = vec![kind.clone()];
    }
    let described: Vec<J> = kinds.iter().map(|k| describe(k.as_ref())).collect();
    if args.json {
        let doc = if args.kind.is_some() { described[0].clone() } else { J::Array(described) };
        println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
    } else {
        for (i, d) in described.iter().enumerate() {
            if i > 0 {
                println!();
            }
            print!("{}", human(d, args.kind.is_some()));
        }
    }
    0
}

fn port_json(p: &Port, input: bool) -> J {
    let mut v = json!({"name": p.name, "type": p.ty.name(), "doc": p.doc});
    if input {
        v["required"] = json!(p.required);
    }
    v
}

/// A kind as data: ports from `inputs()/outputs()`, params from `params_schema()`.
pub fn describe(kind: &dyn NodeKind) -> J {
    let schema = kind.params_schema().to_value();
    let defs = schema.get("$defs").cloned().unwrap_or(J::Null);
    let required: Vec<&str> = schema
        .get("required")
        .and_then(J::as_array)
        .map(|a| a.iter().filter_map(J::as_str).collect())
        .unwrap_or_default();
    let mut params = Vec::new();
    if let Some(props) = schema.get("properties").and_then(J::as_object) {
        for (name, prop) in props {
            let mut p = json!({
                "name": name,
                "type": type_name(prop, &defs),
                "required": required.contains(&name.as_str()),
                "doc": prop.get("description").and_then(J::as_str).unwrap_or(""),
            });
            if let Some(d) = prop.get("default") {
                p["default"] = d.clone();
            }
            let range: serde_json::Map<String, J> = ["minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"]
                .iter()
                .filter_map(|k| prop.get(*k).map(|v| (k.to_string(), v.clone())))
                .collect();
            if !range.is_empty() {
                p["range"] = J::Object(range);
            }
            params.push(p);
        }
    }
    json!({
        "name": kind.name(),
        "version": kind.version(),
        "code": kind.code_fingerprint(),
        "examples": kind.examples().iter().map(|e| json!({"description": e.description, "graph": e.graph})).collect::<Vec<_>>(),
        "doc": kind.doc(),
        "inputs": kind.inputs().iter().map(|p| port_json(p, true)).collect::<Vec<_>>(),
        "outputs": kind.outputs().iter().map(|p| port_json(p, false)).collect::<Vec<_>>(),
        "params": params,
    })
}

/// A short type for a JSON-schema property: `integer`, `string?` (may be
/// null), `nearest|triangle` (enums), `input path`, `list of number`.
fn type_name(s: &J, defs: &J) -> String {
    if let Some(r) = s.get("$ref").and_then(J::as_str) {
        let name = r.rsplit('/').next().unwrap_or(r);
        return match defs.get(name) {
            Some(def) if def.get("enum").is_some() || def.get("oneOf").is_some() => type_name(def, defs),
            _ => name.to_string(),
        };
    }
    if let Some(values) = s.get("enum").and_then(J::as_array) {
        return values
            .iter()
            .map(|v| v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string()))
            .collect::<Vec<_>>()
            .join("|");
    }
    if let Some(c) = s.get("const") {
        return c.as_str().map(str::to_string).unwrap_or_else(|| c.to_string());
    }
    for key in ["anyOf", "oneOf"] {
        if let Some(alts) = s.get(key).and_then(J::as_array) {
            let nullable = alts.iter().any(|a| a.get("type").and_then(J::as_str) == Some("null"));
            let names: Vec<String> = alts
                .iter()
                .filter(|a| a.get("type").and_then(J::as_str) != Some("null"))
                .map(|a| type_name(a, defs))
                .collect();
            return format!("{}{}", names.join("|"), if nullable { "?" } else { "" });
        }
    }
    let format = s.get("format").and_then(J::as_str);
    match (s.get("type"), format) {
        (_, Some(iceg_nodes::params::INPUT_PATH_FORMAT)) => "input path".to_string(),
        (_, Some(iceg_nodes::params::OUTPUT_PATH_FORMAT)) => "output path".to_string(),
        (Some(J::String(t)), _) if t == "array" => {
            format!("list of {}", s.get("items").map(|i| type_name(i, defs)).unwrap_or_else(|| "any".into()))
        }
        (Some(J::String(t)), _) => t.clone(),
        (Some(J::Array(ts)), _) => {
            let nullable = ts.iter().any(|t| t == "null");
            let names: Vec<&str> = ts.iter().filter_map(J::as_str).filter(|t| *t != "null").collect();
            format!("{}{}", names.join("|"), if nullable { "?" } else { "" })
        }
        _ => "any".to_string(),
    }
}

/// `with_examples`: also the example graphs (for `iceg nodes KIND`).
fn human(d: &J, with_examples: bool) -> String {
    let mut out =
        format!("{} (v{})\n  {}\n", d["name"].as_str().unwrap_or(""), d["version"], d["doc"].as_str().unwrap_or(""));
    for (title, key) in [("inputs", "inputs"), ("outputs", "outputs")] {
        let ports = d[key].as_array().cloned().unwrap_or_default();
        if ports.is_empty() {
            continue;
        }
        out.push_str(&format!("  {title}:\n"));
        for p in ports {
            let opt = if p.get("required") == Some(&J::Bool(false)) { ", optional" } else { "" };
            out.push_str(&format!(
                "    {}: {}{opt} - {}\n",
                p["name"].as_str().unwrap_or(""),
                p["type"].as_str().unwrap_or(""),
                p["doc"].as_str().unwrap_or("")
            ));
        }
    }
    let params = d["params"].as_array().cloned().unwrap_or_default();
    if !params.is_empty() {
        out.push_str("  params:\n");
        for p in params {
            let mut line = format!("    {}: {}", p["name"].as_str().unwrap_or(""), p["type"].as_str().unwrap_or(""));
            if p["required"] == J::Bool(true) {
                line.push_str(" (required)");
            }
            if let Some(r) = p.get("range") {
                let lo = r.get("minimum").or(r.get("exclusiveMinimum")).map(J::to_string).unwrap_or_default();
                let hi = r.get("maximum").or(r.get("exclusiveMaximum")).map(J::to_string).unwrap_or_default();
                line.push_str(&format!(" [{lo}..{hi}]"));
            }
            if let Some(def) = p.get("default") {
                line.push_str(&format!(" = {def}"));
            }
            out.push_str(&format!("{line} - {}\n", p["doc"].as_str().unwrap_or("")));
        }
    }
    let examples = d["examples"].as_array().cloned().unwrap_or_default();
    if with_examples && !examples.is_empty() {
        out.push_str("  examples:\n");
        for e in examples {
            out.push_str(&format!("    {}\n", e["description"].as_str().unwrap_or("")));
            for line in e["graph"].as_str().unwrap_or("").lines() {
                out.push_str(&format!("      {line}\n"));
            }
        }
    }
    out
}
