//! `anchordist train`'s weights of the loss terms.

use anchordist::head::loss::LossWeights;

use crate::cli::values;

/// The weight of each loss term (default: [`LossWeights::default`]).
#[derive(clap::Args)]
pub struct LossWeightArgs {
    /// Weight of the CIoU box loss.
    #[arg(long, default_value_t = LossWeights::default().bbox, value_parser = values::finite_non_negative_f64)]
    pub bbox_weight: f64,
    /// Weight of the distance loss.
    #[arg(long, default_value_t = LossWeights::default().distance, value_parser = values::finite_non_negative_f64)]
    pub distance_weight: f64,
    /// Weight of the objectness loss of assigned predictors.
    #[arg(long, default_value_t = LossWeights::default().objectness, value_parser = values::finite_non_negative_f64)]
    pub objectness_weight: f64,
    /// Weight of the objectness loss of background predictors.
    #[arg(long, default_value_t = LossWeights::default().no_objectness, value_parser = values::finite_non_negative_f64)]
    pub no_objectness_weight: f64,
    /// Weight of the distance log-variances' likelihood (heads with distance_uncertainty=1).
    #[arg(long, default_value_t = LossWeights::default().uncertainty, value_parser = values::finite_non_negative_f64)]
    pub uncertainty_weight: f64,
    /// Weight of the 3D dimensions' loss (heads with box_3d=1, the 3d-proj baseline).
    #[arg(long, default_value_t = LossWeights::default().dimensions, value_parser = values::finite_non_negative_f64)]
    pub dimensions_weight: f64,
    /// Weight of the orientation's loss (heads with box_3d=1).
    #[arg(long, default_value_t = LossWeights::default().orientation, value_parser = values::finite_non_negative_f64)]
    pub orientation_weight: f64,
}

impl LossWeightArgs {
    /// The weights given, the others [`LossWeights::default`]'s.
    pub fn weights(&self) -> LossWeights {
        LossWeights {
            bbox: self.bbox_weight,
            distance: self.distance_weight,
            objectness: self.objectness_weight,
            no_objectness: self.no_objectness_weight,
            uncertainty: self.uncertainty_weight,
            dimensions: self.dimensions_weight,
            orientation: self.orientation_weight,
            ..LossWeights::default()
        }
    }
}
