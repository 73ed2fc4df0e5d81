//! Engine overhead: a null re-run (everything cached) of a 200-node graph,
//! and loading + validating a 10,000-node graph.
//! `cargo bench -j 1 --bench engine`

use std::fmt::Write as _;
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, SystemTime};

use criterion::{Criterion, criterion_group, criterion_main};
use iceg::exec::{Cache, LockMode, RunOptions, execute};

/// One photo, branches of resize -> hsv_recolor -> save_image, and one
/// thumbnail: `2 + 3 * branches` nodes.
fn branchy_graph(branches: usize) -> String {
    let mut s = String::from("(\n  nodes: {\n    \"photo\": (kind: \"load_image\", params: (path: \"in.png\")),\n");
    for i in 0..branches {
        let _ = write!(
            s,
            "    \"r{i}\": (kind: \"resize\", inputs: {{ \"image\": \"photo.image\" }}, params: (width: {w})),\n\
             \x20   \"t{i}\": (kind: \"hsv_recolor\", inputs: {{ \"image\": \"r{i}.image\" }}, params: (color: \"#3060ff\", strength: 0.5)),\n\
             \x20   \"s{i}\": (kind: \"save_image\", inputs: {{ \"image\": \"t{i}.image\" }}, params: (path: \"out/{i}.png\")),\n",
            w = 2 + i % 6
        );
    }
    s.push_str("    \"thumb\": (kind: \"resize\", inputs: { \"image\": \"photo.image\" }, params: (width: 1)),\n");
    s.push_str("  },\n)\n");
    s
}

/// One photo, then chains of 100 alternating resize / hsv_recolor nodes.
fn big_graph(nodes: usize) -> String {
    let mut s = String::from("(\n  nodes: {\n    \"photo\": (kind: \"load_image\", params: (path: \"in.png\")),\n");
    for i in 1..nodes {
        let from = if i % 100 == 1 { "photo".to_string() } else { format!("n{}", i - 1) };
        if i % 2 == 0 {
            let _ = writeln!(
                s,
                "    \"n{i}\": (kind: \"resize\", inputs: {{ \"image\": \"{from}.image\" }}, params: (width: 4)),"
            );
        } else {
            let _ = writeln!(
                s,
                "    \"n{i}\": (kind: \"hsv_recolor\", inputs: {{ \"image\": \"{from}.image\" }}, params: (color: \"#102030\")),"
            );
        }
    }
    s.push_str("  },\n)\n");
    s
}

fn age_files(dir: &Path) {
    let past = SystemTime::now() - Duration::from_secs(3600);
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let p = entry.path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != ".iceg") {
                age_files(&p);
            }
        } else if let Ok(f) = std::fs::File::options().write(true).open(&p) {
            f.set_modified(past).unwrap();
        }
    }
}

fn run_once(graph: &Path, cache_dir: &Path) -> iceg::exec::Summary {
    let g = iceg::graph::load(graph, &[]).unwrap_or_else(|e| panic!("{}", e.render()));
    let cache = Cache::open(cache_dir, LockMode::Shared).unwrap();
    let (tx, rx) = mpsc::channel();
    let summary = execute(&g, &cache, &RunOptions::default(), &tx).unwrap();
    drop(tx);
    rx.into_iter().for_each(drop);
    summary
}

fn null_rerun(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    image::RgbImage::from_fn(16, 16, |x, y| image::Rgb([x as u8 * 16, y as u8 * 16, 90]))
        .save(dir.path().join("in.png"))
        .unwrap();
    let graph = dir.path().join("g.ron");
    std::fs::write(&graph, branchy_graph(66)).unwrap();
    let cache_dir = dir.path().join(".iceg");
    assert_eq!(run_once(&graph, &cache_dir).ran, 200);
    // Old enough files get their hashes memoised, as in real use.
    age_files(dir.path());
    run_once(&graph, &cache_dir);
    c.bench_function("null re-run, 200 nodes (load graph + resolve all hits)", |b| {
        b.iter(|| {
            let s = run_once(&graph, &cache_dir);
            assert_eq!(s.cached, 200);
        })
    });
}

fn validate_big(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let graph = dir.path().join("big.ron");
    std::fs::write(&graph, big_graph(10_000)).unwrap();
    let mut group = c.benchmark_group("validation");
    group.sample_size(10);
    group.bench_function("load + validate, 10,000 nodes", |b| {
        b.iter(|| {
            let g = iceg::graph::load(&graph, &[]).unwrap_or_else(|e| panic!("{}", e.render()));
            assert_eq!(g.nodes.len(), 10_000);
        })
    });
    group.finish();
}

criterion_group!(benches, null_rerun, validate_big);
criterion_main!(benches);
