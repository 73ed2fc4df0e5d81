//! `iceg check` on good and bad graphs: exit codes, messages and exact
//! `file:line:col` locations; plus loader results (flattening, paths, params).

use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const FIXTURES: &str = "tests/fixtures/graphs";

struct Out {
    code: i32,
    stdout: String,
    stderr: String,
}

fn check(graph: &str, sets: &[&str]) -> Out {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_iceg"));
    cmd.current_dir(ROOT).arg("check").arg(graph);
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let out = cmd.output().expect("run iceg");
    Out {
        code: out.status.code().expect("exit code"),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn fixture(name: &str) -> String {
    format!("{FIXTURES}/{name}")
}

/// `iceg check` fails with exit 2, and the report holds `message` at `location`.
fn assert_invalid(graph: &str, sets: &[&str], location: &str, message: &str) -> Out {
    let out = check(graph, sets);
    assert_eq!(out.code, 2, "exit code for {graph}; stderr:\n{}", out.stderr);
    assert!(out.stderr.contains(message), "expected message {message:?} in:\n{}", out.stderr);
    assert!(out.stderr.contains(&format!("[{location}]")), "expected location {location} in:\n{}", out.stderr);
    assert!(!out.stderr.contains("panicked"), "{}", out.stderr);
    assert!(!out.stderr.contains('\u{1b}'), "no colour codes when not a terminal:\n{}", out.stderr);
    out
}

fn err(name: &str) -> String {
    fixture(&format!("errors/{name}.ron"))
}

#[test]
fn valid_graph_checks_ok() {
    let out = check(&fixture("valid.ron"), &[]);
    assert_eq!((out.code, out.stdout.as_str()), (0, "ok: 4 nodes\n"), "{}", out.stderr);
}

#[test]
fn missing_input_file_is_a_graph_error_at_its_path() {
    let f = err("missing_file");
    let out = assert_invalid(&f, &[], &format!("{f}:3:50"), "no_such_photo.png of `photo` does not exist");
    assert!(out.stderr.contains("no such file or folder"), "{}", out.stderr);
    // Also through a `$param` bound by `--set`, and `iceg run` refuses before running anything.
    let v = fixture("valid.ron");
    assert_invalid(&v, &["image=nowhere.png"], &format!("{v}:5:51"), "nowhere.png of `photo` does not exist");
    let dir = tempfile::tempdir().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_iceg"))
        .current_dir(ROOT)
        .args(["run", &f, "--cache"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(!Path::new(ROOT).join(FIXTURES).join("errors/out").exists(), "nothing ran");
}

#[test]
fn syntax_error() {
    let f = err("syntax");
    assert_invalid(&f, &[], &format!("{f}:3:34"), "syntax error: expected `,` or `)`: found `p`");
}

#[test]
fn unknown_kind_suggests_closest() {
    let f = err("unknown_kind");
    let out = assert_invalid(&f, &[], &format!("{f}:4:21"), "unknown node kind `resise`");
    assert!(out.stderr.contains("did you mean `resize`?"), "{}", out.stderr);
}

#[test]
fn unknown_param() {
    let f = err("unknown_param");
    assert_invalid(&f, &[], &format!("{f}:4:76"), "unknown field `widht`, did you mean `width`?");
}

#[test]
fn missing_required_param() {
    let f = err("missing_param");
    assert_invalid(&f, &[], &format!("{f}:3:43"), "invalid params for `photo` (load_image): missing field `path`");
}

#[test]
fn wrong_param_type() {
    let f = err("wrong_type");
    assert_invalid(&f, &[], &format!("{f}:4:83"), "expected u32, found string \"abc\"");
}

#[test]
fn out_of_range_value() {
    let f = err("out_of_range");
    assert_invalid(
        &f,
        &[],
        &format!("{f}:4:110"),
        "param `strength` of `tinted` (hsv_recolor) is out of range: 1.5 must be at most 1",
    );
}

#[test]
fn link_to_unknown_node() {
    let f = err("unknown_node");
    let out = assert_invalid(&f, &[], &format!("{f}:4:50"), "link \"phot.image\": there is no node `phot`");
    assert!(out.stderr.contains("did you mean `photo`?"), "{}", out.stderr);
}

#[test]
fn link_to_unknown_output_port() {
    let f = err("unknown_output");
    let out = assert_invalid(&f, &[], &format!("{f}:4:50"), "node `photo` (load_image) has no output `imag`");
    assert!(out.stderr.contains("did you mean `photo.image`?"), "{}", out.stderr);
}

#[test]
fn type_mismatch_names_both_types() {
    let f = err("type_mismatch");
    // Outside: an Image feeds the subgraph's Splat input.
    assert_invalid(
        &f,
        &[],
        &format!("{f}:4:65"),
        "type mismatch: \"photo.image\" is Image, but subgraph input `scene` of",
    );
    // Inside (pointing into the subgraph file): the Splat input feeds an Image port.
    let sub = format!("{FIXTURES}/errors/../sub/takes_splat.ron");
    assert_invalid(
        &f,
        &[],
        &format!("{sub}:5:50"),
        "\"in.scene\" is Splat, but input `image` of `small` (resize) takes Image",
    );
}

#[test]
fn missing_required_input() {
    let f = err("missing_input");
    assert_invalid(&f, &[], &format!("{f}:4:5"), "node `small` (resize) is missing required input `image` (Image)");
}

#[test]
fn unknown_input_port() {
    let f = err("unknown_input_port");
    let out = assert_invalid(&f, &[], &format!("{f}:4:65"), "node `small` (resize) has no input `imgae`");
    assert!(out.stderr.contains("did you mean `image`?"), "{}", out.stderr);
}

#[test]
fn duplicate_node_id_points_at_the_second_and_labels_the_first() {
    let f = err("duplicate_id");
    let out = assert_invalid(&f, &[], &format!("{f}:5:5"), "duplicate node id `photo`");
    assert!(out.stderr.contains("first defined here") && out.stderr.contains("defined again here"), "{}", out.stderr);
}

#[test]
fn cycle_names_every_node_in_order() {
    let f = err("cycle");
    assert_invalid(&f, &[], &format!("{f}:3:5"), "cycle: a -> b -> c -> a");
}

#[test]
fn unknown_param_reference() {
    let f = err("unknown_param_ref");
    let out = assert_invalid(&f, &[], &format!("{f}:5:89"), "unknown graph param `$colour`");
    assert!(out.stderr.contains("did you mean `$color`?"), "{}", out.stderr);
    // The node's params are not parsed again with the unsubstituted text.
    assert!(!out.stderr.contains("must start with '#'"), "{}", out.stderr);
}

#[test]
fn unknown_set_key() {
    let out = check(&fixture("valid.ron"), &["colr=#ffffff"]);
    assert_eq!(out.code, 2);
    assert!(out.stderr.contains("--set colr=#ffffff: the graph has no param `colr`"), "{}", out.stderr);
    assert!(out.stderr.contains("did you mean `color`?"), "{}", out.stderr);
}

#[test]
fn set_values_keep_the_default_type() {
    // Strings are literal, other types parse as RON and must match the default.
    assert_eq!(check(&fixture("valid.ron"), &["color=#00ff00", "width=64"]).code, 0);
    let out = assert_invalid(
        &fixture("valid.ron"),
        &["width=abc"],
        "--set width:1:1",
        "--set width=abc: expected integer like the default, found string",
    );
    assert!(out.stderr.contains("abc"));
    // The substituted value is still checked by the node that uses it.
    let f = fixture("valid.ron");
    assert_invalid(
        &f,
        &["width=0"],
        &format!("{f}:6:84"),
        "param `width` of `small` (resize) is out of range: 0 must be at least 1",
    );
    assert_invalid(&f, &["color=blue"], &format!("{f}:7:89"), "colour \"blue\" must start with '#'");
    let bad_syntax = check(&f, &["width=[1,"]);
    assert_eq!(bad_syntax.code, 2);
    assert!(bad_syntax.stderr.contains("--set width: syntax error"), "{}", bad_syntax.stderr);
    // Malformed --set is a usage error (exit 2) from clap.
    assert_eq!(check(&f, &["novalue"]).code, 2);
}

#[test]
fn missing_subgraph_file() {
    let f = err("subgraph_missing");
    assert_invalid(
        &f,
        &[],
        &format!("{f}:3:20"),
        "cannot read graph file tests/fixtures/graphs/errors/../sub/does_not_exist.ron",
    );
}

#[test]
fn invalid_subgraph_points_into_that_file() {
    let f = err("subgraph_invalid");
    let sub = format!("{FIXTURES}/errors/../sub/broken.ron");
    assert_invalid(&f, &[], &format!("{sub}:5:5"), "duplicate node id `small`");
    assert_invalid(&f, &[], &format!("{f}:4:20"), "subgraph tests/fixtures/graphs/errors/../sub/broken.ron is invalid");
}

#[test]
fn recursive_inclusion() {
    let f = err("recursive_a");
    let b = err("recursive_b");
    assert_invalid(
        &f,
        &[],
        &format!("{b}:3:17"),
        "includes itself: recursive_a.ron -> recursive_b.ron -> recursive_a.ron",
    );
}

#[test]
fn missing_graph_file() {
    let out = check("tests/fixtures/graphs/nope.ron", &[]);
    assert_eq!(out.code, 2);
    assert!(out.stderr.contains("cannot read graph file tests/fixtures/graphs/nope.ron"), "{}", out.stderr);
}

#[test]
fn deep_nesting_is_a_diagnostic_not_a_stack_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deep.ron");
    let text = format!("( nodes: {{}}, params: {{ \"x\": {} }} )", "[".repeat(50_000));
    std::fs::write(&path, text).unwrap();
    let out = check(path.to_str().unwrap(), &[]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("nested more than 128 levels deep"), "{}", out.stderr);
    // `(` and `{` are two levels: the 127th `[` (after 28 other characters) is the 129th.
    assert!(out.stderr.contains(&format!("{}:1:{}]", path.display(), 28 + 127)), "{}", out.stderr);
}

#[test]
fn several_independent_errors_are_reported_together() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.ron");
    let text = r#"(
  nodes: {
    "a": (kind: "resise"),
    "b": (kind: "resize", inputs: { "image": "zz.image" }, params: (width: 8)),
    "c": (kind: "hsv_recolor", inputs: { "image": "b.image" }, params: (strength: "x")),
  },
)"#;
    std::fs::write(&path, text).unwrap();
    let out = check(path.to_str().unwrap(), &[]);
    assert_eq!(out.code, 2);
    let p = path.display();
    for (loc, msg) in [
        (format!("{p}:3:17"), "unknown node kind `resise`"),
        (format!("{p}:4:46"), "there is no node `zz`"),
        (format!("{p}:5:83"), "expected f32, found string \"x\""),
    ] {
        assert!(out.stderr.contains(&format!("[{loc}]")) && out.stderr.contains(msg), "{loc} {msg}:\n{}", out.stderr);
    }
    assert!(out.stderr.contains("3 errors"), "{}", out.stderr);
}

// ---- loader results, through the library ----

fn load(rel: &str, sets: &[(&str, &str)]) -> iceg::graph::FlatGraph {
    let sets: Vec<(String, String)> = sets.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let path = Path::new(ROOT).join(FIXTURES).join(rel);
    iceg::graph::load(&path, &sets).unwrap_or_else(|e| panic!("{}", e.render_with(false)))
}

fn fixtures_dir() -> PathBuf {
    Path::new(ROOT).join(FIXTURES)
}

#[test]
fn subgraphs_flatten_with_prefixed_ids_rewired_links_and_bound_params() {
    let g = load("with_subgraph.ron", &[]);
    let ids: Vec<&str> = g.nodes.iter().map(|n| n.id.as_str()).collect();
    assert_eq!(ids, ["photo", "part/mask", "part/tint", "other/mask", "other/tint", "out"]);
    let by_id = |id: &str| g.nodes.iter().position(|n| n.id == id).unwrap();
    let links = |id: &str| {
        let mut l: Vec<(String, String, String)> = g.nodes[by_id(id)]
            .inputs
            .iter()
            .map(|l| (l.port.clone(), g.nodes[l.from].id.clone(), l.from_port.clone()))
            .collect();
        l.sort();
        l
    };
    let s = |a: &str, b: &str, c: &str| (a.to_string(), b.to_string(), c.to_string());
    // `in.image` of `part` is `photo.image`; of `other` it is `part.image` = `part/tint.image`.
    assert_eq!(links("part/tint"), [s("image", "photo", "image"), s("mask", "part/mask", "image")]);
    assert_eq!(links("other/tint"), [s("image", "part/tint", "image"), s("mask", "other/mask", "image")]);
    assert_eq!(links("out"), [s("image", "other/tint", "image")]);
    // Params bound by the including node, defaults otherwise, `$tint` from the outer graph.
    let canon = |id: &str| g.nodes[by_id(id)].params.canonical.clone();
    assert_eq!(canon("part/tint")["color"], "#ff0000");
    assert_eq!(canon("part/tint")["strength"], 0.5);
    assert_eq!(canon("other/tint")["color"], "#00ff00");
    assert_eq!(canon("other/tint")["strength"], 1.0);
    // Every file read, root first, each once.
    let names: Vec<String> = g.files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["with_subgraph.ron", "recolor_part.ron"]);
}

#[test]
fn relative_paths_resolve_against_the_file_that_gave_the_value() {
    let g = load("with_subgraph.ron", &[]);
    let dir = fixtures_dir();
    let node = |id: &str| g.nodes.iter().find(|n| n.id == id).unwrap();
    // Written in the root file.
    assert_eq!(node("photo").input_files, [dir.join("photo.png")]);
    assert_eq!(node("out").output_files, [dir.join("out/result.png")]);
    assert!(node("out").input_files.is_empty());
    // The subgraph's own default: its folder.
    assert_eq!(node("part/mask").input_files, [dir.join("sub/mask.png")]);
    // Bound from the root graph's `$mask`: the root's folder.
    assert_eq!(node("other/mask").input_files, [dir.join("masks/outer.png")]);
    // The typed params see the resolved path too.
    assert_eq!(node("other/mask").params.canonical["path"], dir.join("masks/outer.png").to_str().unwrap());
    // `--set` values resolve against the current directory.
    // (Tests run in the package root.)
    let rel = format!("{FIXTURES}/photo.png");
    let g = load("with_subgraph.ron", &[("mask", &rel)]);
    let other = g.nodes.iter().find(|n| n.id == "other/mask").unwrap();
    assert_eq!(other.input_files, [PathBuf::from(&rel)]);
    // Absolute paths stay as they are.
    let abs = dir.join("photo.png");
    let g = load("with_subgraph.ron", &[("mask", abs.to_str().unwrap())]);
    let other = g.nodes.iter().find(|n| n.id == "other/mask").unwrap();
    assert_eq!(other.input_files, [abs]);
}

#[test]
fn set_overrides_replace_defaults() {
    let g = load("valid.ron", &[("color", "#00ff00"), ("width", "64")]);
    let node = |id: &str| g.nodes.iter().find(|n| n.id == id).unwrap();
    assert_eq!(node("tinted").params.canonical["color"], "#00ff00");
    assert_eq!(node("small").params.canonical["width"], 64);
    // Bare identifier and integer coercion worked in the file itself.
    assert_eq!(node("small").params.canonical["filter"], "lanczos3");
    assert_eq!(node("tinted").params.canonical["strength"], 1.0);
}

#[test]
fn dollar_escapes_and_bad_references() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dollar.ron");
    let text = r#"(
  nodes: {
    "photo": (kind: "load_image", params: (path: "$$weird.png")),
    "tinted": (kind: "hsv_recolor", inputs: { "image": "photo.image" }, params: (color: "$ red")),
  },
)"#;
    std::fs::write(&path, text).unwrap();
    std::fs::write(dir.path().join("$weird.png"), b"").unwrap();
    let e = iceg::graph::load(&path, &[]).err().expect("invalid");
    let lines: Vec<String> = e.diagnostics().iter().map(|d| d.line()).collect();
    assert_eq!(lines, [format!("{}:4:89: \"$ red\" is not a graph param reference", path.display())]);
    std::fs::write(&path, text.replace("$ red", "#ff0000")).unwrap();
    let g = iceg::graph::load(&path, &[]).unwrap();
    assert_eq!(g.nodes[0].input_files, [dir.path().join("$weird.png")]);
}

#[test]
fn ten_thousand_nodes_validate_quickly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.ron");
    let n = 10_000;
    let mut text =
        String::from("( params: { \"w\": 8 }, nodes: {\n \"n0\": (kind: \"load_image\", params: (path: \"a.png\")),\n");
    for i in 1..n {
        text.push_str(&format!(
            " \"n{i}\": (kind: \"resize\", inputs: {{ \"image\": \"n{}.image\" }}, params: (width: \"$w\")),\n",
            i - 1
        ));
    }
    text.push_str("} )");
    std::fs::write(&path, &text).unwrap();
    std::fs::write(dir.path().join("a.png"), b"").unwrap();
    let start = std::time::Instant::now();
    let g = iceg::graph::load(&path, &[]).unwrap();
    let took = start.elapsed();
    assert_eq!(g.nodes.len(), n);
    assert_eq!(g.nodes[n - 1].inputs[0].from, n - 2);
    // Not a speed target (that is the bench); this catches accidental O(n^2).
    assert!(took.as_secs_f64() < 5.0, "loading {n} nodes took {took:?}");

    // A 10,000-node cycle is found without deep recursion.
    let cyclic = text.replace(
        "\"n0\": (kind: \"load_image\", params: (path: \"a.png\"))",
        &format!("\"n0\": (kind: \"resize\", inputs: {{ \"image\": \"n{}.image\" }}, params: (width: 8))", n - 1),
    );
    std::fs::write(&path, cyclic).unwrap();
    let e = iceg::graph::load(&path, &[]).err().expect("cycle");
    assert_eq!(e.diagnostics().len(), 1);
    assert!(e.diagnostics()[0].message.starts_with("cycle: n0 -> n1 -> n2"), "{}", e.diagnostics()[0].message);
    assert!(e.diagnostics()[0].message.contains("n9999 -> n0"));
    // Every node is named in the message; the snippet labels stay a screenful.
    let labels = e.render().matches("on the cycle").count();
    assert!((1..=16).contains(&labels), "{labels} labels");
}

#[test]
fn columns_count_characters_not_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("utf8.ron");
    // "é" is two bytes: the bad kind starts at character 26, byte 27.
    std::fs::write(&path, "(nodes: { \"café\": (kind: \"ü_nope\") })").unwrap();
    let out = check(path.to_str().unwrap(), &[]);
    assert_eq!(out.code, 2);
    assert!(out.stderr.contains(&format!("[{}:1:26]", path.display())), "{}", out.stderr);
}

#[test]
fn mutated_graph_files_never_panic_the_loader() {
    let dir = tempfile::tempdir().unwrap();
    let sub_dir = dir.path().join("sub");
    std::fs::create_dir(&sub_dir).unwrap();
    let fixtures = fixtures_dir();
    let sub = std::fs::read(fixtures.join("sub/recolor_part.ron")).unwrap();
    let root = std::fs::read(fixtures.join("with_subgraph.ron")).unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) as usize
    };
    let alphabet = b"()[]{}:,.\"$/\\#0123456789-eabinrs_ \n";
    for round in 0..300 {
        // Mutate either file: a byte replaced, inserted or dropped, or a truncation.
        let (mut r, mut s) = (root.clone(), sub.clone());
        let target = if round % 2 == 0 { &mut r } else { &mut s };
        for _ in 0..1 + next() % 4 {
            let at = next() % target.len();
            match next() % 4 {
                0 => target[at] = alphabet[next() % alphabet.len()],
                1 => target.insert(at, (next() % 256) as u8),
                2 => {
                    target.remove(at);
                }
                _ => target.truncate(at.max(1)),
            }
        }
        std::fs::write(dir.path().join("with_subgraph.ron"), &r).unwrap();
        std::fs::write(sub_dir.join("recolor_part.ron"), &s).unwrap();
        match iceg::graph::load(&dir.path().join("with_subgraph.ron"), &[("tint".into(), "#00f".into())]) {
            Ok(g) => assert!(!g.nodes.is_empty()),
            Err(e) => {
                assert!(!e.diagnostics().is_empty());
                let text = e.render_with(false);
                assert!(text.contains('×'), "{text}");
            }
        }
    }
}

#[test]
fn errors_list_the_files_read_so_far() {
    let path = Path::new(ROOT).join(FIXTURES).join("errors/subgraph_invalid.ron");
    let e = iceg::graph::load(&path, &[]).err().expect("invalid");
    let names: Vec<String> = e.files().iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["subgraph_invalid.ron", "broken.ron"]);
}

#[test]
fn non_utf8_graph_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.ron");
    std::fs::write(&path, b"(nodes: { \"caf\xe9\": (kind: \"resize\") })").unwrap();
    let out = check(path.to_str().unwrap(), &[]);
    assert_eq!(out.code, 2);
    let expected = format!("graph file {} is not UTF-8 (bad byte at offset 14)", path.display());
    assert!(out.stderr.contains(&expected), "{}", out.stderr);
}

#[test]
fn output_path_that_would_overwrite_an_input_or_the_graph() {
    let g = err("overwrites_input");
    let out =
        assert_invalid(&g, &[], &format!("{g}:5:86"), "output path of `save` would overwrite what the graph reads");
    assert!(out.stderr.contains("is the input of `photo`"), "{}", out.stderr);
    assert!(out.stderr.contains(&format!("[{g}:6:86]")) && out.stderr.contains("is the graph file"), "{}", out.stderr);
}

#[test]
fn ranges_that_kinds_no_longer_repeat_come_from_the_schema() {
    // Exclusive bounds (sample_views fraction, train lr_scale) and former `check` duplicates
    // (render_views sh_degree, train iters) are reported at the value, one way for every kind.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("views")).unwrap();
    let path = dir.path().join("g.ron");
    let text = r#"(
  nodes: {
    "views": (kind: "load_views", params: (path: "views")),
    "some": (kind: "sample_views", inputs: { "views": "views.views" }, params: (fraction: 0.0)),
    "train": (kind: "train", inputs: { "views": "some.views" }, params: (lr_scale: 0, iters: 0)),
    "render": (kind: "render_views", inputs: { "splat": "train.splat", "views": "some.views" }, params: (sh_degree: 4)),
  },
)"#;
    std::fs::write(&path, text).unwrap();
    let e = iceg::graph::load(&path, &[]).err().expect("invalid");
    let mut lines: Vec<String> = e.diagnostics().iter().map(|d| d.line()).collect();
    lines.sort();
    let at = |pos: &str, msg: &str| format!("{}:{pos}: {msg}", path.display());
    assert_eq!(
        lines,
        [
            at("4:91", "param `fraction` of `some` (sample_views) is out of range: 0 must be greater than 0"),
            at("5:84", "param `lr_scale` of `train` (train) is out of range: 0 must be greater than 0"),
            at("5:94", "param `iters` of `train` (train) is out of range: 0 must be at least 1"),
            at("6:117", "param `sh_degree` of `render` (render_views) is out of range: 4 must be at most 3"),
        ]
    );
}

#[test]
fn edit_kinds_declare_their_ranges_in_the_schema() {
    // These kinds once repeated their ranges in `check`; the loader now refuses the values
    // from the schema alone (the message the loader prints after "out of range: VALUE").
    let cases: &[(&str, &str, f64, Option<&str>)] = &[
        ("view_sampler", "fraction", 0.0, Some("must be greater than 0")),
        ("view_sampler", "fraction", 1.0, None),
        ("view_sampler", "fov", 171.0, Some("must be at most 170")),
        ("view_sampler", "width", 7.0, Some("must be at least 8")),
        ("view_sampler", "elevation", -90.0, Some("must be at least -89")),
        ("finetune", "lr_scale", 0.0, Some("must be greater than 0")),
        ("finetune", "iters", 0.0, Some("must be at least 1")),
        ("finetune", "lambda", 1.5, Some("must be at most 1")),
        ("mask_matcher", "merge_overlap", 0.4, Some("must be at least 0.5")),
        ("mask_matcher", "background_bias", -1.0, Some("must be at least 0")),
        ("lift_mask", "min_coverage", 1.5, Some("must be at most 1")),
        ("exporter", "turntable_size", 15.0, Some("must be at least 16")),
        ("exporter", "sheet_rows", 0.0, Some("must be at least 1")),
        ("sam_segment", "parts", 65.0, Some("must be at most 64")),
        ("sam_segment", "box_nms_thresh", -0.1, Some("must be at least 0")),
        ("sam_segment", "hed_resolution", 31.0, Some("must be at least 32")),
        ("dino_embed", "stride", 0.0, Some("must be at least 1")),
        ("dino_embed", "resolution", 4097.0, Some("must be at most 4096")),
    ];
    for &(kind, field, x, want) in cases {
        let k = iceg_nodes::registry::find(kind).unwrap_or_else(|| panic!("{kind} is not registered"));
        let info = iceg::graph::schema::analyse(&k.params_schema());
        let (_, range) =
            info.ranges.iter().find(|(f, _)| f == field).unwrap_or_else(|| panic!("{kind}.{field} has no range"));
        assert_eq!(range.violation(x).as_deref(), want, "{kind}.{field} = {x}");
    }
}
