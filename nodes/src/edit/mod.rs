//! The edit itself: lifting parts onto Gaussians, matching scene parts to style parts,
//! recolouring views, fine-tuning, measuring and reporting.

pub mod demo_scene;
pub mod metrics;
pub mod part_render;
pub mod report;
