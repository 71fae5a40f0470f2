//! Subcommands of the `anchordist` binary, one file each.

pub mod adapt;
pub mod anchors;
pub mod bench;
pub mod config;
pub mod curves;
pub mod dataset;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod import;
pub mod repro;
pub mod synth;
pub mod train;

/// Writes `image` as a PNG atomically, the error naming the file.
pub fn save_png(image: &image::RgbImage, path: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    anchordist::files::write_png_atomic(path, image)
        .with_context(|| format!("writing {}", path.display()))
}
