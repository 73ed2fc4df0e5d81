//! Times `iceg::graph::load` on generated graphs (a chain of N nodes, every
//! node reading a `$param`), to keep validation linear. Not a test.
//!
//!     cargo run --release --example graph_load -- 10000 100000

use std::time::Instant;

fn main() {
    let sizes: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().expect("node count")).collect();
    let sizes = if sizes.is_empty() { vec![1_000, 10_000] } else { sizes };
    let dir = tempfile::tempdir().expect("temp dir");
    for n in sizes {
        let path = dir.path().join(format!("chain{n}.ron"));
        let mut text = String::from(
            "( params: { \"w\": 8 }, nodes: {\n \"n0\": (kind: \"load_image\", params: (path: \"a.png\")),\n",
        );
        for i in 1..n {
            text.push_str(&format!(
                " \"n{i}\": (kind: \"resize\", inputs: {{ \"image\": \"n{}.image\" }}, params: (width: \"$w\", filter: lanczos3)),\n",
                i - 1
            ));
        }
        text.push_str("} )");
        std::fs::write(&path, &text).expect("write graph");
        let runs = 5;
        let mut best = f64::INFINITY;
        for _ in 0..runs {
            let start = Instant::now();
            let g = iceg::graph::load(&path, &[]).unwrap_or_else(|e| panic!("{}", e.render_with(false)));
            best = best.min(start.elapsed().as_secs_f64());
            assert_eq!(g.nodes.len(), n);
        }
        println!("{n:>7} nodes ({:>5} KiB): best of {runs} {:.1} ms", text.len() / 1024, best * 1e3);
    }
}
