//! Datasets in KITTI layout: reading, writing, synthesis, augmentation and batching.

pub mod augment;
pub mod check;
pub mod dataset;
pub mod kitti;
pub mod loader;
pub mod resize;
pub mod sensor;
pub mod stats;
pub mod synth;
pub mod zoom;
