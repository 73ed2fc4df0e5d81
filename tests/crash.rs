//! Crash safety (`kill -9` mid-run) and concurrent runs sharing one cache.

mod support;
use std::process::Stdio;
use std::time::{Duration, Instant};

use support::*;

/// Enough work to take a while: 4 branches of resize -> recolour -> save.
fn busy_graph() -> String {
    let mut nodes = String::from(r#"    "photo": (kind: "load_image", params: (path: "in.png")),"#);
    for (i, w) in [301, 257, 199, 150].iter().enumerate() {
        nodes.push_str(&format!(
            r##"
    "r{i}": (kind: "resize", inputs: {{ "image": "photo.image" }}, params: (width: {w}, filter: lanczos3)),
    "t{i}": (kind: "hsv_recolor", inputs: {{ "image": "r{i}.image" }}, params: (color: "#30{i}0ff", value_shift: 0.1)),
    "s{i}": (kind: "save_image", inputs: {{ "image": "t{i}.image" }}, params: (path: "out/{i}.png", sixteen_bit: true)),"##
        ));
    }
    format!("(\n  nodes: {{\n{nodes}\n  }},\n)\n")
}

fn busy_project() -> Project {
    let p = Project::new();
    p.png("in.png", 384, 7);
    p.write("g.ron", &busy_graph());
    p
}

fn outputs(p: &Project) -> Vec<Vec<u8>> {
    (0..4).map(|i| p.read(&format!("out/{i}.png"))).collect()
}

/// A few-bit pseudo-random jitter so kills do not always land on the same instruction.
fn jitter_ms(i: u64) -> u64 {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u64;
    (nanos ^ (i * 0x9e37_79b9)) % 7
}

#[test]
fn kill_9_at_any_moment_leaves_a_usable_cache() {
    let clean = busy_project();
    let t0 = Instant::now();
    clean.run_json("g.ron", &[]).ok();
    let full = t0.elapsed();
    let expected = outputs(&clean);

    let p = busy_project();
    let mut killed_mid_run = 0;
    for (i, frac) in [0.02, 0.1, 0.25, 0.4, 0.55, 0.7, 0.85, 1.0].into_iter().enumerate() {
        // Every other run is forced, so it does the full work again (and
        // rewrites existing entries) and the later kills still land mid-run.
        let force: &[&str] = if i % 2 == 1 { &["--force", "all"] } else { &[] };
        let mut child = iceg()
            .current_dir(p.dir.path())
            .args(["run", "g.ron", "--json"])
            .args(force)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(full.mul_f64(frac) + Duration::from_millis(jitter_ms(i as u64)));
        if child.try_wait().unwrap().is_none() {
            killed_mid_run += 1;
        }
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
    }
    assert!(killed_mid_run >= 3, "only {killed_mid_run} kills landed during a run; the test proves little");

    let after = p.run_json("g.ron", &[]).ok();
    assert_eq!(after.summary()["failed"], 0);
    assert_eq!(outputs(&p), expected, "outputs after crashes equal a clean run's bytes");
    let again = p.run_json("g.ron", &[]).ok();
    assert_eq!(again.summary()["ran"], 0, "{:?}", again.events);
    // The cache stays manageable: ls and gc work and leave it valid.
    assert_eq!(p.iceg(&["cache", "ls", "g.ron"]).status.code(), Some(0));
    assert_eq!(p.iceg(&["cache", "gc", "g.ron", "--max-size", "1G"]).status.code(), Some(0));
    assert_eq!(std::fs::read_dir(p.path(".iceg/tmp")).unwrap().count(), 0, "gc removed crash leftovers");
    assert_eq!(p.run_json("g.ron", &[]).ok().summary()["ran"], 0);
}

#[test]
fn two_concurrent_runs_on_one_cache_both_succeed() {
    let clean = busy_project();
    clean.run_json("g.ron", &[]).ok();
    let expected = outputs(&clean);

    let p = busy_project();
    let spawn = || {
        iceg()
            .current_dir(p.dir.path())
            .args(["run", "g.ron", "--json", "--jobs", "2"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    for child in [a, b] {
        let r = RunResult::from(child.wait_with_output().unwrap()).ok();
        let s = r.summary();
        assert_eq!(s["ran"].as_u64().unwrap() + s["cached"].as_u64().unwrap(), 13, "{s}");
    }
    assert_eq!(outputs(&p), expected);
    assert_eq!(p.run_json("g.ron", &[]).ok().summary()["ran"], 0);
}
