//! The edit itself: lifting parts onto Gaussians, matching scene parts to style parts,
//! recolouring views, fine-tuning, measuring and reporting.

pub mod finetune;
pub mod finetune_cache;
pub mod lift;
pub mod matching;
#[cfg(test)]
pub mod parts_scene;
pub mod recolor;
pub mod scene_parts;
