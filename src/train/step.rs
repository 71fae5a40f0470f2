//! One optimisation step: training forward, head loss, backward by hand, Adam.

use super::optim::Adam;
use crate::boxes::ObjectClass;
use crate::camera::Intrinsics;
use crate::data::loader::{Batch, Target};
use crate::head::ciou::CentreBox;
use crate::head::loss::{loss, GroundTruth, ImageTruth, LossTerms, LossWeights};
use crate::head::projection::{observation_angle, Box3dValues};
use crate::head::HeadConfig;
use crate::layers::Mode;
use crate::network::Network;
use crate::tensor::{ShapeError, Tensor};
use crate::Threads;
use std::time::Instant;

/// Why a step did not update the network.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StepError {
    /// Shapes disagree between the batch, the network and the head.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The forward pass failed: the batch does not fit, or its buffers cannot be had.
    #[error(transparent)]
    Forward(#[from] crate::network::ForwardError),
    /// The loss is NaN or infinite; the parameters were left as they were.
    #[error("the loss is not finite ({terms:?}); the parameters were not updated")]
    NonFinite {
        /// The terms as computed.
        terms: LossTerms,
    },
}

/// The head's ground truth for a batch's targets; `classes` gives each class its index (a
/// target of another class is left out). Distances are those the head learns: metric, times
/// the head's [`HeadConfig::distance_scale`] for each image's camera. A head with 3D boxes
/// also gets each object's dimensions and observation angle.
pub fn ground_truth(batch: &Batch, classes: &[ObjectClass], head: &HeadConfig) -> Vec<ImageTruth> {
    let input_height = batch.size.height() as f64;
    batch
        .targets
        .iter()
        .map(|t| ImageTruth {
            objects: t
                .objects
                .iter()
                .filter_map(|o| {
                    let class = classes.iter().position(|&c| c == o.class)?;
                    let scale = head.distance_scale(t.intrinsics.fy / input_height);
                    (o.distance > 0.0).then(|| GroundTruth {
                        bbox: CentreBox::from_edges(&o.bbox_normalised),
                        distance: o.distance as f64 * scale,
                        class,
                        box_3d: head.box_3d.as_ref().map(|_| box_3d_of(o, &t.intrinsics)),
                    })
                })
                .collect(),
            ignore: t
                .ignore_normalised
                .iter()
                .map(|r| CentreBox::from_edges(&r.bbox))
                .collect(),
        })
        .collect()
}

/// A target's 3D dimensions and observation angle along the ray through its 2D box's centre
/// ([`crate::head::projection`]), `camera` being the input's.
fn box_3d_of(o: &Target, camera: &Intrinsics) -> Box3dValues {
    let d = &o.dimensions;
    let u = (o.bbox.left + o.bbox.right) as f64 / 2.0;
    Box3dValues {
        dimensions: [d.height, d.width, d.length].map(f64::from),
        alpha: observation_angle(o.rotation_y as f64, u, camera),
    }
}

/// Seconds that the parts of one training step took.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepTimes {
    /// Each layer's forward, in order.
    pub forward: Vec<f64>,
    /// The loss and its gradient.
    pub loss: f64,
    /// Each layer's backward, by layer index (they run in reverse), with the zeroing of the
    /// gradients before it counted in the last layer's.
    pub backward: Vec<f64>,
    /// Adam's update.
    pub update: f64,
}

/// Forward in training mode, loss, backward and one Adam update, timing the parts into
/// `times` (which `bench train --layers` reports). `grad` is a reused buffer for the loss
/// gradient. A non-finite loss is reported before anything is updated.
#[allow(clippy::too_many_arguments)]
pub fn train_step_timed(
    net: &mut Network,
    threads: &Threads,
    images: &Tensor,
    truth: &[ImageTruth],
    head: &HeadConfig,
    weights: &LossWeights,
    adam: &mut Adam,
    grad: &mut Tensor,
    times: &mut StepTimes,
) -> Result<LossTerms, StepError> {
    let layers = net.layers().len();
    times.forward.resize(layers, 0.0);
    times.backward.resize(layers, 0.0);
    let mut last = Instant::now();
    let mut lap = move || {
        let now = Instant::now();
        let seconds = (now - last).as_secs_f64();
        last = now;
        seconds
    };
    let y = net.forward_observed(threads, images, Mode::Train, |i, _| {
        times.forward[i] = lap()
    })?;
    let terms = loss(y, truth, head, weights, grad)?;
    if !terms.total().is_finite() || grad.data().iter().any(|g| !g.is_finite()) {
        return Err(StepError::NonFinite { terms });
    }
    times.loss = lap();
    net.zero_grads();
    net.backward_observed(threads, grad, |i| times.backward[i] = lap())?;
    adam.update(threads, net.parameters());
    times.update = lap();
    Ok(terms)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::DistanceFormat;

    use crate::network::{DetectorShape, NetworkSpec};
    use crate::rng::Rng;
    use crate::train::optim::AdamConfig;

    fn setup() -> (Network, HeadConfig, Tensor, Vec<ImageTruth>) {
        let head = HeadConfig::anchor_distance(
            DistanceFormat::Squared,
            vec![10.0, 30.0],
            vec![[0.3, 0.4], [0.1, 0.15]],
            vec!["Car".into()],
        );
        let shape = DetectorShape {
            width_multiplier: 0.125,
            predictors: 2,
            ..DetectorShape::published()
        };
        let net = Network::new(NetworkSpec::detector(&shape), 3).unwrap();
        let mut rng = Rng::new(1);
        let images = Tensor::from_vec(
            [2, 3, 64, 128],
            (0..2 * 3 * 64 * 128)
                .map(|_| rng.uniform() as f32)
                .collect(),
        )
        .unwrap();
        let object = |x, y, d| GroundTruth {
            bbox: CentreBox {
                x,
                y,
                w: 0.2,
                h: 0.3,
            },
            distance: d,
            class: 0,
            box_3d: None,
        };
        let truth = vec![
            ImageTruth {
                objects: vec![object(0.3, 0.4, 12.0), object(0.7, 0.6, 33.0)],
                ignore: vec![],
            },
            ImageTruth {
                objects: vec![object(0.55, 0.3, 25.0)],
                ignore: vec![],
            },
        ];
        (net, head, images, truth)
    }

    #[test]
    fn loss_falls_on_a_fixed_batch() {
        let (mut net, head, images, truth) = setup();
        let threads = Threads::new(Some(2)).unwrap();
        let mut adam = Adam::new(AdamConfig {
            learning_rate: 2e-3,
            warmup_steps: 5,
            ..AdamConfig::default()
        });
        let mut grad = Tensor::default();
        let w = LossWeights::default();
        let losses: Vec<f64> = (0..30)
            .map(|_| {
                train_step_timed(
                    &mut net,
                    &threads,
                    &images,
                    &truth,
                    &head,
                    &w,
                    &mut adam,
                    &mut grad,
                    &mut StepTimes::default(),
                )
                .unwrap()
                .total()
            })
            .collect();
        assert!(losses[29] < 0.5 * losses[0], "{losses:?}");
    }

    #[test]
    fn a_nan_loss_leaves_the_parameters_untouched() {
        let (mut net, head, mut images, truth) = setup();
        images.data_mut()[17] = f32::NAN;
        let threads = Threads::single();
        let before: Vec<f32> = net
            .parameters()
            .iter()
            .flat_map(|p| p.values.to_vec())
            .collect();
        let mut adam = Adam::new(AdamConfig::default());
        let r = train_step_timed(
            &mut net,
            &threads,
            &images,
            &truth,
            &head,
            &LossWeights::default(),
            &mut adam,
            &mut Tensor::default(),
            &mut StepTimes::default(),
        );
        assert!(matches!(r, Err(StepError::NonFinite { .. })), "{r:?}");
        // The running statistics saw the NaN batch (the trainer stops and keeps its last good
        // checkpoint); the trained parameters did not move.
        let after: Vec<f32> = net
            .parameters()
            .iter()
            .flat_map(|p| p.values.to_vec())
            .collect();
        assert_eq!(adam.step, 0);
        assert!(before
            .iter()
            .zip(&after)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}
