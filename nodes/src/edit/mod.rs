//! The edit itself: lifting parts onto Gaussians, matching scene parts to style parts,
//! recolouring views, fine-tuning, measuring and reporting.
