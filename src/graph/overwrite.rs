//! Refuse graphs whose output-path params would overwrite what the graph reads
//! (an input file, a file inside an input folder, a graph file itself), or that
//! write one file from two nodes. Users' inputs are never modified, and two
//! writers would race, so this is checked before anything runs.

use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use iceg_nodes::value::Span;

use super::error::Diagnostic;
use super::schema::PathRole;
use super::source::SourceFile;

/// Where a path param was written in a graph file.
pub struct PathSite {
    pub path: PathBuf,
    pub role: PathRole,
    pub node: String,
    pub file: Arc<SourceFile>,
    pub span: Span,
}

/// Absolute, with `.` and `..` folded and symlinks of the longest existing
/// ancestor resolved, so two spellings of one file compare equal.
pub fn normalise(path: &Path) -> PathBuf {
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut folded = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::ParentDir => {
                folded.pop();
            }
            Component::CurDir => {}
            other => folded.push(other),
        }
    }
    let mut existing = folded.as_path();
    let mut rest = Vec::new();
    while !existing.exists() {
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return folded,
        }
    }
    let mut out = existing.canonicalize().unwrap_or_else(|_| existing.to_path_buf());
    out.extend(rest.iter().rev());
    out
}

/// One diagnostic per output path that equals, lies inside, or contains a path
/// the graph reads, or that an earlier node already writes.
pub fn check(sites: &[PathSite], graph_files: &[PathBuf]) -> Vec<Diagnostic> {
    let reads: Vec<(PathBuf, String)> = sites
        .iter()
        .filter(|s| s.role == PathRole::Input)
        .map(|s| (normalise(&s.path), format!("the input of `{}`", s.node)))
        .chain(graph_files.iter().map(|f| (normalise(f), format!("the graph file {}", f.display()))))
        .collect();
    let mut diags = Vec::new();
    let mut writers: Vec<(PathBuf, &PathSite)> = Vec::new();
    for out in sites.iter().filter(|s| s.role == PathRole::Output) {
        let target = normalise(&out.path);
        if let Some((_, first)) = writers.iter().find(|(p, s)| *p == target && s.node != out.node) {
            let msg =
                format!("output path of `{}` is also written by `{}`: {}", out.node, first.node, target.display());
            let mut d = Diagnostic::at(&out.file, out.span, "second writer", msg)
                .with_help("two nodes writing one file would race; give each its own path");
            if Arc::ptr_eq(&first.file, &out.file) {
                d = d.with_label(first.span, "first writer");
            }
            diags.push(d);
        }
        writers.push((target.clone(), out));
        let clash = reads.iter().find(|(read, _)| target.starts_with(read) || read.starts_with(&target));
        if let Some((read, what)) = clash {
            let relation = if *read == target {
                "is"
            } else if target.starts_with(read) {
                "is inside"
            } else {
                "contains"
            };
            let msg = format!(
                "output path of `{}` would overwrite what the graph reads: {} {relation} {what} ({})",
                out.node,
                target.display(),
                read.display()
            );
            diags.push(
                Diagnostic::at(&out.file, out.span, "written here", msg)
                    .with_help("write outputs to a separate file or folder; iceg never modifies its inputs"),
            );
        }
    }
    diags
}
