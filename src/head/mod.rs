//! The anchor-distance head: decoding predictors (METHOD.md §3) and the training loss with
//! its hand-written gradient (§5), including the baselines' assignment and priors (§6).
//!
//! The network's output is `[n, k (6 + C), gh, gw]`: for predictor p of the cell in row i,
//! column j, channels `p (6 + C) + 0..6` hold `tx, ty, tw, th, td, to` and the next C the
//! class scores.

pub mod ciou;
pub mod decode;
pub mod loss;
pub mod method;
pub mod position;

/// Values per predictor before the class scores: 4 box terms, distance, objectness.
pub const BOX_DISTANCE_OBJECTNESS: usize = 6;

pub use crate::config::model::{Assignment, DistancePrior, HeadConfig};

impl HeadConfig {
    /// Channels per predictor: box, distance, objectness, then the class scores.
    pub fn values_per_predictor(&self) -> usize {
        BOX_DISTANCE_OBJECTNESS + self.score_channels()
    }

    /// The distance `exp(td)` is multiplied by for predictor p.
    pub fn distance_prior_of(&self, p: usize) -> f64 {
        match &self.distance_prior {
            DistancePrior::Anchor => self.anchor_distances[p],
            DistancePrior::NoPrior => 1.0,
            DistancePrior::BoxMean(means) => means[p],
        }
    }
}

/// The logistic function.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}
