//! One file per node kind.

pub mod finetune;
pub mod hsv_recolor;
pub mod lift_mask;
pub mod load_image;
pub mod load_splat;
pub mod load_views;
pub mod mask_matcher;
pub mod merge_assignments;
pub mod orbit_views;
pub mod render_views;
pub mod resize;
pub mod sample_views;
pub mod save_image;
pub mod save_images;
pub mod save_splat;
pub mod train;
