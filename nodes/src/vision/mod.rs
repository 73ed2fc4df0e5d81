//! Finding and describing parts of images: segmentation (built-in and SAM through ONNX)
//! and dense descriptors (built-in and DINO through ONNX).

pub mod dino;
pub mod embed;
pub mod embed_eval;
pub mod hed;
pub mod lab;
pub mod onnx;
pub mod prep;
pub mod sam;
pub mod segment;
pub mod segment_eval;
pub mod segment_graph;
pub mod segment_merge;
pub mod segment_smooth;
pub mod vgg;
