//! One file per node kind.

pub mod demo_scene;
pub mod dino_embed;
pub mod exporter;
pub mod finetune;
pub mod hsv_recolor;
pub mod lift_mask;
pub mod load_image;
pub mod load_splat;
pub mod load_views;
pub mod mask_matcher;
pub mod merge_assignments;
pub mod metrics;
pub mod orbit_views;
pub mod render_views;
pub mod resize;
pub mod sam_segment;
pub mod sample_views;
pub mod save_image;
pub mod save_images;
pub mod save_json;
pub mod save_splat;
pub mod show_features;
pub mod show_parts;
pub mod texture_reformer;
pub mod train;
pub mod view_sampler;
