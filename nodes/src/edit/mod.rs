//! The edit itself: lifting parts onto Gaussians, matching scene parts to style parts,
//! recolouring views, fine-tuning, measuring and reporting.

pub mod lift;
#[cfg(test)]
pub mod parts_scene;
pub mod matching;
pub mod scene_parts;
pub mod recolor;
pub mod finetune_cache;
pub mod finetune;
