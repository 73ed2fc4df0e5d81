//! iceg's vocabulary: artifact types, the node API, every node kind, and the
//! splat / vision math beneath them. Nothing here schedules or caches; the
//! engine (`iceg` crate) does that through [`node::NodeKind`].

pub mod artifact;
pub mod atomic_file;
pub mod kinds;
pub mod node;
pub mod params;
pub mod registry;
pub mod value;

pub mod camera;
pub mod edit;
pub mod imaging;
pub mod raster;
pub mod splat;
pub mod train;
pub mod vision;

pub use artifact::{Artifact, ArtifactType};
pub use node::{Inputs, Node, NodeKind, Outputs, Port, Progress, RunContext};
