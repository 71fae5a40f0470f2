//! `anchordist train`'s augmentation beyond docs/method.md's photometric set: camera effects,
//! mirroring and zoom.

use anchordist::data::augment::Chance;
use anchordist::data::sensor::SensorEffects;

use crate::cli::values;

/// Which augmentations the training images get, and how often.
#[derive(clap::Args)]
pub struct AugmentArgs {
    /// Turn off photometric augmentation (and every other one here).
    #[arg(long)]
    pub no_augment: bool,
    /// Camera effects drawn onto training images as augmentation (as `synth --sensor`):
    /// `all`, `none`, or a comma-separated list.
    #[arg(long, default_value = "none", value_name = "EFFECTS")]
    pub sensor_augment: SensorEffects,
    /// Share of training images that get --sensor-augment's effects.
    #[arg(long, default_value_t = 0.5, value_name = "P", value_parser = values::fraction_0_1)]
    pub sensor_augment_p: f64,
    /// Share of training images mirrored left to right, with their labels and camera (a
    /// mirror keeps every distance). Off by default: docs/method.md's augmentation is photometric.
    #[arg(long, default_value_t = 0.0, value_name = "P", value_parser = values::fraction_0_1)]
    pub flip: f64,
    /// Zoom: training images seen through a camera of up to S times (or 1/S of) their focal
    /// length on the same mount, cropped or padded to the input with the horizon kept, labels
    /// and camera to match (1: off). Only for models with canonical distances
    /// (`reference_focal`).
    #[arg(long, default_value_t = 1.0, value_name = "S", value_parser = values::zoom_factor)]
    pub zoom: f64,
    /// Share of training images that --zoom zooms.
    #[arg(long, default_value_t = 0.5, value_name = "P", value_parser = values::fraction_0_1)]
    pub zoom_p: f64,
}

impl AugmentArgs {
    /// The zoom as the loaders take it.
    pub fn zoom(&self) -> Chance {
        Chance {
            probability: self.zoom_p,
            strength: self.zoom,
        }
    }
}
