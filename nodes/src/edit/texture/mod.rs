//! The texture edit's 2D half: texture sources (a texture image, or a part of a style
//! image), their expansion onto a canvas (image quilting today, a trait for others),
//! how visible the joins are, pasting canvases into the parts of each view, and which
//! entries belong to which style when several styles are chained.

pub mod backend;
pub mod cut;
pub mod paste;
pub mod quilt;
pub mod seam;
pub mod source;
pub mod styles;
