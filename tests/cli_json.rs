//! The CLI's contract: the `--json` stream, exit codes, failures, `nodes`, `graph --dot`, subgraphs.

mod support;
use support::*;

/// Two independent branches; `bad.png` is not an image.
const FAILING: &str = r#"(
  nodes: {
    "good":      (kind: "load_image", params: (path: "in.png")),
    "good_half": (kind: "resize", inputs: { "image": "good.image" }, params: (width: 4)),
    "good_out":  (kind: "save_image", inputs: { "image": "good_half.image" }, params: (path: "out/good.png")),
    "bad":       (kind: "load_image", params: (path: "bad.png")),
    "bad_out":   (kind: "save_image", inputs: { "image": "bad.image" }, params: (path: "out/bad.png")),
  },
)"#;

fn failing_project() -> Project {
    let p = Project::new();
    p.png("in.png", 8, 1);
    p.write("bad.png", "this is not a png");
    p.write("g.ron", FAILING);
    p
}

#[test]
fn json_stream_has_one_object_per_node_and_a_summary() {
    let p = Project::new();
    p.png("in.png", 8, 3);
    p.write("g.ron", &two_branch_graph("width: 4"));
    let r = p.run_json("g.ron", &["--jobs", "2"]).ok();
    assert_eq!(r.events.len(), 7, "{:?}", r.events);
    for e in &r.events[..6] {
        assert_eq!(e["event"], "node");
        assert!(e["node"].is_string() && e["kind"].is_string() && e["seconds"].is_f64(), "{e}");
        assert_eq!(e["status"], "ran");
        assert!(e.get("error").is_none());
    }
    assert_eq!(r.node("small")["kind"], "resize");
    // A node's event comes after those of the nodes feeding it.
    let pos = |id: &str| r.events.iter().position(|e| e["node"] == id).unwrap();
    assert!(pos("photo") < pos("small") && pos("small") < pos("tinted") && pos("tinted") < pos("out"));
    let s = &r.events[6];
    assert_eq!(
        (s["event"].as_str(), s["ran"].as_u64(), s["cached"].as_u64(), s["failed"].as_u64()),
        (Some("summary"), Some(6), Some(0), Some(0))
    );
    assert!(s["seconds"].as_f64().unwrap() >= 0.0);
}

#[test]
fn failing_node_exits_1_with_its_error_and_keeps_what_succeeded() {
    let p = failing_project();
    let r = p.run_json("g.ron", &["--keep-going"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert_eq!(r.nodes("failed"), ["bad"]);
    let err = r.node("bad")["error"].as_str().unwrap();
    assert!(err.contains("bad.png"), "error names the file: {err}");
    assert_eq!(r.nodes("ran"), ["good", "good_half", "good_out"]);
    assert_eq!((r.summary()["failed"].as_u64(), r.summary()["skipped"].as_u64()), (Some(1), Some(1)));
    assert!(p.path("out/good.png").exists() && !p.path("out/bad.png").exists());

    // Without --keep-going: still exit 1, and whatever had succeeded is cached.
    let r2 = p.run_json("g.ron", &[]);
    assert_eq!(r2.code, 1);
    assert_eq!(r2.nodes("failed"), ["bad"]);
    assert!(r2.nodes("ran").is_empty(), "the good branch was cached: {:?}", r2.events);

    p.png("bad.png", 8, 2);
    let fixed = p.run_json("g.ron", &[]).ok();
    assert_eq!(fixed.nodes("ran"), ["bad", "bad_out"]);
    assert_eq!(fixed.nodes("cached"), ["good", "good_half", "good_out"]);
}

#[test]
fn human_output_goes_to_stderr_and_names_the_failure() {
    let p = failing_project();
    let out = p.iceg(&["run", "g.ron", "-k"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("failed bad (load_image)") && err.contains("bad.png"), "{err}");
    assert!(err.contains("3 ran, 0 cached, 1 failed, 1 not run"), "{err}");
}

#[test]
fn invalid_graph_or_usage_exits_2_and_runs_nothing() {
    let p = Project::new();
    p.write("g.ron", r#"(nodes: { "a": (kind: "resise", params: ()) })"#);
    let r = p.run_json("g.ron", &[]);
    assert_eq!(r.code, 2);
    assert!(r.events.is_empty(), "nothing on stdout: {:?}", r.events);
    assert!(r.stderr.contains("g.ron"), "{}", r.stderr);
    assert!(!p.path(".iceg").exists());
    assert_eq!(p.iceg(&["run", "missing.ron"]).status.code(), Some(2));
    assert_eq!(p.iceg(&["run", "g.ron", "--jobs", "0"]).status.code(), Some(2));
    assert_eq!(p.iceg(&["run"]).status.code(), Some(2));
}

#[test]
fn nodes_json_lists_kinds_with_ports_and_params() {
    let p = Project::new();
    let out = p.iceg(&["nodes", "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let kinds: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<&str> = kinds.as_array().unwrap().iter().map(|k| k["name"].as_str().unwrap()).collect();
    for k in ["hsv_recolor", "load_image", "resize", "save_image"] {
        assert!(names.contains(&k), "{names:?}");
    }
    let resize = kinds.as_array().unwrap().iter().find(|k| k["name"] == "resize").unwrap();
    assert_eq!(resize["inputs"][0]["name"], "image");
    assert_eq!(resize["inputs"][0]["type"], "Image");
    assert_eq!(resize["inputs"][0]["required"], true);
    assert_eq!(resize["outputs"][0]["type"], "Image");
    let width = resize["params"].as_array().unwrap().iter().find(|p| p["name"] == "width").unwrap();
    assert_eq!(width["range"]["minimum"], 1);
    assert_eq!(width["range"]["maximum"], 16384);
    assert!(width["doc"].as_str().unwrap().contains("width"));
    let filter = resize["params"].as_array().unwrap().iter().find(|p| p["name"] == "filter").unwrap();
    assert_eq!(filter["default"], "triangle");
    assert!(filter["type"].as_str().unwrap().contains("lanczos3"));
    let load = kinds.as_array().unwrap().iter().find(|k| k["name"] == "load_image").unwrap();
    assert_eq!(load["params"][0]["type"], "input path");
    assert_eq!(load["params"][0]["required"], true);

    let one = p.iceg(&["nodes", "save_image", "--json"]);
    let one: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
    assert_eq!(one["name"], "save_image");
    assert!(one["examples"][0]["graph"].as_str().unwrap().contains("kind: \"save_image\""));
    assert_eq!(one["code"].as_str().unwrap().len(), 64);
    let human = String::from_utf8_lossy(&p.iceg(&["nodes", "resize"]).stdout).into_owned();
    assert!(human.contains("examples:") && human.contains("kind: \"resize\""), "{human}");
    let typo = p.iceg(&["nodes", "resise"]);
    assert_eq!(typo.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&typo.stderr).contains("did you mean `resize`"));
}

#[test]
fn dot_colours_nodes_by_cache_state() {
    let p = Project::new();
    p.png("in.png", 8, 3);
    p.write("g.ron", &two_branch_graph("width: 4"));
    p.run_json("g.ron", &[]).ok();
    let out = p.iceg(&["graph", "g.ron", "--dot", "--set", "color=#00ff00"]);
    assert_eq!(out.status.code(), Some(0));
    let dot = String::from_utf8(out.stdout).unwrap();
    assert!(dot.starts_with("digraph iceg {"));
    let line = |id: &str| dot.lines().find(|l| l.trim_start().starts_with(&format!("\"{id}\" ["))).unwrap().to_string();
    assert!(line("photo").contains("(cached)") && line("photo").contains("#b8e0b0"));
    assert!(line("tinted").contains("(will run)") && line("tinted").contains("#f5c38a"));
    assert!(dot.contains("\"small\" -> \"tinted\""));
}

#[test]
fn subgraph_nodes_run_and_cache_under_their_ids() {
    let p = Project::new();
    p.png("in.png", 8, 3);
    p.png("style.png", 4, 200);
    p.write(
        "parts/recolor_from.ron",
        r#"(
  params: { "strength": 1.0 },
  inputs: { "image": "Image", "source": "Image" },
  nodes: {
    "recolor": (kind: "hsv_recolor", inputs: { "image": "in.image", "source": "in.source" }, params: (strength: "$strength")),
  },
  outputs: { "image": "recolor.image" },
)"#,
    );
    p.write(
        "g.ron",
        r#"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "in.png")),
    "style": (kind: "load_image", params: (path: "style.png")),
    "styled": (kind: "parts/recolor_from.ron", inputs: { "image": "photo.image", "source": "style.image" }, params: (strength: 0.5)),
    "out": (kind: "save_image", inputs: { "image": "styled.image" }, params: (path: "out/styled.png")),
  },
)"#,
    );
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ["out", "photo", "style", "styled/recolor"]);
    assert!(p.path("out/styled.png").exists());
    // Forcing the subgraph id forces its inner nodes.
    let forced = p.run_json("g.ron", &["--force", "styled"]).ok();
    assert_eq!(forced.nodes("ran"), ["styled/recolor"]);
    // Editing the subgraph file re-runs its node and what follows.
    let sub = std::fs::read_to_string(p.path("parts/recolor_from.ron")).unwrap();
    p.write("parts/recolor_from.ron", &sub.replace("\"strength\": 1.0", "\"strength\": 1.0, \"unused\": 1"));
    assert!(p.run_json("g.ron", &[]).ok().nodes("ran").is_empty(), "an unused param changes nothing");
    p.write("g.ron", &std::fs::read_to_string(p.path("g.ron")).unwrap().replace("strength: 0.5", "strength: 0.25"));
    assert_eq!(p.run_json("g.ron", &[]).ok().nodes("ran"), ["out", "styled/recolor"]);
}

#[cfg(unix)]
#[test]
fn a_closed_stdout_pipe_ends_quietly_not_in_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    let p = Project::new();
    p.png("in.png", 8, 3);
    p.write("g.ron", &two_branch_graph("width: 4"));
    p.run_json("g.ron", &[]).ok();
    for args in [&["nodes"][..], &["graph", "g.ron", "--dot"], &["plan", "g.ron"], &["cache", "ls", "g.ron"]] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = iceg()
            .current_dir(p.dir.path())
            .args(args)
            .stdout(writer)
            .stderr(std::process::Stdio::piped())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "iceg {args:?}: {stderr}");
        // SIGPIPE is 13 on Linux and macOS.
        assert_eq!(out.status.signal(), Some(13), "iceg {args:?}: {:?}", out.status);
    }
}

#[test]
fn a_graph_that_would_overwrite_its_input_or_write_a_file_twice_exits_2() {
    let p = Project::new();
    p.png("in.png", 8, 3);
    let before = p.read("in.png");
    p.write(
        "over.ron",
        r#"( nodes: {
  "a": (kind: "load_image", params: (path: "in.png")),
  "r": (kind: "resize", inputs: { "image": "a.image" }, params: (width: 4)),
  "s": (kind: "save_image", inputs: { "image": "r.image" }, params: (path: "./in.png")),
} )"#,
    );
    let r = p.run_json("over.ron", &[]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("in.png") && r.stderr.contains("is the input of `a`"), "{}", r.stderr);
    assert_eq!(p.read("in.png"), before, "the input file was modified");
    assert!(!p.path(".iceg").exists(), "nothing may run");

    p.write(
        "twice.ron",
        r#"( nodes: {
  "a": (kind: "load_image", params: (path: "in.png")),
  "s1": (kind: "save_image", inputs: { "image": "a.image" }, params: (path: "out/x.png")),
  "s2": (kind: "save_image", inputs: { "image": "a.image" }, params: (path: "out/../out/x.png")),
} )"#,
    );
    let r = p.run_json("twice.ron", &[]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("output path of `s2` is also written by `s1`"), "{}", r.stderr);
    assert!(!p.path("out/x.png").exists());
}

#[test]
fn out_of_range_train_flags_are_usage_errors_naming_the_flag() {
    let p = Project::new();
    for (flag, value, why) in [
        ("--iters", "0", "must be at least 1"),
        ("--sh-degree", "4", "must be at most 3"),
        ("--ssim-weight", "1.5", "must be at most 1"),
        ("--opacity-reg", "-0.5", "must be at least 0"),
        ("--points", "0", "must be at least 1"),
        ("--downscale", "3", "must be one of"),
        ("--background", "red", "must start with '#'"),
    ] {
        let out = p.iceg(&["train", "nowhere", "--out", "x.ply", &format!("{flag}={value}")]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {stderr}");
        assert!(stderr.contains(flag) && stderr.contains(why), "{flag} {value}: {stderr}");
    }
}
