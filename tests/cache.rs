//! Cache behaviour through the binary: keys, early cutoff, re-runs, plan, gc.

mod support;
use support::*;

fn project(small_params: &str) -> Project {
    let p = Project::new();
    p.png("in.png", 8, 10);
    p.write("g.ron", &two_branch_graph(small_params));
    p
}

#[test]
fn second_run_executes_nothing() {
    let p = project("width: 4");
    let first = p.run_json("g.ron", &[]).ok();
    assert_eq!(first.nodes("ran"), ALL_SIX);
    assert_eq!(first.summary()["ran"], 6);
    let out = p.read("out/tinted.png");
    let second = p.run_json("g.ron", &[]).ok();
    assert!(second.nodes("ran").is_empty());
    assert_eq!(second.nodes("cached"), ALL_SIX);
    assert_eq!(p.read("out/tinted.png"), out);
    assert!(p.path(".iceg/objects").is_dir(), "default cache is .iceg beside the graph");
}

#[test]
fn param_order_in_the_file_does_not_matter() {
    let p = project("width: 4, filter: lanczos3");
    p.run_json("g.ron", &[]).ok();
    p.write("g.ron", &two_branch_graph("filter: lanczos3, width: 4"));
    let r = p.run_json("g.ron", &[]).ok();
    assert!(r.nodes("ran").is_empty(), "{:?}", r.events);
}

#[test]
fn set_reruns_exactly_the_nodes_downstream() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    let r = p.run_json("g.ron", &["--set", "color=#ff0000"]).ok();
    assert_eq!(r.nodes("ran"), ["out", "tinted"]);
    assert_eq!(r.nodes("cached"), ["photo", "small", "thumb", "thumb_out"]);
    // Back to the default: everything is still cached (old entries are kept).
    let back = p.run_json("g.ron", &[]).ok();
    assert_eq!(back.nodes("ran"), ["out"], "only the output file differs from the cached entry");
}

#[test]
fn early_cutoff_keeps_dependents_cached_when_bytes_are_equal() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    // An 8x8 input at width 4 already gets height 4: new key, same bytes.
    p.write("g.ron", &two_branch_graph("width: 4, height: 4"));
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ["small"]);
    assert_eq!(r.nodes("cached"), ["out", "photo", "thumb", "thumb_out", "tinted"]);
}

#[test]
fn changed_input_file_is_noticed() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    let before = p.read("out/tinted.png");
    p.png("in.png", 8, 99);
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ALL_SIX);
    assert_ne!(p.read("out/tinted.png"), before);
}

#[test]
fn deleted_or_edited_output_file_is_recreated() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    let good = p.read("out/tinted.png");
    std::fs::remove_file(p.path("out/tinted.png")).unwrap();
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ["out"]);
    assert_eq!(p.read("out/tinted.png"), good);
    std::fs::write(p.path("out/thumb.png"), b"scribbled").unwrap();
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ["thumb_out"]);
    assert_ne!(p.read("out/thumb.png"), b"scribbled");
}

#[test]
fn force_reruns_a_node_and_all() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    let r = p.run_json("g.ron", &["--force", "small"]).ok();
    // small re-ran to identical bytes, so its dependents stay cached.
    assert_eq!(r.nodes("ran"), ["small"]);
    let r = p.run_json("g.ron", &["--force", "all"]).ok();
    assert_eq!(r.nodes("ran"), ALL_SIX);
    let bad = p.run_json("g.ron", &["--force", "smal"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("did you mean `small`"), "{}", bad.stderr);
}

#[test]
fn plan_says_why_each_node_will_run() {
    let p = project("width: 4");
    let never = p.iceg(&["plan", "g.ron"]);
    assert!(String::from_utf8_lossy(&never.stdout).contains("never run"));
    p.run_json("g.ron", &[]).ok();
    std::fs::remove_file(p.path("out/thumb.png")).unwrap();
    let out = p.iceg(&["plan", "g.ron", "--json", "--set", "color=#00ff00"]);
    assert_eq!(out.status.code(), Some(0));
    let items: Vec<serde_json::Value> =
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let item = |id: &str| items.iter().find(|i| i["node"] == id).unwrap().clone();
    assert_eq!(item("photo")["state"], "cached");
    assert_eq!(item("tinted")["state"], "will_run");
    assert_eq!(item("tinted")["reasons"][0], r##"param color: "#3060ff" -> "#00ff00""##);
    assert_eq!(item("out")["reasons"][0], "upstream will run: tinted");
    assert!(item("thumb_out")["reasons"][0].as_str().unwrap().contains("is missing"), "{:?}", item("thumb_out"));
    // Plan changes nothing: the run afterwards still has the same work.
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran"), ["thumb_out"]);
}

#[test]
fn cache_ls_gc_clean() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    let ls = p.iceg(&["cache", "ls", "g.ron"]);
    let text = String::from_utf8_lossy(&ls.stdout).to_string();
    assert!(text.contains("6 entries"), "{text}");
    std::fs::write(p.path(".iceg/tmp/stale-from-a-crash"), b"x").unwrap();
    let gc = p.iceg(&["cache", "gc", "--max-size", "0", "--cache", ".iceg"]);
    assert_eq!(gc.status.code(), Some(0), "{}", String::from_utf8_lossy(&gc.stderr));
    assert!(!p.path(".iceg/tmp/stale-from-a-crash").exists());
    let r = p.run_json("g.ron", &[]).ok();
    assert_eq!(r.nodes("ran").len(), 4, "gc to 0 bytes dropped every entry with objects: {:?}", r.nodes("ran"));
    let clean = p.iceg(&["cache", "clean", "g.ron"]);
    assert_eq!(clean.status.code(), Some(0));
    assert_eq!(p.run_json("g.ron", &[]).ok().nodes("ran"), ALL_SIX);
    assert_eq!(p.iceg(&["cache", "gc", "--max-size", "2X", "g.ron"]).status.code(), Some(2));
}

#[test]
fn running_from_another_directory_reuses_the_cache() {
    let p = project("width: 4");
    p.run_json("g.ron", &[]).ok();
    std::fs::create_dir_all(p.path("elsewhere")).unwrap();
    let again =
        RunResult::from(iceg().current_dir(p.path("elsewhere")).args(["run", "../g.ron", "--json"]).output().unwrap())
            .ok();
    assert!(again.nodes("ran").is_empty(), "the paths' spelling changed, not the files: {:?}", again.events);
    let absolute = p.path("g.ron");
    let third = RunResult::from(iceg().args(["run", absolute.to_str().unwrap(), "--json"]).output().unwrap()).ok();
    assert!(third.nodes("ran").is_empty(), "{:?}", third.events);
}

#[test]
fn gc_drops_least_recently_used_first() {
    // An old small entry and a new big one; a budget below the big one:
    // LRU drops the old one first and then, still over, the new one too.
    let p = Project::new();
    p.png("tiny.png", 2, 1);
    p.png("big.png", 64, 2);
    p.write("old.ron", r#"( nodes: { "tiny": (kind: "load_image", params: (path: "tiny.png")) } )"#);
    p.write("new.ron", r#"( nodes: { "big": (kind: "load_image", params: (path: "big.png")) } )"#);
    p.run_json("old.ron", &["--cache", "c"]).ok();
    std::thread::sleep(std::time::Duration::from_millis(50));
    p.run_json("new.ron", &["--cache", "c"]).ok();
    let sizes: Vec<(String, u64)> = String::from_utf8(p.iceg(&["cache", "ls", "--cache", "c", "--json"]).stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["node"].as_str().unwrap().to_string(), v["size"].as_u64().unwrap())
        })
        .collect();
    assert_eq!(sizes.iter().map(|s| s.0.as_str()).collect::<Vec<_>>(), ["big", "tiny"]);
    let (big, tiny) = (sizes[0].1, sizes[1].1);
    assert!(tiny < big);
    let budget = (big - 1).to_string();
    let gc = p.iceg(&["cache", "gc", "--max-size", &budget, "--cache", "c"]);
    assert_eq!(gc.status.code(), Some(0));
    assert_eq!(p.run_json("old.ron", &["--cache", "c"]).ok().nodes("ran"), ["tiny"]);
    // Now "tiny" is the newest: a budget that fits it alone keeps it and drops "big".
    let gc = p.iceg(&["cache", "gc", "--max-size", &tiny.to_string(), "--cache", "c"]);
    assert_eq!(gc.status.code(), Some(0));
    assert!(p.run_json("old.ron", &["--cache", "c"]).ok().nodes("ran").is_empty());
}

#[test]
fn explicit_cache_folder_is_used() {
    let p = project("width: 4");
    p.run_json("g.ron", &["--cache", "elsewhere"]).ok();
    assert!(p.path("elsewhere/entries").is_dir());
    assert!(!p.path(".iceg").exists());
    assert!(p.run_json("g.ron", &["--cache", "elsewhere"]).ok().nodes("ran").is_empty());
}
