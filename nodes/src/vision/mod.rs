//! Finding and describing parts of images: segmentation (built-in and SAM through ONNX)
//! and dense descriptors (built-in and DINO through ONNX).

pub mod dino;
pub mod onnx;
pub mod prep;
pub mod sam;
