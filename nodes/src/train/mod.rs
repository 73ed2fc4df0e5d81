//! Image losses with gradients, the Adam optimiser, and the trainer.
