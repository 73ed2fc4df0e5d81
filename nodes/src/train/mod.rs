//! Image losses with gradients, the Adam optimiser, and the trainer.

pub mod adam;
pub mod densify;
pub mod device;
pub mod init;
pub mod loss;
pub mod session;
pub mod ssim;
pub mod trainer;
