//! Executor and cache behaviour on graphs built in code (no graph files).

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use iceg_nodes::artifact::ArtifactType;
use iceg_nodes::node::Kind;
use iceg_nodes::value::{Span, Value, ValueKind};
use iceg_nodes::{Inputs, Node, Outputs, Port, RunContext, registry};

use super::*;
use crate::graph::model::{FlatGraph, InputLink, NodeInstance};

fn v(kind: ValueKind) -> Value {
    Value { kind, span: Span::default() }
}
fn s(x: &str) -> Value {
    v(ValueKind::Str(x.to_string()))
}
fn map(fields: &[(&str, Value)]) -> Value {
    v(ValueKind::Map(fields.iter().map(|(k, x)| (s(k), x.clone())).collect()))
}

fn node(
    id: &str,
    kind: std::sync::Arc<dyn iceg_nodes::NodeKind>,
    params: Value,
    inputs: &[(&str, usize)],
) -> NodeInstance {
    let params = kind.parse_params(&params).unwrap_or_else(|e| panic!("{id}: {e}"));
    NodeInstance {
        id: id.to_string(),
        kind,
        params,
        inputs: inputs
            .iter()
            .map(|(port, from)| InputLink { port: port.to_string(), from: *from, from_port: "image".to_string() })
            .collect(),
        input_files: vec![],
        output_files: vec![],
    }
}

fn kind(name: &str) -> std::sync::Arc<dyn iceg_nodes::NodeKind> {
    registry::find(name).unwrap()
}

fn load(id: &str, path: &Path) -> NodeInstance {
    let mut n = node(id, kind("load_image"), map(&[("path", s(path.to_str().unwrap()))]), &[]);
    n.input_files = vec![path.to_path_buf()];
    n
}
fn save(id: &str, path: &Path, from: usize) -> NodeInstance {
    let mut n = node(id, kind("save_image"), map(&[("path", s(path.to_str().unwrap()))]), &[("image", from)]);
    n.output_files = vec![path.to_path_buf()];
    n
}

fn write_png(path: &Path, seed: u8) {
    let img = image::RgbImage::from_fn(8, 8, |x, y| image::Rgb([x as u8 * 30, y as u8 * 30, seed]));
    img.save(path).unwrap();
}

/// load -> resize(resize_params) -> hsv_recolor -> save
fn chain(dir: &Path, resize_params: Value) -> FlatGraph {
    let nodes = vec![
        load("photo", &dir.join("in.png")),
        node("small", kind("resize"), resize_params, &[("image", 0)]),
        node("tinted", kind("hsv_recolor"), map(&[("color", s("#3060ff"))]), &[("image", 1)]),
        save("out", &dir.join("out/result.png"), 2),
    ];
    FlatGraph { root: dir.join("g.ron"), files: vec![], nodes }
}

struct Run {
    summary: Summary,
    events: Vec<NodeEvent>,
    logs: Vec<String>,
}

impl Run {
    fn with(&self, status: Status) -> Vec<String> {
        let mut ids: Vec<String> = self.events.iter().filter(|e| e.status == status).map(|e| e.id.clone()).collect();
        ids.sort();
        ids
    }
}

fn run(graph: &FlatGraph, cache_dir: &Path, opts: RunOptions) -> Run {
    let cache = Cache::open(cache_dir, LockMode::Shared).unwrap();
    let (tx, rx) = mpsc::channel();
    let summary = execute(graph, &cache, &opts, &tx).unwrap();
    drop(tx);
    let mut events = Vec::new();
    let mut logs = Vec::new();
    for e in rx {
        match e {
            ExecEvent::Finished(n) => events.push(n),
            ExecEvent::Log { message, .. } => logs.push(message),
            _ => {}
        }
    }
    Run { summary, events, logs }
}

fn setup() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("in.png"), 10);
    let cache = dir.path().join(".iceg");
    (dir, cache)
}

fn width(w: i64) -> Value {
    map(&[("width", v(ValueKind::Int(w)))])
}

#[test]
fn second_run_is_all_cached_and_writes_nothing_new() {
    let (dir, cache) = setup();
    let g = chain(dir.path(), width(4));
    let first = run(&g, &cache, RunOptions::default());
    assert_eq!(first.with(Status::Ran), ["out", "photo", "small", "tinted"]);
    let out = std::fs::read(dir.path().join("out/result.png")).unwrap();
    assert_eq!(image::load_from_memory(&out).unwrap().width(), 4);
    let second = run(&g, &cache, RunOptions::default());
    assert_eq!(second.summary.ran, 0);
    assert_eq!(second.summary.cached, 4);
    assert_eq!(std::fs::read(dir.path().join("out/result.png")).unwrap(), out);
}

#[test]
fn changed_param_reruns_downstream_only_and_early_cutoff_stops_identical_output() {
    let (dir, cache) = setup();
    run(&chain(dir.path(), width(4)), &cache, RunOptions::default());
    // 8x8 input: width 4 alone gives height 4, so the output bytes are equal.
    let same = map(&[("width", v(ValueKind::Int(4))), ("height", v(ValueKind::Int(4)))]);
    let r = run(&chain(dir.path(), same), &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["small"]);
    assert_eq!(r.with(Status::Cached), ["out", "photo", "tinted"]);
    let r = run(&chain(dir.path(), width(2)), &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["out", "small", "tinted"]);
}

#[test]
fn changed_input_file_and_deleted_output_are_noticed() {
    let (dir, cache) = setup();
    let g = chain(dir.path(), width(4));
    run(&g, &cache, RunOptions::default());
    std::fs::remove_file(dir.path().join("out/result.png")).unwrap();
    let r = run(&g, &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["out"]);
    assert!(r.events.iter().find(|e| e.id == "out").unwrap().reasons[0].contains("missing"));
    assert!(dir.path().join("out/result.png").exists());
    write_png(&dir.path().join("in.png"), 200);
    let r = run(&g, &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["out", "photo", "small", "tinted"]);
}

#[test]
fn plan_explains_why() {
    let (dir, cache_dir) = setup();
    run(&chain(dir.path(), width(4)), &cache_dir, RunOptions::default());
    let cache = Cache::open(&cache_dir, LockMode::Shared).unwrap();
    let g = chain(dir.path(), width(2));
    let items = plan(&g, &cache, Force::None).unwrap();
    let by_id = |id: &str| items.iter().find(|it| g.nodes[it.index].id == id).unwrap();
    assert_eq!(by_id("photo").state, PlanState::Cached);
    assert_eq!(by_id("small").reasons[0].to_string(), "param width: 4 -> 2");
    assert_eq!(by_id("tinted").reasons[0].to_string(), "upstream will run: small");
    let forced = plan(&chain(dir.path(), width(4)), &cache, Force::Nodes(["tinted".to_string()].into())).unwrap();
    let states: Vec<&str> = forced.iter().map(|it| it.state.as_str()).collect();
    assert_eq!(states, ["cached", "cached", "will_run", "will_run"]);
}

#[test]
fn corrupt_cached_object_is_recomputed_when_needed() {
    let (dir, cache_dir) = setup();
    run(&chain(dir.path(), width(4)), &cache_dir, RunOptions::default());
    let clean = std::fs::read(dir.path().join("out/result.png")).unwrap();
    corrupt_all_objects(&cache_dir);
    std::fs::remove_file(dir.path().join("out/result.png")).unwrap();
    let r = run(&chain(dir.path(), width(4)), &cache_dir, RunOptions::default());
    assert_eq!(r.summary.failed, 0, "{:?}", r.events);
    assert_eq!(r.with(Status::Ran), ["out"]);
    assert_eq!(std::fs::read(dir.path().join("out/result.png")).unwrap(), clean);
    assert_eq!(r.logs.len(), 3, "each corrupt object on the way is reported: {:?}", r.logs);
    assert!(r.logs[0].contains("corrupt"), "{:?}", r.logs);
}

/// Flip a byte of every object (sizes unchanged, so hits still look valid).
fn corrupt_all_objects(cache_dir: &Path) {
    for fan in std::fs::read_dir(cache_dir.join("objects")).unwrap() {
        for f in std::fs::read_dir(fan.unwrap().path()).unwrap() {
            let p = f.unwrap().path();
            let mut b = std::fs::read(&p).unwrap();
            *b.last_mut().unwrap() ^= 0xff;
            std::fs::write(&p, b).unwrap();
        }
    }
}

#[test]
fn a_full_hit_loads_no_artifact() {
    let (dir, cache_dir) = setup();
    let g = chain(dir.path(), width(4));
    run(&g, &cache_dir, RunOptions::default());
    // Had any object been read, its corruption would be reported and its node re-run.
    corrupt_all_objects(&cache_dir);
    let r = run(&g, &cache_dir, RunOptions::default());
    assert_eq!((r.summary.cached, r.summary.ran), (4, 0));
    assert!(r.logs.is_empty(), "{:?}", r.logs);
}

/// A kind that panics, to check a panic is a node failure.
struct Panics;
#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
struct NoParams {}
impl Node for Panics {
    type Params = NoParams;
    const NAME: &'static str = "test_panics";
    const VERSION: u32 = 1;
    const DOC: &'static str = "panics";
    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("image", ArtifactType::Image, "never")]
    }
    fn run(_: &NoParams, _: &Inputs, _: &RunContext) -> anyhow::Result<Outputs> {
        panic!("boom in test kind")
    }
}

#[test]
fn failures_and_panics_are_reported_and_keep_going_finishes_independent_branches() {
    let (dir, cache) = setup();
    let mut g = chain(dir.path(), width(4));
    g.nodes.push(load("missing", &dir.path().join("nope.png")));
    g.nodes.push(node("bad", Kind::<Panics>::shared(), map(&[]), &[]));
    g.nodes.push(node("after_bad", kind("resize"), width(2), &[("image", 5)]));
    let opts = RunOptions { keep_going: true, ..RunOptions::default() };
    let r = run(&g, &cache, opts.clone());
    assert_eq!(r.with(Status::Failed), ["bad", "missing"]);
    assert_eq!(r.with(Status::Ran), ["out", "photo", "small", "tinted"]);
    assert_eq!((r.summary.failed, r.summary.skipped), (2, 1));
    let err = |id: &str| r.events.iter().find(|e| e.id == id).unwrap().error.clone().unwrap();
    assert!(err("bad").contains("panicked: boom in test kind"), "{}", err("bad"));
    assert!(err("missing").contains("nope.png"), "{}", err("missing"));
    // What succeeded stays cached.
    let again = run(&g, &cache, opts);
    assert_eq!(again.with(Status::Cached), ["out", "photo", "small", "tinted"]);
}

#[test]
fn without_keep_going_nothing_new_starts_after_a_failure() {
    let (dir, cache) = setup();
    let mut g = chain(dir.path(), width(4));
    // The failing node is first in dependency order and jobs = 1, so it fails before anything else starts.
    g.nodes.insert(0, node("bad", Kind::<Panics>::shared(), map(&[]), &[]));
    for n in &mut g.nodes[1..] {
        for l in &mut n.inputs {
            l.from += 1;
        }
    }
    let r = run(&g, &cache, RunOptions { jobs: 1, ..RunOptions::default() });
    assert_eq!(r.with(Status::Failed), ["bad"]);
    assert!(r.summary.ran <= 1, "{:?}", r.summary);
    assert_eq!(r.summary.skipped, 5 - 1 - r.summary.ran);
}

/// A kind that reports progress, to check its reports reach the event channel.
struct Counts;
impl Node for Counts {
    type Params = NoParams;
    const NAME: &'static str = "test_counts";
    const VERSION: u32 = 1;
    const DOC: &'static str = "counts to 3";
    fn inputs() -> Vec<Port> {
        vec![]
    }
    fn outputs() -> Vec<Port> {
        vec![Port::output("report", ArtifactType::Json, "done")]
    }
    fn run(_: &NoParams, _: &Inputs, ctx: &RunContext) -> anyhow::Result<Outputs> {
        assert!(ctx.scratch.is_dir() && std::fs::read_dir(ctx.scratch)?.next().is_none(), "empty scratch folder");
        std::fs::write(ctx.scratch.join("junk"), b"x")?;
        ctx.progress.set_steps(3);
        for i in 1..=3 {
            ctx.progress.step(i, &format!("step {i}"));
        }
        ctx.progress.log("counted");
        Ok(Outputs::new().with("report", serde_json::json!({"n": 3})))
    }
}

#[test]
fn progress_reaches_the_event_channel_and_scratch_is_removed() {
    let (dir, cache_dir) = setup();
    let g = FlatGraph {
        root: dir.path().join("g.ron"),
        files: vec![],
        nodes: vec![node("count", Kind::<Counts>::shared(), map(&[]), &[])],
    };
    let cache = Cache::open(&cache_dir, LockMode::Shared).unwrap();
    let (tx, rx) = mpsc::channel();
    let summary = execute(&g, &cache, &RunOptions::default(), &tx).unwrap();
    drop(tx);
    assert_eq!(summary.ran, 1);
    let events: Vec<ExecEvent> = rx.into_iter().collect();
    assert!(matches!(&events[0], ExecEvent::Started { index: 0, id, .. } if id == "count"));
    assert!(matches!(events[1], ExecEvent::Steps { index: 0, total: 3 }));
    let steps: Vec<u64> =
        events.iter().filter_map(|e| if let ExecEvent::Step { done, .. } = e { Some(*done) } else { None }).collect();
    assert_eq!(steps, [1, 2, 3]);
    assert!(events.iter().any(|e| matches!(e, ExecEvent::Log { message, .. } if message == "counted")));
    assert!(matches!(events.last().unwrap(), ExecEvent::Finished(n) if n.status == Status::Ran));
    assert_eq!(std::fs::read_dir(cache.tmp_dir()).unwrap().count(), 0, "scratch folder removed");
}

/// A kind that writes a file at a path it derives (not an output-path param) and reports it.
struct WritesBeside;
#[derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
struct BesideParams {
    dir: String,
}
impl Node for WritesBeside {
    type Params = BesideParams;
    const NAME: &'static str = "test_writes_beside";
    const VERSION: u32 = 1;
    const DOC: &'static str = "writes DIR/derived.txt";
    fn inputs() -> Vec<Port> {
        vec![Port::required("image", ArtifactType::Image, "anything")]
    }
    fn outputs() -> Vec<Port> {
        vec![]
    }
    fn run(p: &BesideParams, _: &Inputs, _: &RunContext) -> anyhow::Result<Outputs> {
        let path = Path::new(&p.dir).join("derived.txt");
        std::fs::create_dir_all(&p.dir)?;
        std::fs::write(&path, b"derived")?;
        Ok(Outputs::new().wrote(path))
    }
}

#[test]
fn a_file_the_node_reports_writing_is_tracked_like_an_output_path() {
    let (dir, cache) = setup();
    let mut g = chain(dir.path(), width(4));
    let derived_dir = dir.path().join("report");
    g.nodes.push(node(
        "writer",
        Kind::<WritesBeside>::shared(),
        map(&[("dir", s(derived_dir.to_str().unwrap()))]),
        &[("image", 2)],
    ));
    let derived = derived_dir.join("derived.txt");
    assert_eq!(run(&g, &cache, RunOptions::default()).summary.ran, 5);
    assert_eq!(run(&g, &cache, RunOptions::default()).summary.ran, 0);
    // Deleted: only the writer runs again, and says why.
    std::fs::remove_file(&derived).unwrap();
    let r = run(&g, &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["writer"]);
    let why = &r.events.iter().find(|e| e.id == "writer").unwrap().reasons;
    assert!(why.iter().any(|w| w.to_string().contains("derived.txt is missing")), "{why:?}");
    assert_eq!(std::fs::read(&derived).unwrap(), b"derived");
    // Edited by hand: the same.
    std::fs::write(&derived, b"changed").unwrap();
    let r = run(&g, &cache, RunOptions::default());
    assert_eq!(r.with(Status::Ran), ["writer"]);
    assert_eq!(std::fs::read(&derived).unwrap(), b"derived");
    assert_eq!(run(&g, &cache, RunOptions::default()).summary.ran, 0);
}
