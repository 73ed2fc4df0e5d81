//! Every registered node kind's examples run (the nushell pattern: examples are
//! tests). A kind without an example fails here, so a new kind must bring one.

mod support;

use std::path::Path;

use iceg_nodes::registry;
use support::{Project, RunResult};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn every_kind_has_examples_and_they_run() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/data");
    let mut problems = Vec::new();
    for kind in registry::all() {
        let examples = kind.examples();
        if examples.is_empty() {
            problems.push(format!("kind `{}` has no example (add `fn examples()` to its Node impl)", kind.name()));
        }
        for (i, ex) in examples.iter().enumerate() {
            let what = format!("`{}` example {i} ({})", kind.name(), ex.description);
            if !ex.graph.contains(&format!("kind: \"{}\"", kind.name())) {
                problems.push(format!("{what} does not use the kind"));
            }
            let p = Project::new();
            copy_dir(&data, &p.path("data"));
            p.write("example.ron", ex.graph);
            let run = RunResult::from(p.iceg(&["run", "example.ron", "--json"]));
            let summary = run.events.last().cloned().unwrap_or_default();
            if run.code != 0 || summary["failed"] != 0 || summary["ran"].as_u64().unwrap_or(0) == 0 {
                problems.push(format!("{what} failed (exit {}): {}", run.code, run.stderr));
            }
            let wrote = std::fs::read_dir(p.path("out")).map(|d| d.count()).unwrap_or(0);
            if wrote == 0 {
                problems.push(format!("{what} wrote nothing under out/"));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
