//! Planning and running a [`crate::graph::model::FlatGraph`] against the cache.
//!
//! - [`key`]: what a cache key is made of; [`filehash`]: memoised file hashes.
//! - [`cache`]: the on-disk store (objects, entries, atomic writes, gc).
//! - [`resolve`]: key + lookup of one node; [`plan`]: the whole graph, dry.
//! - [`scheduler`]: the parallel run with early cutoff and lazy loading.

pub mod cache;
pub mod events;
pub mod filehash;
pub mod key;
pub mod lastrun;
pub mod plan;
pub mod reason;
pub mod resolve;
pub mod scheduler;
pub mod topo;

pub use cache::{Cache, LockMode};
pub use events::{ExecEvent, NodeEvent, Status, Summary, distinct_causes, error_chain};
pub use plan::{PlanItem, PlanState, plan};
pub use resolve::Force;
pub use scheduler::{RunOptions, default_jobs, execute};

#[cfg(test)]
mod tests;
