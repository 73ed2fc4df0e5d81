//! Finding and describing parts of images: segmentation (built-in and SAM through ONNX)
//! and dense descriptors (built-in and DINO through ONNX); texture features and losses
//! (VGG16 / random conv bank, NNFM, Gram) for texture edits.

pub mod conv;
pub mod dino;
pub mod embed;
pub mod embed_eval;
pub mod gram;
pub mod hed;
pub mod lab;
pub mod matmul;
pub mod nn_search;
pub mod nnfm;
pub mod onnx;
pub mod prep;
pub mod random_bank;
pub mod sam;
pub mod segment;
pub mod segment_eval;
pub mod segment_graph;
pub mod segment_merge;
pub mod segment_smooth;
pub mod texture_net;
pub mod vgg;
