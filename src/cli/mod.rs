//! Subcommands of the `anchordist` binary, one file each.

pub mod anchors;
pub mod bench;
pub mod config;
pub mod curves;
pub mod dataset;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod import;
pub mod synth;
pub mod train;
