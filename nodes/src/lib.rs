//! iceg's vocabulary: artifact types, the node API, every node kind, and the
//! splat / vision math beneath them. Nothing here schedules or caches; the
//! engine (`iceg` crate) does that through [`node::NodeKind`].

pub mod artifact;
pub mod atomic_file;
pub mod node;
pub mod params;
pub mod value;
pub mod registry;
pub mod kinds;

pub mod imaging;
pub mod splat;
pub mod camera;
pub mod raster;
pub mod train;

pub use artifact::{Artifact, ArtifactType};
pub use node::{Inputs, Node, NodeKind, Outputs, Port, Progress, RunContext};
