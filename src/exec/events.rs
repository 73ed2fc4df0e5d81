//! What the executor tells its caller (the CLI) while it runs.

use std::sync::mpsc::Sender;

use iceg_nodes::Progress;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Ran,
    Cached,
    Failed,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ran => "ran",
            Status::Cached => "cached",
            Status::Failed => "failed",
        }
    }
}

/// One node finished resolving: found in the cache, ran, or failed.
#[derive(Clone, Debug)]
pub struct NodeEvent {
    /// Index into `FlatGraph.nodes`.
    pub index: usize,
    pub id: String,
    pub kind: String,
    pub status: Status,
    pub seconds: f64,
    /// Failed only: the full error chain, outermost first.
    pub error: Option<String>,
    /// Ran / failed: why the node had to run.
    pub reasons: Vec<String>,
}

#[derive(Clone, Debug)]
pub enum ExecEvent {
    Started { index: usize, id: String, reasons: Vec<String> },
    Steps { index: usize, total: u64 },
    Step { index: usize, done: u64, message: String },
    Log { index: usize, message: String },
    Finished(NodeEvent),
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Summary {
    pub ran: usize,
    pub cached: usize,
    pub failed: usize,
    /// Not reached because a node failed.
    pub skipped: usize,
    pub seconds: f64,
}

/// The [`Progress`] a node gets: forwards its reports as events.
pub struct NodeProgress {
    pub index: usize,
    pub tx: Sender<ExecEvent>,
}

impl Progress for NodeProgress {
    fn set_steps(&self, total: u64) {
        let _ = self.tx.send(ExecEvent::Steps { index: self.index, total });
    }
    fn step(&self, done: u64, message: &str) {
        let _ = self.tx.send(ExecEvent::Step { index: self.index, done, message: message.to_string() });
    }
    fn log(&self, message: &str) {
        let _ = self.tx.send(ExecEvent::Log { index: self.index, message: message.to_string() });
    }
}

/// An error's message and its causes, leaving out a cause whose text its
/// parent already shows (the `image` crate's errors repeat their source in
/// their own message).
pub fn distinct_causes(e: &anyhow::Error) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut previous = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if previous.is_empty() || !previous.contains(&text) {
            out.push(text.clone());
        }
        previous = text;
    }
    out
}

/// An error and its causes on one line, `a: b: c` (see [`distinct_causes`]).
pub fn error_chain(e: &anyhow::Error) -> String {
    distinct_causes(e).join(": ")
}

#[cfg(test)]
mod error_chain_tests {
    use super::error_chain;

    #[test]
    fn repeated_causes_are_shown_once() {
        #[derive(Debug)]
        struct Inner;
        impl std::fmt::Display for Inner {
            fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("Invalid PNG signature.")
            }
        }
        impl std::error::Error for Inner {}
        #[derive(Debug)]
        struct Outer(Inner);
        impl std::fmt::Display for Outer {
            fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "Format error decoding Png: {}", self.0)
            }
        }
        impl std::error::Error for Outer {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let e = anyhow::Error::new(Outer(Inner)).context("bad.png is not a readable image");
        assert_eq!(
            error_chain(&e),
            "bad.png is not a readable image: Format error decoding Png: Invalid PNG signature."
        );
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_chain(&plain), "outer: inner");
    }
}
