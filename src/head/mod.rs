//! The anchor-distance head: decoding predictors (docs/method.md §3) and the training loss with
//! its hand-written gradient (§5), including the baselines' assignment and priors (§6).
//!
//! The network's output is `[n, k (6 + C) (+ k), gh, gw]`: for predictor p of the cell in
//! row i, column j, channels `p (6 + C) + 0..6` hold `tx, ty, tw, th, td, to` and the next C
//! the class scores; with [`HeadConfig::distance_uncertainty`], channel `k (6 + C) + p` holds
//! `ts`, the log-variance of the predictor's distance error ([`loss`]). The log-variances
//! come after every predictor's block so that a decoder of the layout without them reads a
//! model with them unchanged. With [`HeadConfig::box_3d`], the `5 k` channels after those
//! hold each predictor's 3D dimensions and orientation ([`projection`]), and the distance is
//! fitted from them rather than read from `td`.

pub mod ciou;
pub mod decode;
pub mod loss;
pub mod method;
pub mod position;
pub mod projection;

pub use crate::network::spec::BOX_DISTANCE_OBJECTNESS;

/// The log-variance that new distance log-variance outputs start from (their bias): a
/// relative sigma of e^-2 = 0.135, the order of a trained model's relative error.
pub const INITIAL_LOG_VARIANCE: f32 = -4.0;
pub use crate::config::model::{Assignment, Box3d, DistancePrior, HeadConfig};

/// The logistic function.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}
