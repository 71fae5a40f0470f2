//! Subcommands of the `anchordist` binary, one file each.

pub mod bench;
pub mod synth;
