//! One file per node kind.

pub mod hsv_recolor;
pub mod load_image;
pub mod load_splat;
pub mod resize;
pub mod save_image;
pub mod save_splat;
