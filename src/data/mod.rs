//! Datasets in KITTI layout: reading, writing, synthesis, augmentation and batching.

pub mod geometry;
pub mod kitti;
pub mod synth;
