//! Decoding the head's output into boxes, distances and scores (METHOD.md §3), and
//! non-maximum suppression.

use super::ciou::CentreBox;
use super::{sigmoid, HeadConfig};
use crate::tensor::Tensor;

/// One decoded predictor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Grid row, column and predictor index.
    pub cell: [usize; 3],
    /// Box relative to the image (centre and size in [0, 1] units).
    pub bbox: CentreBox,
    /// Distance, metres.
    pub distance: f64,
    /// `sigmoid(to)`.
    pub objectness: f64,
    /// The most likely class (0 for a single class).
    pub class: usize,
    /// `objectness * P(class)`.
    pub score: f64,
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
    let objectness = sigmoid(t(5));
    let (class, p_class) = if params.score_channels() == 0 {
        (0, 1.0)
    } else {
        let logits: Vec<f64> = (0..params.score_channels()).map(|c| t(6 + c)).collect();
        let max = logits.iter().copied().fold(f64::MIN, f64::max);
        let sum: f64 = logits.iter().map(|l| (l - max).exp()).sum();
        let (best, &l) = logits
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("classes > 0");
        (best, (l - max).exp() / sum)
    };
    Prediction {
        cell: [i, j, p],
        bbox,
        distance,
        objectness,
        class,
        score: objectness * p_class,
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
    non_maximum_suppression(found, nms_iou)
}

/// Keeps the best-scoring of every group of same-class predictions whose boxes overlap by
/// more than `iou`.
pub fn non_maximum_suppression(mut predictions: Vec<Prediction>, iou: f64) -> Vec<Prediction> {
    predictions.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Prediction> = Vec::new();
    for p in predictions {
        if kept
            .iter()
            .all(|k| k.class != p.class || k.bbox.iou(&p.bbox) <= iou)
        {
            kept.push(p);
        }
    }
    kept
}
