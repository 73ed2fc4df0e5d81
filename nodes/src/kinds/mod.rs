//! One file per node kind.

pub mod hsv_recolor;
pub mod load_image;
pub mod resize;
pub mod save_image;
pub mod train;
