//! The training loss of docs/method.md §5 and its gradient with respect to the network's output,
//! by hand.
//!
//! Per image: each ground-truth object goes to the cell holding its box centre and to one
//! predictor there (nearest anchor distance in the distance format, or best prior-box IoU for
//! the 2D-anchor baselines); when two objects claim one predictor the nearer wins and the other
//! is left out for the step. Assigned predictors get the CIoU box loss, the distance loss,
//! objectness BCE towards 1 and class cross-entropy; the others objectness BCE towards 0,
//! unless their decoded box overlaps a ground-truth box or a DontCare region by more than the
//! ignore IoU (YOLOv2), in which case they get no loss.
//!
//! Distance loss: the squared error in the clustering's format, normalised by the true
//! distance so that the formats share a scale, each term being about the relative error
//! `(d' - d) / d` near the truth: normal `(d' - d) / d`, log `ln d' - ln d`, squared
//! `(d'^2 - d^2) / (2 d^2)`.
//!
//! Distance uncertainty (with [`HeadConfig::distance_uncertainty`]): an assigned predictor's
//! log-variance `ts` gets the Gaussian negative log-likelihood of that normalised error e,
//! `(e^2 e^-ts + ts) / 2` (Kendall and Gal 2017), beside the L2 term rather than instead of
//! it. The likelihood trains `ts` alone: its e is the L2 term's, held fixed (a stop-gradient),
//! so the distance itself is learned exactly as the published loss learns it, and the
//! log-variance converges to the log of the expected squared error, `ln E[e^2]`.
//!
//! 3D boxes (with [`HeadConfig::box_3d`], the "3D projection" baseline): an assigned
//! predictor's dimension offsets get the squared error to the object's
//! ([`Box3dValues::encode`]: `ln(d / mean)` per dimension) and its sine and cosine the squared
//! error to the object's observation angle's. Its distance `td` gets no term: the distance is
//! fitted from the dimensions, the orientation and the 2D box, not learned.
//!
//! Every term is summed over predictors and objects and divided by the number of images.

use super::ciou::{ciou_loss, CentreBox};
use super::decode::{decode_one, predictor_base, LOG_VARIANCE_LIMIT};
use super::projection::Box3dValues;
use super::{sigmoid, Assignment, HeadConfig};
use crate::anchors::kmeans::size_iou;
use crate::anchors::DistanceFormat;
use crate::tensor::{shape_string, ShapeError, Tensor};

/// One ground-truth object, relative to the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruth {
    /// 2D box, centre and size relative to the image.
    pub bbox: CentreBox,
    /// Distance, metres.
    pub distance: f64,
    /// Class index (0 for a single class).
    pub class: usize,
    /// Its 3D dimensions and observation angle, for a head with 3D boxes (`None`: no 3D-box
    /// terms for it).
    pub box_3d: Option<Box3dValues>,
}

/// The ground truth of one image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImageTruth {
    /// Objects to detect.
    pub objects: Vec<GroundTruth>,
    /// DontCare regions: predictors over them are not pushed towards background.
    pub ignore: Vec<CentreBox>,
}

/// Weights of the loss terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// CIoU box loss.
    pub bbox: f64,
    /// Distance loss.
    pub distance: f64,
    /// Objectness of assigned predictors.
    pub objectness: f64,
    /// Objectness of background predictors.
    pub no_objectness: f64,
    /// Class cross-entropy.
    pub class: f64,
    /// Negative log-likelihood of the distance error under the predicted log-variance.
    pub uncertainty: f64,
    /// Squared error of the 3D dimensions' log offsets.
    pub dimensions: f64,
    /// Squared error of the observation angle's sine and cosine.
    pub orientation: f64,
    /// Predictors whose box overlaps ground truth by more than this are not background.
    pub ignore_iou: f64,
}

impl Default for LossWeights {
    /// Box 5, distance 5, objectness 5, background 1, class 1, uncertainty 1, dimensions 5,
    /// orientation 1, ignore IoU 0.6. The uncertainty term trains only the log-variances, so
    /// its weight sets their learning rate and nothing else. The dimensions' log offsets are
    /// relative errors, as the distance term's are, and take its weight in the head that
    /// fits its distance instead; the sine and cosine's error reaches 4 where the distance's
    /// stays near its square, so 1. The box weight
    /// is 5 rather than YOLOv2's 1: with 1 the shared features followed the objectness terms
    /// and boxes of far cars stayed loose (models/README.md has the runs).
    fn default() -> Self {
        Self {
            bbox: 5.0,
            distance: 5.0,
            objectness: 5.0,
            no_objectness: 1.0,
            class: 1.0,
            uncertainty: 1.0,
            dimensions: 5.0,
            orientation: 1.0,
            ignore_iou: 0.6,
        }
    }
}

/// The loss of a batch, term by term (each already weighted and divided by the images).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossTerms {
    /// CIoU box term.
    pub bbox: f64,
    /// Distance term.
    pub distance: f64,
    /// Objectness of assigned predictors.
    pub objectness: f64,
    /// Objectness of background predictors.
    pub no_objectness: f64,
    /// Class term.
    pub class: f64,
    /// Distance log-likelihood term (0 without log-variances).
    pub uncertainty: f64,
    /// 3D dimensions term (0 without 3D boxes).
    pub dimensions: f64,
    /// Orientation term (0 without 3D boxes).
    pub orientation: f64,
    /// Objects assigned to a predictor.
    pub assigned: usize,
    /// Objects left out because a nearer one claimed their predictor.
    pub conflicts: usize,
    /// Mean IoU of the assigned predictors' boxes with their objects.
    pub mean_iou: f64,
}

impl LossTerms {
    /// The sum of the terms.
    pub fn total(&self) -> f64 {
        self.bbox
            + self.distance
            + self.objectness
            + self.no_objectness
            + self.class
            + self.uncertainty
            + self.dimensions
            + self.orientation
    }
}

/// The normalised distance error in `format` and its derivative with respect to the predicted
/// distance (see the module documentation).
pub fn distance_error(format: DistanceFormat, predicted: f64, truth: f64) -> (f64, f64) {
    match format {
        DistanceFormat::Normal => ((predicted - truth) / truth, 1.0 / truth),
        DistanceFormat::Log => (predicted.ln() - truth.ln(), 1.0 / predicted),
        DistanceFormat::Squared => {
            let t2 = truth * truth;
            ((predicted * predicted - t2) / (2.0 * t2), predicted / t2)
        }
    }
}

/// The Gaussian negative log-likelihood `(e^2 e^-ts + ts) / 2` of the normalised distance
/// error `e` under the log-variance `ts` (clamped to [`LOG_VARIANCE_LIMIT`], as decoding does),
/// and its derivative with respect to `ts` (0 where the clamp holds).
pub fn gaussian_nll(e: f64, ts: f64) -> (f64, f64) {
    let s = ts.clamp(-LOG_VARIANCE_LIMIT, LOG_VARIANCE_LIMIT);
    let precision_error = e * e * (-s).exp();
    let slope = if s == ts {
        0.5 * (1.0 - precision_error)
    } else {
        0.0
    };
    (0.5 * (precision_error + s), slope)
}

/// `ln(1 + e^x)`, without overflow.
fn softplus(x: f64) -> f64 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

/// The predictor (cell row, column, index) an object goes to.
pub fn assign(params: &HeadConfig, gh: usize, gw: usize, object: &GroundTruth) -> [usize; 3] {
    let j = ((object.bbox.x * gw as f64).floor().max(0.0) as usize).min(gw - 1);
    let i = ((object.bbox.y * gh as f64).floor().max(0.0) as usize).min(gh - 1);
    let p = match params.assignment {
        Assignment::AnchorDistance => {
            let f = params.format;
            let target = f.apply(object.distance);
            (0..params.predictors())
                .min_by(|&a, &b| {
                    let da = (f.apply(params.anchor_distances[a]) - target).abs();
                    let db = (f.apply(params.anchor_distances[b]) - target).abs();
                    da.total_cmp(&db)
                })
                .expect("k >= 1")
        }
        Assignment::BoxIou => {
            let size = [object.bbox.w, object.bbox.h];
            (0..params.predictors())
                .max_by(|&a, &b| {
                    size_iou(&size, &params.prior_boxes[a])
                        .total_cmp(&size_iou(&size, &params.prior_boxes[b]))
                })
                .expect("k >= 1")
        }
    };
    [i, j, p]
}

/// The loss of the network output `y` (`[n, k (6 + C), gh, gw]`) against `truth` (one per
/// image), writing its gradient into `grad` (resized to `y`'s shape).
pub fn loss(
    y: &Tensor,
    truth: &[ImageTruth],
    params: &HeadConfig,
    weights: &LossWeights,
    grad: &mut Tensor,
) -> Result<LossTerms, ShapeError> {
    if y.c() != params.output_channels() || y.n() != truth.len() {
        return Err(ShapeError {
            what: "head loss input".into(),
            expected: format!(
                "[{}, {}, gh, gw] (one ground truth per image)",
                truth.len(),
                params.output_channels()
            ),
            got: shape_string(y.shape()),
        });
    }
    grad.resize(y.shape());
    // The head's output is small: no threads.
    grad.fill_zero(anchordist_kernels::Par::Seq);
    let (gh, gw, k) = (y.h(), y.w(), params.predictors());
    let per = params.values_per_predictor();
    let plane = gh * gw;
    let scale = 1.0 / truth.len().max(1) as f64;
    let mut terms = LossTerms::default();
    let mut iou_sum = 0.0;
    let mut owner: Vec<Option<usize>> = vec![None; gh * gw * k];
    for (b, image) in truth.iter().enumerate() {
        // Assignment, nearest object first so that it wins a contested predictor.
        owner.fill(None);
        let mut order: Vec<usize> = (0..image.objects.len()).collect();
        order.sort_by(|&a, &c| {
            image.objects[a]
                .distance
                .total_cmp(&image.objects[c].distance)
        });
        for &o in &order {
            let [i, j, p] = assign(params, gh, gw, &image.objects[o]);
            let slot = &mut owner[(i * gw + j) * k + p];
            if slot.is_none() {
                *slot = Some(o);
                terms.assigned += 1;
            } else {
                terms.conflicts += 1;
            }
        }
        for i in 0..gh {
            for j in 0..gw {
                for p in 0..k {
                    let base = predictor_base(y, b, p, i, j, per);
                    let t = |c: usize| y.data()[base + c * plane] as f64;
                    let pred = decode_one(y, params, b, i, j, p);
                    let g = grad.data_mut();
                    let mut add = |c: usize, v: f64| g[base + c * plane] += (v * scale) as f32;
                    let Some(o) = owner[(i * gw + j) * k + p] else {
                        let overlaps = image
                            .objects
                            .iter()
                            .map(|o| &o.bbox)
                            .chain(&image.ignore)
                            .any(|gt| pred.bbox.iou(gt) > weights.ignore_iou);
                        if !overlaps {
                            let to = t(5);
                            terms.no_objectness += weights.no_objectness * softplus(to) * scale;
                            add(5, weights.no_objectness * sigmoid(to));
                        }
                        continue;
                    };
                    let object = &image.objects[o];
                    // Box: CIoU through the decoding.
                    let (box_loss, d_box, iou) = ciou_loss(&pred.bbox, &object.bbox);
                    iou_sum += iou;
                    terms.bbox += weights.bbox * box_loss * scale;
                    let (sx, sy) = (sigmoid(t(0)), sigmoid(t(1)));
                    add(0, weights.bbox * d_box[0] * sx * (1.0 - sx) / gw as f64);
                    add(1, weights.bbox * d_box[1] * sy * (1.0 - sy) / gh as f64);
                    add(2, weights.bbox * d_box[2] * pred.bbox.w);
                    add(3, weights.bbox * d_box[3] * pred.bbox.h);
                    if let Some(box_3d) = &params.box_3d {
                        // 3D box: squared errors of the raw outputs against the encoded truth.
                        let first =
                            params.box_3d_channel(p).expect("the head has 3D boxes") - p * per;
                        if let Some(values) = &object.box_3d {
                            let target = values.encode(&box_3d.mean_dimensions[object.class]);
                            for (m, want) in target.into_iter().enumerate() {
                                let w = if m < 3 {
                                    weights.dimensions
                                } else {
                                    weights.orientation
                                };
                                let r = t(first + m) - want;
                                let term = w * r * r * scale;
                                if m < 3 {
                                    terms.dimensions += term;
                                } else {
                                    terms.orientation += term;
                                }
                                add(first + m, w * 2.0 * r);
                            }
                        }
                    } else {
                        // Distance: d = prior exp(td), so dd/dtd = d.
                        let (e, de) = distance_error(params.format, pred.distance, object.distance);
                        terms.distance += weights.distance * e * e * scale;
                        add(4, weights.distance * 2.0 * e * de * pred.distance);
                        // Its log-variance, with e held fixed.
                        if let Some(c) = params.log_variance_channel(p) {
                            let (nll, slope) = gaussian_nll(e, t(c - p * per));
                            terms.uncertainty += weights.uncertainty * nll * scale;
                            add(c - p * per, weights.uncertainty * slope);
                        }
                    }
                    // Objectness towards 1.
                    let to = t(5);
                    terms.objectness += weights.objectness * softplus(-to) * scale;
                    add(5, weights.objectness * (sigmoid(to) - 1.0));
                    // Class cross-entropy.
                    if params.score_channels() > 0 {
                        let logits: Vec<f64> =
                            (0..params.score_channels()).map(|c| t(6 + c)).collect();
                        let max = logits.iter().copied().fold(f64::MIN, f64::max);
                        let sum: f64 = logits.iter().map(|l| (l - max).exp()).sum();
                        terms.class +=
                            weights.class * (sum.ln() + max - logits[object.class]) * scale;
                        for (c, l) in logits.iter().enumerate() {
                            let prob = (l - max).exp() / sum;
                            let onehot = if c == object.class { 1.0 } else { 0.0 };
                            add(6 + c, weights.class * (prob - onehot));
                        }
                    }
                }
            }
        }
    }
    terms.mean_iou = if terms.assigned > 0 {
        iou_sum / terms.assigned as f64
    } else {
        0.0
    };
    Ok(terms)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::DistanceTo;
    use crate::head::DistancePrior;
    use crate::rng::Rng;

    fn params(classes: usize, assignment: Assignment, format: DistanceFormat) -> HeadConfig {
        HeadConfig {
            format,
            anchor_distances: vec![8.0, 20.0, 45.0],
            prior_boxes: vec![[0.3, 0.4], [0.12, 0.15], [0.05, 0.07]],
            classes: (0..classes.max(1)).map(|c| format!("class{c}")).collect(),
            assignment,
            distance_prior: DistancePrior::Anchor,
            distance_to: DistanceTo::BottomCentre,
            reference_focal: None,
            distance_uncertainty: false,
            box_3d: None,
        }
    }

    fn random_output(shape: [usize; 4], seed: u64) -> Tensor {
        let mut rng = Rng::new(seed);
        let n = shape.iter().product();
        Tensor::from_vec(shape, (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()).unwrap()
    }

    fn truth(seed: u64, classes: usize) -> Vec<ImageTruth> {
        let mut rng = Rng::new(seed);
        (0..2)
            .map(|_| ImageTruth {
                objects: (0..4)
                    .map(|_| GroundTruth {
                        bbox: CentreBox {
                            x: rng.range(0.05, 0.95),
                            y: rng.range(0.05, 0.95),
                            w: rng.range(0.03, 0.4),
                            h: rng.range(0.03, 0.4),
                        },
                        distance: rng.range(4.0, 60.0),
                        class: rng.below(classes.max(1)),
                        box_3d: None,
                    })
                    .collect(),
                ignore: vec![],
            })
            .collect()
    }

    /// [`truth`] with 3D dimensions and observation angles, drawn from their own generator
    /// so that the rest is the same.
    fn truth_3d(seed: u64, classes: usize) -> Vec<ImageTruth> {
        let mut rng = Rng::new(seed ^ 0x3d);
        let mut truth = truth(seed, classes);
        for o in truth.iter_mut().flat_map(|t| &mut t.objects) {
            o.box_3d = Some(Box3dValues {
                dimensions: [
                    rng.range(1.2, 2.0),
                    rng.range(1.4, 2.0),
                    rng.range(3.0, 5.0),
                ],
                alpha: rng.range(-3.1, 3.1),
            });
        }
        truth
    }

    /// Loss weights under which no decision flips under a perturbation: never ignore.
    fn never_ignore() -> LossWeights {
        LossWeights {
            ignore_iou: 2.0,
            ..LossWeights::default()
        }
    }

    /// The largest difference between the hand-written gradient of the loss of `p` on a
    /// random output against `truth` and central finite differences, relative to the
    /// numeric value where it is over 1.
    fn worst_gradient_error(p: &HeadConfig, truth: &[ImageTruth]) -> f64 {
        let w = never_ignore();
        let mut y = random_output([2, p.output_channels(), 3, 4], 1);
        let mut grad = Tensor::default();
        let terms = loss(&y, truth, p, &w, &mut grad).unwrap();
        assert!(terms.assigned > 0 && terms.total().is_finite());
        let plane = y.h() * y.w();
        let first_log_variance = p.predictors() * p.values_per_predictor();
        let mut scratch = Tensor::default();
        let mut worst = 0.0f64;
        for idx in 0..y.data().len() {
            // The likelihood holds the distance error fixed (a stop-gradient): every other
            // output's gradient is that of the loss without it.
            let is_log_variance = (idx / plane) % y.c() >= first_log_variance;
            let mut objective = |y: &Tensor| {
                let t = loss(y, truth, p, &w, &mut scratch).unwrap();
                if is_log_variance {
                    t.total()
                } else {
                    t.total() - t.uncertainty
                }
            };
            let orig = y.data()[idx];
            let h = 1e-3f32;
            y.data_mut()[idx] = orig + h;
            let up = objective(&y);
            let hi = y.data()[idx];
            y.data_mut()[idx] = orig - h;
            let down = objective(&y);
            let lo = y.data()[idx];
            y.data_mut()[idx] = orig;
            let numeric = (up - down) / (hi - lo) as f64;
            let err = (numeric - grad.data()[idx] as f64).abs() / numeric.abs().max(1.0);
            worst = worst.max(err);
        }
        worst
    }

    #[test]
    fn gradient_matches_finite_differences() {
        for (classes, assignment, format, prior, uncertainty) in [
            (
                0,
                Assignment::AnchorDistance,
                DistanceFormat::Squared,
                DistancePrior::Anchor,
                false,
            ),
            (
                3,
                Assignment::AnchorDistance,
                DistanceFormat::Log,
                DistancePrior::Anchor,
                false,
            ),
            (
                2,
                Assignment::BoxIou,
                DistanceFormat::Normal,
                DistancePrior::BoxMean(vec![40.0, 20.0, 9.0]),
                false,
            ),
            (
                0,
                Assignment::BoxIou,
                DistanceFormat::Normal,
                DistancePrior::NoPrior,
                false,
            ),
            (
                0,
                Assignment::AnchorDistance,
                DistanceFormat::Squared,
                DistancePrior::Anchor,
                true,
            ),
            (
                2,
                Assignment::AnchorDistance,
                DistanceFormat::Log,
                DistancePrior::Anchor,
                true,
            ),
            (
                0,
                Assignment::AnchorDistance,
                DistanceFormat::Normal,
                DistancePrior::Anchor,
                true,
            ),
        ] {
            let mut p = params(classes, assignment, format);
            p.distance_prior = prior;
            p.distance_uncertainty = uncertainty;
            let truth = truth(2, classes);
            let mut grad = Tensor::default();
            let y = random_output([2, p.output_channels(), 3, 4], 1);
            let terms = loss(&y, &truth, &p, &never_ignore(), &mut grad).unwrap();
            assert_eq!(terms.uncertainty != 0.0, uncertainty);
            let worst = worst_gradient_error(&p, &truth);
            assert!(
                worst < 2e-3,
                "{classes} classes {assignment:?} {format} uncertainty {uncertainty}: worst error {worst}"
            );
        }
    }

    #[test]
    fn box_3d_gradient_matches_finite_differences_and_leaves_the_distance_untrained() {
        for (classes, format) in [(0, DistanceFormat::Normal), (2, DistanceFormat::Log)] {
            let mut p = params(classes, Assignment::BoxIou, format);
            p.distance_prior = DistancePrior::NoPrior;
            p.box_3d = Some(crate::head::Box3d {
                mean_dimensions: (0..p.classes.len())
                    .map(|c| [1.5 + 0.1 * c as f64, 1.6, 3.9])
                    .collect(),
            });
            assert_eq!(p.output_channels(), 3 * (6 + p.score_channels() + 5));
            let truth = truth_3d(2, classes);
            let y = random_output([2, p.output_channels(), 3, 4], 1);
            let mut grad = Tensor::default();
            let terms = loss(&y, &truth, &p, &never_ignore(), &mut grad).unwrap();
            assert!(terms.dimensions > 0.0 && terms.orientation > 0.0);
            assert_eq!((terms.distance, terms.uncertainty), (0.0, 0.0));
            // td gets no gradient anywhere.
            let plane = y.h() * y.w();
            let per = p.values_per_predictor();
            for b in 0..2 {
                for q in 0..p.predictors() {
                    let td = (b * y.c() + q * per + 4) * plane;
                    assert!(grad.data()[td..td + plane].iter().all(|&g| g == 0.0));
                }
            }
            let worst = worst_gradient_error(&p, &truth);
            assert!(
                worst < 2e-3,
                "{classes} classes {format}: worst error {worst}"
            );
            // Without 3D truths the 3D-box terms vanish.
            let plain = loss(
                &y,
                &truth_3d(2, classes)
                    .iter()
                    .map(|t| ImageTruth {
                        objects: t
                            .objects
                            .iter()
                            .map(|o| GroundTruth { box_3d: None, ..*o })
                            .collect(),
                        ignore: vec![],
                    })
                    .collect::<Vec<_>>(),
                &p,
                &never_ignore(),
                &mut grad,
            )
            .unwrap();
            assert_eq!((plain.dimensions, plain.orientation), (0.0, 0.0));
        }
    }

    #[test]
    fn box_3d_loss_is_zero_at_the_encoded_truth() {
        let mut p = params(0, Assignment::BoxIou, DistanceFormat::Normal);
        p.box_3d = Some(crate::head::Box3d {
            mean_dimensions: vec![[1.5, 1.6, 3.9]],
        });
        let truth = truth_3d(3, 0);
        let mut y = random_output([2, p.output_channels(), 3, 4], 4);
        let plane = y.h() * y.w();
        for (b, image) in truth.iter().enumerate() {
            // Farthest first, so that a contested predictor ends with its winner's values.
            let mut objects = image.objects.clone();
            objects.sort_by(|a, c| c.distance.total_cmp(&a.distance));
            for o in &objects {
                let [i, j, q] = assign(&p, 3, 4, o);
                let first = p.box_3d_channel(q).unwrap();
                let raw = o.box_3d.unwrap().encode(&[1.5, 1.6, 3.9]);
                let c = y.c();
                for (m, v) in raw.into_iter().enumerate() {
                    y.data_mut()[(b * c + first + m) * plane + i * 4 + j] = v as f32;
                }
            }
        }
        let mut grad = Tensor::default();
        let terms = loss(&y, &truth, &p, &never_ignore(), &mut grad).unwrap();
        // Every object whose predictor it won has its exact values; f32 rounding is left.
        assert!(
            terms.dimensions < 1e-10 && terms.orientation < 1e-10,
            "{terms:?}"
        );
    }

    #[test]
    fn the_likelihood_is_least_at_the_log_of_the_squared_error() {
        for e in [0.02f64, 0.1, 0.5] {
            let best = (e * e).ln();
            let (at, slope) = gaussian_nll(e, best);
            assert!(slope.abs() < 1e-12, "{slope}");
            for ts in [best - 0.5, best + 0.5] {
                assert!(gaussian_nll(e, ts).0 > at);
            }
        }
        // Beyond the clamp the value stays finite and the log-variance gets no push.
        let (value, slope) = gaussian_nll(1.0, -1e6);
        assert!(value.is_finite() && slope == 0.0);
    }

    #[test]
    fn assignment_follows_the_anchor_distance_in_the_format() {
        let object = |d: f64| GroundTruth {
            bbox: CentreBox {
                x: 0.6,
                y: 0.1,
                w: 0.1,
                h: 0.1,
            },
            distance: d,
            class: 0,
            box_3d: None,
        };
        let normal = params(0, Assignment::AnchorDistance, DistanceFormat::Normal);
        // 14 m: normal |14-8| = 6 < |14-20| = 6.0001? use 13.9
        assert_eq!(assign(&normal, 3, 4, &object(13.9)), [0, 2, 0]);
        // in squared space 13.9^2 = 193 is nearer 20^2 = 400 than 8^2 = 64? |193-64| = 129 < 207
        let squared = params(0, Assignment::AnchorDistance, DistanceFormat::Squared);
        assert_eq!(assign(&squared, 3, 4, &object(13.9))[2], 0);
        assert_eq!(assign(&squared, 3, 4, &object(15.5))[2], 1); // 240 vs 176: 240-64=176 > 400-240=160
        let log = params(0, Assignment::AnchorDistance, DistanceFormat::Log);
        assert_eq!(assign(&log, 3, 4, &object(12.5))[2], 0); // ln: sqrt(8 * 20) = 12.65 is the midpoint
        assert_eq!(assign(&log, 3, 4, &object(12.8))[2], 1);
        let boxes = params(0, Assignment::BoxIou, DistanceFormat::Normal);
        assert_eq!(assign(&boxes, 3, 4, &object(50.0))[2], 1); // 0.1x0.1 best matches 0.12x0.15
    }

    #[test]
    fn conflicts_go_to_the_nearer_object_and_ignore_rule_spares_overlaps() {
        let p = params(0, Assignment::AnchorDistance, DistanceFormat::Normal);
        let b = CentreBox {
            x: 0.3,
            y: 0.5,
            w: 0.2,
            h: 0.3,
        };
        let image = ImageTruth {
            objects: vec![
                GroundTruth {
                    bbox: b,
                    distance: 21.0,
                    class: 0,
                    box_3d: None,
                },
                GroundTruth {
                    bbox: b,
                    distance: 19.0,
                    class: 0,
                    box_3d: None,
                },
            ],
            ignore: vec![],
        };
        let y = Tensor::zeros([1, p.output_channels(), 2, 2]);
        let mut grad = Tensor::default();
        let terms = loss(
            &y,
            std::slice::from_ref(&image),
            &p,
            &LossWeights::default(),
            &mut grad,
        )
        .unwrap();
        assert_eq!((terms.assigned, terms.conflicts), (1, 1));
        // The winner is the 19 m object: distance gradient sign says "predict less than 20".
        let per = p.values_per_predictor();
        let td = grad.data()[(per + 4) * 4 + 2]; // predictor 1, channel td, cell (1, 0)
        assert!(
            td > 0.0,
            "gradient {td} should push the 20 m prior down to 19 m"
        );
        // A predictor sitting on the object (IoU > 0.6) is not pushed to background; with a
        // threshold of 2 it is.
        let terms_no_ignore = loss(
            &y,
            &[image],
            &p,
            &LossWeights {
                ignore_iou: 2.0,
                ..LossWeights::default()
            },
            &mut grad,
        )
        .unwrap();
        assert!(terms_no_ignore.no_objectness >= terms.no_objectness);
    }
}
