//! Showing executor events: JSON lines on stdout (`--json`), progress bars
//! when stderr is a terminal, plain lines on stderr otherwise.

use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::json;

use crate::exec::{ExecEvent, NodeEvent, Status, Summary};

enum Mode {
    Json,
    Bars { multi: MultiProgress, bars: HashMap<usize, ProgressBar> },
    Plain,
}

pub struct Reporter {
    mode: Mode,
    running: HashMap<usize, Running>,
}

/// A node that started and has not finished yet.
struct Running {
    id: String,
    total: u64,
    last_progress_line: Option<Instant>,
}

/// JSON progress lines per node are at most this frequent.
const PROGRESS_INTERVAL: Duration = Duration::from_millis(250);

impl Reporter {
    pub fn new(json: bool) -> Self {
        let mode = if json {
            Mode::Json
        } else if std::io::stderr().is_terminal() {
            Mode::Bars { multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()), bars: HashMap::new() }
        } else {
            Mode::Plain
        };
        Reporter { mode, running: HashMap::new() }
    }

    pub fn is_json(&self) -> bool {
        matches!(self.mode, Mode::Json)
    }

    pub fn event(&mut self, e: &ExecEvent) {
        match e {
            ExecEvent::Started { index, id, .. } => {
                self.running.insert(*index, Running { id: id.clone(), total: 0, last_progress_line: None });
            }
            ExecEvent::Steps { index, total } => {
                if let Some(r) = self.running.get_mut(index) {
                    r.total = *total;
                }
            }
            _ => {}
        }
        match (&mut self.mode, e) {
            (Mode::Json, ExecEvent::Finished(n)) => json_line(&node_json(n)),
            (Mode::Json, ExecEvent::Log { index, message }) => {
                let node = self.running.get(index).map(|r| r.id.as_str());
                json_line(&json!({"event": "log", "node": node, "message": message}))
            }
            (Mode::Json, ExecEvent::Step { index, done, message }) => {
                if let Some(r) = self.running.get_mut(index)
                    && r.last_progress_line.is_none_or(|t| t.elapsed() >= PROGRESS_INTERVAL)
                {
                    r.last_progress_line = Some(Instant::now());
                    json_line(&json!({
                        "event": "progress",
                        "node": r.id,
                        "done": done,
                        "total": r.total,
                        "message": message,
                    }));
                }
            }
            (Mode::Json, _) => {}
            (Mode::Bars { multi, bars }, ExecEvent::Started { index, id, .. }) => {
                let bar = multi.add(ProgressBar::new_spinner());
                bar.set_style(ProgressStyle::with_template("{spinner} {prefix} {wide_msg} {elapsed}").unwrap());
                bar.set_prefix(id.clone());
                bar.enable_steady_tick(Duration::from_millis(120));
                bars.insert(*index, bar);
            }
            (Mode::Bars { bars, .. }, ExecEvent::Steps { index, total }) => {
                if let Some(bar) = bars.get(index) {
                    bar.set_length(*total);
                    let template = if *total == 0 {
                        "{spinner} {prefix} {wide_msg} {elapsed}"
                    } else {
                        "{spinner} {prefix} [{bar:30}] {pos}/{len} {wide_msg} {elapsed}"
                    };
                    bar.set_style(ProgressStyle::with_template(template).unwrap().progress_chars("=> "));
                }
            }
            (Mode::Bars { bars, .. }, ExecEvent::Step { index, done, message }) => {
                if let Some(bar) = bars.get(index) {
                    bar.set_position(*done);
                    bar.set_message(message.clone());
                }
            }
            (Mode::Bars { multi, .. }, ExecEvent::Log { message, .. }) => {
                let _ = multi.println(message);
            }
            (Mode::Bars { multi, bars }, ExecEvent::Finished(n)) => {
                if let Some(bar) = bars.remove(&n.index) {
                    bar.finish_and_clear();
                }
                let _ = multi.println(node_line(n));
            }
            (Mode::Plain, ExecEvent::Finished(n)) => eprintln!("{}", node_line(n)),
            (Mode::Plain, ExecEvent::Log { message, .. }) => eprintln!("  {message}"),
            (Mode::Plain, _) => {}
        }
        if let ExecEvent::Finished(n) = e {
            self.running.remove(&n.index);
        }
    }

    pub fn summary(&mut self, s: &Summary) {
        self.running.clear();
        if let Mode::Bars { multi, bars } = &mut self.mode {
            for (_, bar) in bars.drain() {
                bar.finish_and_clear();
            }
            let _ = multi.clear();
        }
        match self.mode {
            Mode::Json => json_line(&summary_json(s)),
            _ => eprintln!("{}", summary_line(s)),
        }
    }
}

pub fn json_line(v: &serde_json::Value) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{v}");
    let _ = out.flush();
}

fn round_ms(s: f64) -> f64 {
    (s * 1000.0).round() / 1000.0
}

pub fn node_json(n: &NodeEvent) -> serde_json::Value {
    let mut v = json!({
        "event": "node",
        "node": n.id,
        "kind": n.kind,
        "status": n.status.as_str(),
        "seconds": round_ms(n.seconds),
    });
    if let Some(e) = &n.error {
        v["error"] = json!(e);
    }
    if !n.reasons.is_empty() {
        v["reasons"] = json!(n.reasons);
    }
    v
}

pub fn summary_json(s: &Summary) -> serde_json::Value {
    json!({
        "event": "summary",
        "ran": s.ran,
        "cached": s.cached,
        "failed": s.failed,
        "skipped": s.skipped,
        "seconds": round_ms(s.seconds),
    })
}

fn node_line(n: &NodeEvent) -> String {
    let head = format!("{:<7}{} ({}) {:.2}s", n.status.as_str(), n.id, n.kind, n.seconds);
    match (n.status, &n.error) {
        (Status::Failed, Some(e)) => format!("{head}\n  error: {e}"),
        (Status::Ran, _) if !n.reasons.is_empty() => format!("{head}  [{}]", n.reasons.join("; ")),
        _ => head,
    }
}

pub fn summary_line(s: &Summary) -> String {
    let mut line = format!("{} ran, {} cached, {} failed", s.ran, s.cached, s.failed);
    if s.skipped > 0 {
        line.push_str(&format!(", {} not run", s.skipped));
    }
    line.push_str(&format!(" in {:.2}s", s.seconds));
    line
}
