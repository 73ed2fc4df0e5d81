//! The one onnxruntime environment of the process, loaded from a library the user points to.
// Filled in by the ONNX backend work.
