//! Image math: colour spaces, colours as params, resampling, file I/O.

pub mod color;
pub mod hsv;
pub mod io;
pub mod procedural;
pub mod resample;
