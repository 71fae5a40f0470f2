//! anchordist: a pure-Rust CNN engine for monocular multi-object distance estimation.
//!
//! A YOLOv2-style single-shot detector on a darknet19 backbone in which each grid cell has k
//! predictors, each specialised to a distance range by an *anchor distance*. See
//! `../shared/docs/METHOD.md` for the method and `README.md` for the commands.
#![warn(missing_docs)]

pub mod anchors;
pub mod config;
pub mod data;
pub mod detector;
pub mod draw;
pub mod eval;
pub mod files;
pub mod head;
pub mod layers;
pub mod model;
pub mod network;
pub mod paths;
pub mod plot;
pub mod rng;
pub mod tensor;
pub mod threads;
pub mod train;
pub mod visualize;
pub mod weights;

pub use threads::Threads;
