//! `iceg watch`: re-runs on changes of an input file and of the graph file,
//! survives an invalid graph, stops on --max-runs or when stdin closes.

mod support;
use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use support::*;

struct Watcher {
    child: Child,
    lines: mpsc::Receiver<serde_json::Value>,
}

impl Watcher {
    fn start(p: &Project, extra: &[&str]) -> Watcher {
        Watcher::start_with_stdin(p, extra, Stdio::piped())
    }

    fn start_with_stdin(p: &Project, extra: &[&str], stdin: Stdio) -> Watcher {
        let mut child = iceg()
            .current_dir(p.dir.path())
            .args(["watch", "g.ron", "--json", "--debounce-ms", "100"])
            .args(extra)
            .stdin(stdin)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let line = line.unwrap();
                let v = serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        Watcher { child, lines }
    }

    /// Events up to and including the next run-ending one (summary or invalid).
    fn next_run(&mut self) -> Vec<serde_json::Value> {
        let mut got = Vec::new();
        loop {
            match self.lines.recv_timeout(Duration::from_secs(30)) {
                Ok(v) => {
                    let end = v["event"] == "summary" || v["event"] == "invalid";
                    got.push(v);
                    if end {
                        return got;
                    }
                }
                Err(e) => {
                    let _ = self.child.kill();
                    panic!("no run event from iceg watch ({e}); so far: {got:?}");
                }
            }
        }
    }

    fn wait_exit(mut self) -> i32 {
        for _ in 0..300 {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status.code().unwrap_or(-1);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        panic!("iceg watch did not stop");
    }
}

fn ran(events: &[serde_json::Value]) -> Vec<String> {
    let mut ids: Vec<String> = events
        .iter()
        .filter(|e| e["event"] == "node" && e["status"] == "ran")
        .map(|e| e["node"].as_str().unwrap().to_string())
        .collect();
    ids.sort();
    ids
}

#[test]
fn watch_reruns_on_input_and_graph_edits_and_survives_an_invalid_graph() {
    let p = Project::new();
    p.png("in.png", 8, 1);
    let graph = two_branch_graph("width: 4");
    p.write("g.ron", &graph);
    let mut w = Watcher::start(&p, &["--max-runs", "4"]);

    let first = w.next_run();
    assert_eq!(ran(&first), ALL_SIX);
    assert_eq!(first.last().unwrap()["run"], 1);

    p.png("in.png", 8, 77);
    let second = w.next_run();
    assert_eq!(second.last().unwrap()["run"], 2);
    assert!(ran(&second).contains(&"photo".to_string()), "{second:?}");

    p.write("g.ron", "( nodes: { oops");
    let third = w.next_run();
    assert_eq!(third.last().unwrap()["event"], "invalid");

    p.write("g.ron", &graph.replace("#3060ff", "#ff3060"));
    let fourth = w.next_run();
    assert_eq!(fourth.last().unwrap()["run"], 4);
    assert_eq!(ran(&fourth), ["out", "tinted"]);
    assert_eq!(w.wait_exit(), 0, "stops after --max-runs");
}

#[test]
fn watch_ignores_its_own_outputs_and_stops_when_stdin_closes() {
    let p = Project::new();
    p.png("in.png", 8, 1);
    // An output beside the graph, so the run writes into a watched folder.
    p.write("g.ron", &two_branch_graph("width: 4").replace("out/thumb.png", "thumb.png"));
    let mut w = Watcher::start(&p, &[]);
    assert_eq!(ran(&w.next_run()), ALL_SIX);
    assert!(p.path("thumb.png").exists());
    // Outputs, the cache and unrelated files change; none of that may trigger a run.
    std::fs::write(p.path("unrelated.txt"), b"x").unwrap();
    assert!(w.lines.recv_timeout(Duration::from_millis(800)).is_err(), "no re-run without a relevant change");
    drop(w.child.stdin.take());
    assert_eq!(w.wait_exit(), 0);
}

#[test]
fn watch_keeps_watching_with_stdin_from_dev_null() {
    // A background job or a service has stdin at its end from the start.
    let p = Project::new();
    p.png("in.png", 8, 1);
    p.write("g.ron", &two_branch_graph("width: 4"));
    let mut w = Watcher::start_with_stdin(&p, &["--max-runs", "2"], Stdio::null());
    assert_eq!(ran(&w.next_run()), ALL_SIX);
    std::thread::sleep(Duration::from_millis(300));
    assert!(w.child.try_wait().unwrap().is_none(), "iceg watch quit on its own after the first run");
    p.png("in.png", 8, 9);
    assert!(ran(&w.next_run()).contains(&"photo".to_string()));
    assert_eq!(w.wait_exit(), 0);
}

#[test]
fn watch_with_a_malformed_set_exits_2_at_once() {
    let p = Project::new();
    p.png("in.png", 8, 1);
    p.write("g.ron", &two_branch_graph("width: 4"));
    let w = Watcher::start_with_stdin(&p, &["--set", "color"], Stdio::null());
    assert_eq!(w.wait_exit(), 2);
}

#[test]
fn watch_reruns_when_a_subgraph_file_changes() {
    let p = Project::new();
    p.png("in.png", 8, 1);
    let sub = r##"(
  params: { "color": "#ff0000" },
  inputs: { "image": "Image" },
  nodes: { "tint": (kind: "hsv_recolor", inputs: { "image": "in.image" }, params: (color: "$color")) },
  outputs: { "image": "tint.image" },
)"##;
    p.write("parts/tint.ron", sub);
    p.write(
        "g.ron",
        r#"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "in.png")),
    "part":  (kind: "parts/tint.ron", inputs: { "image": "photo.image" }),
    "out":   (kind: "save_image", inputs: { "image": "part.image" }, params: (path: "out/x.png")),
  },
)"#,
    );
    let mut w = Watcher::start(&p, &["--max-runs", "2"]);
    assert_eq!(ran(&w.next_run()), ["out", "part/tint", "photo"]);
    p.write("parts/tint.ron", &sub.replace("#ff0000", "#00ff00"));
    assert_eq!(ran(&w.next_run()), ["out", "part/tint"]);
    assert_eq!(w.wait_exit(), 0);
}
