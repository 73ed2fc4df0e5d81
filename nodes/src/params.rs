//! Param types with meaning beyond their serde shape. The engine finds them
//! through the JSON schema `format` (never by node name): it resolves these
//! paths against the graph file's folder, keys input files by content, and
//! re-creates output files that went missing or were changed.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub const INPUT_PATH_FORMAT: &str = "iceg-input-path";
pub const OUTPUT_PATH_FORMAT: &str = "iceg-output-path";

/// A file (or folder) the node reads.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct InputPath(pub PathBuf);

/// A file the node writes for the user.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct OutputPath(pub PathBuf);

fn path_schema(format: &str) -> schemars::Schema {
    schemars::json_schema!({ "type": "string", "format": format })
}

impl schemars::JsonSchema for InputPath {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "InputPath".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        path_schema(INPUT_PATH_FORMAT)
    }
}

impl schemars::JsonSchema for OutputPath {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "OutputPath".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        path_schema(OUTPUT_PATH_FORMAT)
    }
}
