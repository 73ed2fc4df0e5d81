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
    Started {
        index: usize,
        id: String,
        reasons: Vec<String>,
    },
    Steps {
        index: usize,
        total: u64,
    },
    Step {
        index: usize,
        done: u64,
        message: String,
    },
    Log {
        index: usize,
        message: String,
    },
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
        let _ = self.tx.send(ExecEvent::Steps {
            index: self.index,
            total,
        });
    }
    fn step(&self, done: u64, message: &str) {
        let _ = self.tx.send(ExecEvent::Step {
            index: self.index,
            done,
            message: message.to_string(),
        });
    }
    fn log(&self, message: &str) {
        let _ = self.tx.send(ExecEvent::Log {
            index: self.index,
            message: message.to_string(),
        });
    }
}
