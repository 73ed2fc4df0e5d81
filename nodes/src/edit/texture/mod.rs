//! The texture edit's 2D half: texture sources (a texture image, or a part of a style
//! image), their expansion onto a canvas (image quilting today, a trait for others),
//! how visible the joins are, where a canvas lands on each view's part (its box corner, or
//! the part's surface in 3D so every view agrees), pasting canvases into the parts, and
//! which entries belong to which style when several styles are chained.

pub mod backend;
pub mod cut;
pub mod paste;
pub mod quilt;
pub mod seam;
pub mod source;
pub mod styles;
pub mod surface;
