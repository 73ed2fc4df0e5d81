//! The edit itself: lifting parts onto Gaussians, matching scene parts to style parts,
//! recolouring views, fine-tuning, measuring and reporting.

pub mod demo_scene;
pub mod finetune;
pub mod finetune_cache;
pub mod hs_correct;
pub mod lift;
pub mod mask_parts;
pub mod matching;
pub mod metrics;
pub mod part_render;
#[cfg(test)]
pub mod parts_scene;
pub mod recolor;
pub mod report;
pub mod scene_parts;
pub mod texture;
pub mod texture_finetune;
pub mod texture_metrics;
pub mod view_inputs;
