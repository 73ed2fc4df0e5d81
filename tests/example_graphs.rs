//! The graphs shipped in graphs/ stay valid and runnable: each runs in a copy
//! of the repo layout, writes its outputs, and re-runs nothing the second time.

use std::path::Path;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
}

/// Small sizes for the graphs whose defaults train for minutes (the texture stage).
fn small(graph: &str) -> &'static [&'static str] {
    match graph {
        "graphs/demo_texture.ron" => &["--set", "texture_iters=150", "--set", "iters=50"],
        // The shipped mask is drawn at 128 px.
        "graphs/manual_retexture.ron" => &["--set", "texture_iters=60", "--set", "iters=30"],
        "graphs/texture_correspondence.ron" => &["--set", "width=64", "--set", "texture_iters=60", "--set", "iters=30"],
        "graphs/multi_style.ron" => &["--set", "width=64", "--set", "texture_iters=60", "--set", "iters=30"],
        _ => &[],
    }
}

fn run_json(dir: &Path, graph: &str) -> (i32, String, String) {
    run_json_with(dir, graph, &[])
}

fn run_json_with(dir: &Path, graph: &str, extra: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_iceg"))
        .current_dir(dir)
        .args(["run", graph, "--json"])
        .args(small(graph))
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.code().unwrap(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn shipped_graphs_run_and_rerun_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&Path::new(ROOT).join("graphs"), &tmp.path().join("graphs"));
    copy_dir(&Path::new(ROOT).join("examples/data"), &tmp.path().join("examples/data"));
    let mut ran_graphs = 0;
    for entry in std::fs::read_dir(tmp.path().join("graphs")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        if path.extension().is_none_or(|e| e != "ron") || text.contains("\n  inputs:") {
            continue; // subgraphs run only inside other graphs
        }
        let graph = format!("graphs/{}", path.file_name().unwrap().to_str().unwrap());
        let (code, stdout, stderr) = run_json(tmp.path(), &graph);
        assert_eq!(code, 0, "{graph}: {stderr}");
        assert!(stdout.contains("\"failed\":0"), "{graph}: {stdout}");
        let (code, stdout, _) = run_json(tmp.path(), &graph);
        assert_eq!(code, 0);
        assert!(stdout.lines().last().unwrap().contains("\"ran\":0"), "{graph} second run: {stdout}");
        ran_graphs += 1;
    }
    assert!(ran_graphs >= 3, "expected demo.ron, manual_recolor.ron and render_splat.ron, ran {ran_graphs}");
    for f in [
        "out/demo/edited.ply",
        "out/demo/report/contact_sheet.png",
        "out/demo/report/report.html",
        "out/manual_recolor/edited.ply",
        "out/render_splat/orbit_000.png",
    ] {
        assert!(tmp.path().join(f).is_file(), "{f} missing");
    }
    // The edit graphs' metrics meet floors (the demo's are the acceptance numbers).
    let metrics =
        |f: &str| -> serde_json::Value { serde_json::from_slice(&std::fs::read(tmp.path().join(f)).unwrap()).unwrap() };
    let demo = metrics("out/demo/report/metrics.json");
    assert!(demo["containment_psnr_db"].as_f64().unwrap() >= 35.0, "{demo}");
    assert!(demo["region_iou"].as_f64().unwrap() >= 0.9, "{demo}");
    assert!(demo["hue_error_deg"].as_f64().unwrap() <= 5.0, "{demo}");
    assert_eq!(demo["matched_correctly"], demo["parts"], "{demo}");
    assert!(demo["seconds"]["finetune"].as_f64().unwrap() > 0.0, "per-node seconds: {demo}");
    for f in ["out/manual_recolor/edited/metrics.json", "out/correspondence/edited/metrics.json"] {
        let m = metrics(f);
        assert!(m["containment_psnr_db"].as_f64().unwrap() >= 35.0, "{f}: {m}");
        assert!(m["hue_error_deg"].as_f64().unwrap() <= 10.0, "{f}: {m}");
    }
    // A report file the exporter derived from `out` (not a param) is tracked: deleting it
    // re-runs the exporter alone.
    std::fs::remove_file(tmp.path().join("out/manual_recolor/edited/report.html")).unwrap();
    let (code, stdout, _) = run_json(tmp.path(), "graphs/manual_recolor.ron");
    assert_eq!(code, 0);
    let ran: Vec<&str> = stdout.lines().filter(|l| l.contains("\"status\":\"ran\"")).collect();
    assert!(ran.len() == 1 && ran[0].contains("\"node\":\"export\""), "{stdout}");
    assert!(tmp.path().join("out/manual_recolor/edited/report.html").is_file());
    // The manual recolour by feature matching (the paper's mode) reuses the sampled, segmented
    // and embedded views. Its floor is looser: with built-in descriptors the other round blob
    // of blobs.splat is taken for the masked one in some views (docs/benchmarks.md).
    let dino = ["--set", "strategy=dino", "--set", "out=out/manual_recolor_dino/edited.ply"];
    let (code, stdout, stderr) = run_json_with(tmp.path(), "graphs/manual_recolor.ron", &dino);
    assert_eq!(code, 0, "dino: {stderr}");
    for node in ["\"sample\"", "\"seg\"", "\"emb\""] {
        let line = stdout.lines().find(|l| l.contains(&format!("\"node\":{node}"))).unwrap();
        assert!(line.contains("\"cached\""), "dino run: {line}");
    }
    let m = metrics("out/manual_recolor_dino/edited/metrics.json");
    assert!(m["containment_psnr_db"].as_f64().unwrap() >= 35.0, "dino: {m}");
    assert!(m["hue_error_deg"].as_f64().unwrap() <= 25.0, "dino: {m}");
    // Texture edits: the textured part's held-out renders move toward the texture, the rest stays.
    for f in [
        "out/demo_texture/report/metrics.json",
        "out/manual_retexture/edited/metrics.json",
        "out/texture_correspondence/edited/metrics.json",
        "out/multi_style/edited/metrics.json",
    ] {
        let m = metrics(f);
        assert!(m["containment_psnr_db"].as_f64().unwrap() >= 35.0, "{f}: {m}");
        let (before, after) = (m["texture_nnfm_before"].as_f64().unwrap(), m["texture_nnfm_after"].as_f64().unwrap());
        assert!(after < before, "{f}: NNFM {before} -> {after}");
        assert!(m["texture_gram_after"].as_f64().is_some() && m["texture_views"].as_u64().unwrap() > 0, "{f}: {m}");
    }
    // multi_style.ron's second style (texture.png) lends its texture, the first (photo.png) colours.
    let a = metrics("out/multi_style/assignment.json");
    let entries = a["entries"].as_array().unwrap();
    let textured = |e: &&serde_json::Value| e["texture"].as_str().is_some();
    assert!(
        entries
            .iter()
            .filter(textured)
            .all(|e| e["source"] == "style_b" && e["texture"].as_str().unwrap().starts_with("style_b_part_")),
        "{a}"
    );
    assert!(entries.iter().any(|e| textured(&e)) && entries.iter().any(|e| !textured(&e)), "{a}");
}

#[test]
fn changing_the_colour_reruns_only_what_depends_on_it() {
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&Path::new(ROOT).join("graphs"), &tmp.path().join("graphs"));
    copy_dir(&Path::new(ROOT).join("examples/data"), &tmp.path().join("examples/data"));
    let run = |extra: &[&str]| -> String {
        let out = Command::new(env!("CARGO_BIN_EXE_iceg"))
            .current_dir(tmp.path())
            .args(["run", "graphs/manual_recolor.ron", "--json", "--set", "iters=200"])
            .args(extra)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    run(&[]);
    let second = run(&["--set", "color=#00ff00"]);
    let status = |node: &str| -> String {
        let line = second
            .lines()
            .find(|l| l.contains("\"event\":\"node\"") && l.contains(&format!("\"node\":\"{node}\"")))
            .unwrap_or_else(|| panic!("no event for {node}: {second}"));
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        v["status"].as_str().unwrap().to_string()
    };
    for node in ["scene", "sample", "seg", "emb", "mask", "lift"] {
        assert_eq!(status(node), "cached", "{node} should not depend on the colour");
    }
    for node in ["recolor", "finetune", "metrics", "export"] {
        assert_eq!(status(node), "ran", "{node} depends on the colour");
    }
}
