//! The anchor-distance head: decoding predictors (METHOD.md §3) and the training loss with
//! its hand-written gradient (§5), including the baselines' assignment and priors (§6).
//!
//! The network's output is `[n, k (6 + C), gh, gw]`: for predictor p of the cell in row i,
//! column j, channels `p (6 + C) + 0..6` hold `tx, ty, tw, th, td, to` and the next C the
//! class scores.

pub mod ciou;
pub mod decode;
pub mod loss;
pub mod position;

use crate::anchors::DistanceFormat;

/// Values per predictor before the class scores: 4 box terms, distance, objectness.
pub const BOX_DISTANCE_OBJECTNESS: usize = 6;

/// How ground truth is assigned to a cell's predictors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Assignment {
    /// The method: the predictor whose anchor distance is nearest in the distance format.
    AnchorDistance,
    /// The 2D-anchor baselines: the predictor whose prior box has the best IoU.
    BoxIou,
}

/// What multiplies `exp(td)` to give a predictor's distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DistancePrior {
    /// The method: the predictor's anchor distance.
    Anchor,
    /// Baseline 1: no prior, `d = exp(td)` metres.
    None,
    /// Baseline 2: the mean distance of the predictor's box cluster.
    BoxMean,
}

/// Everything the head needs to decode and to compute its loss.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadParams {
    /// Distance format of the clustering, the assignment and the loss.
    pub format: DistanceFormat,
    /// Anchor distance per predictor, metres, ascending.
    pub anchor_distances: Vec<f64>,
    /// Prior box `[w, h]` per predictor, relative to the image.
    pub prior_boxes: Vec<[f64; 2]>,
    /// Mean distance of each box cluster (for [`DistancePrior::BoxMean`]).
    pub box_mean_distances: Vec<f64>,
    /// Number of class scores (0 for a single class).
    pub classes: usize,
    /// How objects are assigned to predictors.
    pub assignment: Assignment,
    /// What a predictor's distance is relative to.
    pub distance_prior: DistancePrior,
}

impl HeadParams {
    /// k, predictors per cell.
    pub fn predictors(&self) -> usize {
        self.prior_boxes.len()
    }

    /// Channels per predictor.
    pub fn values_per_predictor(&self) -> usize {
        BOX_DISTANCE_OBJECTNESS + self.classes
    }

    /// Channels of the network output the head reads.
    pub fn output_channels(&self) -> usize {
        self.predictors() * self.values_per_predictor()
    }

    /// The distance `exp(td)` is multiplied by for predictor p.
    pub fn distance_prior(&self, p: usize) -> f64 {
        match self.distance_prior {
            DistancePrior::Anchor => self.anchor_distances[p],
            DistancePrior::None => 1.0,
            DistancePrior::BoxMean => self.box_mean_distances[p],
        }
    }

    /// Checks that the lists have k entries and positive values.
    pub fn validate(&self) -> Result<(), String> {
        let k = self.predictors();
        if k == 0 {
            return Err("the head needs at least one predictor (prior box)".into());
        }
        if self.assignment == Assignment::AnchorDistance
            || self.distance_prior == DistancePrior::Anchor
        {
            if self.anchor_distances.len() != k {
                return Err(format!(
                    "{} anchor distances for {k} prior boxes",
                    self.anchor_distances.len()
                ));
            }
            if !self
                .anchor_distances
                .iter()
                .all(|&d| d > 0.0 && d.is_finite())
            {
                return Err("anchor distances must be positive".into());
            }
        }
        if self.distance_prior == DistancePrior::BoxMean && self.box_mean_distances.len() != k {
            return Err(format!(
                "{} box mean distances for {k} prior boxes",
                self.box_mean_distances.len()
            ));
        }
        if !self
            .prior_boxes
            .iter()
            .flatten()
            .all(|&v| v > 0.0 && v <= 1.0)
        {
            return Err("prior boxes must be in (0, 1] of the image".into());
        }
        Ok(())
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
