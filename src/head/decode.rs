//! Decoding the head's output into boxes, distances and scores (docs/method.md §3), and
//! non-maximum suppression.

use super::ciou::CentreBox;
use super::projection::{Box3dValues, BOX_3D_CHANNELS};
use super::{sigmoid, HeadConfig};
use crate::tensor::Tensor;

/// The log-variances decoded and trained are clamped to +-this: standard deviations from
/// e^-10 to e^10 times the distance, beyond any error a distance can have.
pub const LOG_VARIANCE_LIMIT: f64 = 20.0;

/// One decoded predictor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Grid row, column and predictor index.
    pub cell: [usize; 3],
    /// Box relative to the image (centre and size in [0, 1] units).
    pub bbox: CentreBox,
    /// Distance, metres: `td`'s, for the head's canonical camera. Unused by a head with 3D
    /// boxes, whose distance is fitted ([`super::projection::place`]).
    pub distance: f64,
    /// The standard deviation of the distance, metres, with the head's log-variances:
    /// `distance * exp(ts / 2)`, the predicted spread of the relative error turned into
    /// metres at the predicted distance (first order in the spread, for every format).
    pub distance_sigma: Option<f64>,
    /// `sigmoid(to)`.
    pub objectness: f64,
    /// The most likely class (0 for a single class).
    pub class: usize,
    /// `objectness * P(class)`.
    pub score: f64,
    /// The 3D dimensions and observation angle, with [`HeadConfig::box_3d`].
    pub box_3d: Option<Box3dValues>,
}

/// The raw values of predictor `p` at cell `(i, j)` of image `b`: `[tx, ty, tw, th, td, to,
/// classes...]` are at `base + t * plane`.
pub(crate) fn predictor_base(
    y: &Tensor,
    b: usize,
    p: usize,
    i: usize,
    j: usize,
    per: usize,
) -> usize {
    let plane = y.h() * y.w();
    (b * y.c() + p * per) * plane + i * y.w() + j
}

/// Decodes predictor p of cell (i, j) of image b.
pub fn decode_one(
    y: &Tensor,
    params: &HeadConfig,
    b: usize,
    i: usize,
    j: usize,
    p: usize,
) -> Prediction {
    let per = params.values_per_predictor();
    let plane = y.h() * y.w();
    let base = predictor_base(y, b, p, i, j, per);
    let t = |k: usize| y.data()[base + k * plane] as f64;
    let (gh, gw) = (y.h() as f64, y.w() as f64);
    let bbox = CentreBox {
        x: (j as f64 + sigmoid(t(0))) / gw,
        y: (i as f64 + sigmoid(t(1))) / gh,
        w: params.prior_boxes[p][0] * t(2).clamp(-20.0, 20.0).exp(),
        h: params.prior_boxes[p][1] * t(3).clamp(-20.0, 20.0).exp(),
    };
    let distance = params.distance_prior_of(p) * t(4).clamp(-20.0, 20.0).exp();
    let distance_sigma = params.log_variance_channel(p).map(|c| {
        let ts = y.data()[(b * y.c() + c) * plane + i * y.w() + j] as f64;
        distance * (0.5 * ts.clamp(-LOG_VARIANCE_LIMIT, LOG_VARIANCE_LIMIT)).exp()
    });
    let objectness = sigmoid(t(5));
    let (class, p_class) = if params.score_channels() == 0 {
        (0, 1.0)
    } else {
        // Softmax's largest probability, without a buffer: this runs for every predictor.
        let logits = (0..params.score_channels()).map(|c| t(6 + c));
        let (best, max) =
            logits
                .clone()
                .enumerate()
                .fold((0, f64::MIN), |a, (c, l)| if l > a.1 { (c, l) } else { a });
        let sum: f64 = logits.map(|l| (l - max).exp()).sum();
        (best, 1.0 / sum)
    };
    // The class's mean dimensions are the decoded dimensions' reference.
    let box_3d = params.box_3d.as_ref().map(|box_3d| {
        let first = params.box_3d_channel(p).expect("the head has 3D boxes");
        let raw: [f64; BOX_3D_CHANNELS] = std::array::from_fn(|m| {
            y.data()[(b * y.c() + first + m) * plane + i * y.w() + j] as f64
        });
        Box3dValues::decode(&raw, &box_3d.mean_dimensions[class])
    });
    Prediction {
        cell: [i, j, p],
        bbox,
        distance,
        distance_sigma,
        objectness,
        class,
        score: objectness * p_class,
        box_3d,
    }
}

/// Every predictor of image b with a score of at least `threshold`, then greedy NMS per class
/// at `nms_iou`, best first.
pub fn decode_image(
    y: &Tensor,
    params: &HeadConfig,
    b: usize,
    threshold: f64,
    nms_iou: f64,
) -> Vec<Prediction> {
    let mut found = Vec::new();
    decode_image_into(y, params, b, threshold, nms_iou, &mut found);
    found
}

/// [`decode_image`] into `found` (cleared first), reusing its capacity: no allocation once it
/// has held as many predictions as pass the threshold.
pub fn decode_image_into(
    y: &Tensor,
    params: &HeadConfig,
    b: usize,
    threshold: f64,
    nms_iou: f64,
    found: &mut Vec<Prediction>,
) {
    found.clear();
    for i in 0..y.h() {
        for j in 0..y.w() {
            for p in 0..params.predictors() {
                let pred = decode_one(y, params, b, i, j, p);
                if pred.score >= threshold {
                    found.push(pred);
                }
            }
        }
    }
    non_maximum_suppression(found, nms_iou);
}

/// Keeps, in place and best first, the best-scoring of every group of same-class predictions
/// whose boxes overlap by more than `iou`. Equal scores are ordered by cell, so the result
/// does not depend on the input's order.
pub fn non_maximum_suppression(predictions: &mut Vec<Prediction>, iou: f64) {
    // Unstable sort: a stable one allocates, and the cell makes every key distinct anyway.
    predictions.sort_unstable_by(|a, b| b.score.total_cmp(&a.score).then(a.cell.cmp(&b.cell)));
    let mut kept = 0;
    for i in 0..predictions.len() {
        let candidate = predictions[i];
        if predictions[..kept]
            .iter()
            .all(|k| k.class != candidate.class || k.bbox.iou(&candidate.bbox) <= iou)
        {
            predictions[kept] = candidate;
            kept += 1;
        }
    }
    predictions.truncate(kept);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::DistanceFormat;

    use crate::head::DistancePrior;

    fn head(classes: usize) -> HeadConfig {
        HeadConfig::anchor_distance(
            DistanceFormat::Squared,
            vec![10.0, 40.0],
            vec![[0.4, 0.5], [0.1, 0.2]],
            (0..classes).map(|c| format!("class{c}")).collect(),
        )
    }

    /// An output of 2x3 cells whose every value is `background`, for one image.
    fn output(head: &HeadConfig, background: f32) -> Tensor {
        let mut y = Tensor::zeros([1, head.output_channels(), 2, 3]);
        y.data_mut().fill(background);
        y
    }

    fn set(y: &mut Tensor, head: &HeadConfig, [i, j, p]: [usize; 3], values: &[f32]) {
        let plane = y.h() * y.w();
        let base = predictor_base(y, 0, p, i, j, head.values_per_predictor());
        for (t, &v) in values.iter().enumerate() {
            y.data_mut()[base + t * plane] = v;
        }
    }

    #[test]
    fn decodes_box_distance_and_score_as_method_section_3_says() {
        let head = head(1);
        let mut y = output(&head, -10.0);
        // tx = ty = 0 put the centre mid-cell; tw = ln 2 doubles the prior; td = ln 1.5.
        set(
            &mut y,
            &head,
            [1, 2, 1],
            &[0.0, 0.0, 2f32.ln(), 0.0, 1.5f32.ln(), 0.0],
        );
        let p = decode_one(&y, &head, 0, 1, 2, 1);
        assert!((p.bbox.x - 2.5 / 3.0).abs() < 1e-9, "{}", p.bbox.x);
        assert!((p.bbox.y - 1.5 / 2.0).abs() < 1e-9);
        assert!((p.bbox.w - 0.2).abs() < 1e-6 && (p.bbox.h - 0.2).abs() < 1e-6);
        assert!((p.distance - 60.0).abs() < 1e-4, "{}", p.distance);
        assert!((p.score - 0.5).abs() < 1e-9 && p.class == 0 && p.cell == [1, 2, 1]);
        let found = decode_image(&y, &head, 0, 0.4, 0.45);
        assert_eq!(found.len(), 1, "only one predictor passes 0.4");
        assert_eq!(found[0], p);
        // The baselines' priors.
        let no_prior = HeadConfig {
            distance_prior: DistancePrior::NoPrior,
            ..head.clone()
        };
        assert!((decode_one(&y, &no_prior, 0, 1, 2, 1).distance - 1.5).abs() < 1e-6);
        let box_mean = HeadConfig {
            distance_prior: DistancePrior::BoxMean(vec![7.0, 20.0]),
            ..head
        };
        assert!((decode_one(&y, &box_mean, 0, 1, 2, 1).distance - 30.0).abs() < 1e-4);
    }

    #[test]
    fn log_variances_follow_every_block_and_give_sigma_in_metres() {
        let plain = head(3);
        let head = HeadConfig {
            distance_uncertainty: true,
            box_3d: None,
            ..plain.clone()
        };
        assert_eq!(head.output_channels(), plain.output_channels() + 2);
        let mut y = output(&head, 0.0);
        set(&mut y, &head, [1, 2, 1], &[0.0, 0.0, 0.0, 0.0, 1.5f32.ln()]);
        // ts of predictor 1: channel 2 (6 + 3) + 1; ln 0.01 is a relative sigma of 0.1.
        let c = head.log_variance_channel(1).unwrap();
        assert_eq!(c, 19);
        y.data_mut()[c * 6 + 5] = 0.01f32.ln();
        let p = decode_one(&y, &head, 0, 1, 2, 1);
        assert!((p.distance - 60.0).abs() < 1e-4, "{}", p.distance);
        let sigma = p.distance_sigma.unwrap();
        assert!((sigma - 6.0).abs() < 1e-4, "{sigma}");
        // The other predictor's ts is 0: a sigma of one distance.
        let q = decode_one(&y, &head, 0, 1, 2, 0);
        assert!((q.distance_sigma.unwrap() - q.distance).abs() < 1e-9);
        // Without log-variances the same leading channels decode the same, with no sigma.
        let mut z = output(&plain, 0.0);
        z.data_mut()
            .copy_from_slice(&y.data()[..plain.output_channels() * 6]);
        let r = decode_one(&z, &plain, 0, 1, 2, 1);
        assert_eq!(r.distance_sigma, None);
        assert_eq!(
            Prediction {
                distance_sigma: None,
                ..p
            },
            r
        );
    }

    #[test]
    fn class_score_is_objectness_times_the_softmax_maximum() {
        let head = head(3);
        let mut y = output(&head, 0.0);
        set(
            &mut y,
            &head,
            [0, 0, 0],
            &[0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.5, 2.0, -1.0],
        );
        let p = decode_one(&y, &head, 0, 0, 0, 0);
        let sum = 0.5f64.exp() + 2f64.exp() + (-1f64).exp();
        let want = sigmoid(2.0) * 2f64.exp() / sum;
        assert_eq!(p.class, 1);
        assert!((p.score - want).abs() < 1e-6, "{} vs {want}", p.score);
    }

    fn prediction(cell: [usize; 3], x: f64, score: f64, class: usize) -> Prediction {
        Prediction {
            cell,
            bbox: CentreBox {
                x,
                y: 0.5,
                w: 0.2,
                h: 0.2,
            },
            distance: 10.0,
            distance_sigma: None,
            objectness: score,
            class,
            score,
            box_3d: None,
        }
    }

    #[test]
    fn nms_keeps_the_best_of_each_overlapping_same_class_group_in_any_input_order() {
        let input = vec![
            prediction([0, 0, 0], 0.50, 0.6, 0),
            prediction([0, 0, 1], 0.51, 0.9, 0), // suppresses the first: IoU ~0.9
            prediction([0, 1, 0], 0.52, 0.7, 1), // another class: kept
            prediction([0, 2, 0], 0.80, 0.5, 0), // apart: kept
            prediction([1, 2, 0], 0.80, 0.5, 0), // same score and box as the last: cell decides
        ];
        let mut want = input.clone();
        non_maximum_suppression(&mut want, 0.45);
        let cells: Vec<[usize; 3]> = want.iter().map(|p| p.cell).collect();
        assert_eq!(cells, [[0, 0, 1], [0, 1, 0], [0, 2, 0]]);
        for rotation in 1..input.len() {
            let mut shuffled = input.clone();
            shuffled.rotate_left(rotation);
            shuffled.swap(0, rotation % 2);
            non_maximum_suppression(&mut shuffled, 0.45);
            assert_eq!(shuffled, want, "rotation {rotation}");
        }
        // Nothing overlaps more than IoU 1: everything stays.
        let mut all = input.clone();
        non_maximum_suppression(&mut all, 1.0);
        assert_eq!(all.len(), input.len());
    }
}
