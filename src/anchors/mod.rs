//! Anchor distances and prior boxes (METHOD.md §4), and YOLOv2's box anchors for the
//! baselines.

pub mod format;

pub use format::DistanceFormat;
