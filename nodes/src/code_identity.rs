//! The code fingerprint of each node kind, computed by `build.rs` from the
//! source files the kind's module reaches (see `code_fingerprint.rs`).

include!(concat!(env!("OUT_DIR"), "/code_fingerprints.rs"));

/// Stands for a kind defined outside `src/kinds/` (test doubles in other crates):
/// nothing of this crate's source is known to be its code.
pub const UNTRACKED: &str = "untracked";

/// The fingerprint of the kind whose Rust type is `type_name`
/// (`iceg_nodes::kinds::render_views::RenderViews` -> the entry `render_views`).
pub fn for_type(type_name: &str) -> &'static str {
    let Some(rest) = type_name.strip_prefix(concat!(env!("CARGO_CRATE_NAME"), "::kinds::")) else {
        return UNTRACKED;
    };
    let module = rest.rsplit_once("::").map_or("", |(m, _)| m);
    CODE_FINGERPRINTS.iter().find(|(m, _)| *m == module).map_or(UNTRACKED, |(_, hex)| hex)
}
