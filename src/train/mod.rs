//! Training: the optimiser, and (with the detector) the training loop.

pub mod adapt;
pub mod curves;
pub mod debug;
pub mod optim;
pub mod setup;
pub mod step;
pub mod trainer;
