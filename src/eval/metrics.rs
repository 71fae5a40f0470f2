//! Depth metrics (docs/method.md §7, Zhu et al. ICCV 2019) and detection precision, recall and
//! average precision (all-point and KITTI's 40 recall points).

/// The depth metrics over a set of (truth, estimate) pairs.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthMetrics {
    /// Pairs evaluated.
    pub count: usize,
    /// Share with `max(d'/d, d/d') < 1.25`.
    pub delta1: f64,
    /// ... `< 1.25^2`.
    pub delta2: f64,
    /// ... `< 1.25^3`.
    pub delta3: f64,
    /// `mean(|d' - d| / d)`.
    pub abs_rel: f64,
    /// `mean((d' - d)^2 / d)`.
    pub sq_rel: f64,
    /// `sqrt(mean((d' - d)^2))`.
    pub rmse: f64,
    /// `sqrt(mean((ln d' - ln d)^2))`.
    pub rmse_log: f64,
}

/// The depth metrics of `(truth, estimate)` pairs; pairs with a non-positive value are not
/// counted (a log or ratio of them is undefined).
pub fn depth_metrics(pairs: impl IntoIterator<Item = (f64, f64)>) -> DepthMetrics {
    let mut m = DepthMetrics::default();
    let (mut sq, mut sq_log) = (0.0, 0.0);
    for (d, e) in pairs {
        if !(d > 0.0 && e > 0.0 && d.is_finite() && e.is_finite()) {
            continue;
        }
        m.count += 1;
        let ratio = (e / d).max(d / e);
        m.delta1 += (ratio < 1.25) as u8 as f64;
        m.delta2 += (ratio < 1.25f64.powi(2)) as u8 as f64;
        m.delta3 += (ratio < 1.25f64.powi(3)) as u8 as f64;
        m.abs_rel += (e - d).abs() / d;
        m.sq_rel += (e - d).powi(2) / d;
        sq += (e - d).powi(2);
        sq_log += (e.ln() - d.ln()).powi(2);
    }
    if m.count > 0 {
        let n = m.count as f64;
        m.delta1 /= n;
        m.delta2 /= n;
        m.delta3 /= n;
        m.abs_rel /= n;
        m.sq_rel /= n;
        m.rmse = (sq / n).sqrt();
        m.rmse_log = (sq_log / n).sqrt();
    }
    m
}

/// Recall points of KITTI's AP|R40 (Simonelli et al., ICCV 2019): 1/40, 2/40, ..., 1.
pub const R40_POINTS: usize = 40;

/// Precision, recall and average precision of scored detections, matched at one IoU.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectionMetrics {
    /// True positives at the operating threshold over detections kept there.
    pub precision: f64,
    /// True positives at the operating threshold over ground-truth objects.
    pub recall: f64,
    /// Area under the precision-recall curve over all scores, all-point interpolation
    /// (PASCAL VOC since 2010): the precision made monotone from the right, integrated over
    /// recall.
    pub ap_all_points: f64,
    /// KITTI's AP over 40 recall points: the mean over r in {1/40, 2/40, ..., 1} of the
    /// highest precision at a recall of at least r (0 where the recall is never reached).
    pub ap_r40: f64,
    /// Ground-truth objects.
    pub objects: usize,
}

/// Metrics from every detection's `(score, is_true_positive)` over all frames, the number of
/// ground-truth objects, and the operating threshold for precision and recall.
pub fn detection_metrics(
    mut scored: Vec<(f64, bool)>,
    objects: usize,
    threshold: f64,
) -> DetectionMetrics {
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0usize, 0usize);
    // (true positives, precision) after each detection, by falling score.
    let mut curve: Vec<(usize, f64)> = Vec::with_capacity(scored.len());
    let (mut tp_at, mut kept_at) = (0usize, 0usize);
    for &(score, hit) in &scored {
        if hit {
            tp += 1;
        } else {
            fp += 1;
        }
        if score >= threshold {
            tp_at = tp;
            kept_at = tp + fp;
        }
        curve.push((tp, tp as f64 / (tp + fp) as f64));
    }
    let ratio = |n: usize, d: usize| if d > 0 { n as f64 / d as f64 } else { 0.0 };
    // The envelope: at each point, the highest precision at this recall or beyond.
    let mut best = 0.0f64;
    let mut envelope: Vec<(usize, f64)> = curve
        .iter()
        .rev()
        .map(|&(tp, p)| {
            best = best.max(p);
            (tp, best)
        })
        .collect();
    envelope.reverse();
    let mut ap_all_points = 0.0;
    let mut prev_tp = 0;
    for &(tp, p) in &envelope {
        ap_all_points += ratio(tp - prev_tp, objects) * p;
        prev_tp = tp;
    }
    // The envelope's first point with recall tp / objects >= k / 40 (compared in integers)
    // carries the highest precision at that recall or beyond.
    let mut ap_r40 = 0.0;
    if objects > 0 {
        let mut at = 0;
        for k in 1..=R40_POINTS {
            while at < envelope.len() && envelope[at].0 * R40_POINTS < k * objects {
                at += 1;
            }
            if let Some(&(_, p)) = envelope.get(at) {
                ap_r40 += p;
            }
        }
        ap_r40 /= R40_POINTS as f64;
    }
    DetectionMetrics {
        precision: ratio(tp_at, kept_at),
        recall: ratio(tp_at, objects),
        ap_all_points,
        ap_r40,
        objects,
    }
}

/// Lower edges of the distance bins of error-against-distance tables (metres of true depth;
/// the last bin is open): 0-10, 10-20, ..., 70+.
pub const DISTANCE_BIN_EDGES: [f64; 8] = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0];

/// Statistics of the signed error `estimate - truth` along one axis.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AxisError {
    /// Mean absolute error, metres.
    pub mean_abs: f64,
    /// Mean signed error (bias), metres.
    pub mean: f64,
    /// Standard deviation of the signed error, metres.
    pub std: f64,
    /// First quartile of the absolute error, metres.
    pub q1_abs: f64,
    /// Median absolute error, metres.
    pub median_abs: f64,
    /// Third quartile of the absolute error, metres.
    pub q3_abs: f64,
}

/// The x and z errors of the objects whose true depth falls in `[lo, hi)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BinErrors {
    /// Lower edge, metres.
    pub lo: f64,
    /// Upper edge, metres (infinite for the last bin; `null` in JSON).
    #[serde(deserialize_with = "infinite_if_null")]
    pub hi: f64,
    /// Objects in the bin.
    pub count: usize,
    /// Lateral error.
    pub x: AxisError,
    /// Depth error.
    pub z: AxisError,
}

/// Reads a bin's upper edge back: JSON has no infinity, and serde_json writes it as `null`.
fn infinite_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let edge: Option<f64> = serde::Deserialize::deserialize(d)?;
    Ok(edge.unwrap_or(f64::INFINITY))
}

fn axis_error(errors: &[f64]) -> AxisError {
    if errors.is_empty() {
        return AxisError::default();
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    // Linear interpolation between order statistics (numpy's default).
    let quantile = |q: f64| {
        let at = q * (abs.len() - 1) as f64;
        let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
        abs[lo] + (abs[hi] - abs[lo]) * (at - lo as f64)
    };
    AxisError {
        mean_abs: abs.iter().sum::<f64>() / n,
        mean,
        std: (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt(),
        q1_abs: quantile(0.25),
        median_abs: quantile(0.5),
        q3_abs: quantile(0.75),
    }
}

/// x and z errors of `(true centre, estimated centre)` pairs in bins of true depth starting
/// at `edges` (ascending; the last bin is open); pairs below the first edge or with a
/// non-finite value are left out.
pub fn binned_errors(
    pairs: impl IntoIterator<Item = ([f64; 3], [f64; 3])>,
    edges: &[f64],
) -> Vec<BinErrors> {
    let mut errors: Vec<(Vec<f64>, Vec<f64>)> = vec![Default::default(); edges.len()];
    for (truth, estimate) in pairs {
        if !truth.iter().chain(&estimate).all(|v| v.is_finite()) {
            continue;
        }
        if let Some(bin) = edges.iter().rposition(|&lo| truth[2] >= lo) {
            errors[bin].0.push(estimate[0] - truth[0]);
            errors[bin].1.push(estimate[2] - truth[2]);
        }
    }
    errors
        .iter()
        .enumerate()
        .map(|(i, (x, z))| BinErrors {
            lo: edges[i],
            hi: edges.get(i + 1).copied().unwrap_or(f64::INFINITY),
            count: x.len(),
            x: axis_error(x),
            z: axis_error(z),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_metrics_by_hand() {
        let m = depth_metrics([(10.0, 11.0), (20.0, 30.0), (40.0, 40.0), (5.0, 0.0)]);
        assert_eq!(m.count, 3);
        assert!((m.delta1 - 2.0 / 3.0).abs() < 1e-12); // 1.1 and 1.0 pass, 1.5 fails
        assert!((m.delta2 - 1.0).abs() < 1e-12);
        assert!((m.abs_rel - (0.1 + 0.5 + 0.0) / 3.0).abs() < 1e-12);
        assert!((m.sq_rel - (0.1 + 5.0) / 3.0).abs() < 1e-12);
        assert!((m.rmse - ((1.0 + 100.0) / 3.0f64).sqrt()).abs() < 1e-12);
        let want_log = (((1.1f64).ln().powi(2) + 1.5f64.ln().powi(2)) / 3.0).sqrt();
        assert!((m.rmse_log - want_log).abs() < 1e-12);
        assert_eq!(depth_metrics([]).count, 0);
    }

    #[test]
    fn binned_errors_by_hand() {
        let at = |x: f64, z: f64| [x, 1.0, z];
        let bins = binned_errors(
            [
                (at(0.0, 5.0), at(1.0, 6.0)),   // 0-10: x +1, z +1
                (at(0.0, 9.0), at(-1.0, 6.0)),  // 0-10: x -1, z -3
                (at(2.0, 15.0), at(2.0, 15.5)), // 10-20
                (at(0.0, 85.0), at(0.0, 70.0)), // 20+ (open)
                (at(0.0, -1.0), at(0.0, 1.0)),  // below the first edge: left out
                (at(0.0, 12.0), at(f64::NAN, 1.0)),
            ],
            &[0.0, 10.0, 20.0],
        );
        assert_eq!(bins.len(), 3);
        assert_eq!(bins.iter().map(|b| b.count).collect::<Vec<_>>(), [2, 1, 1]);
        assert_eq!(
            (bins[0].lo, bins[0].hi, bins[2].hi),
            (0.0, 10.0, f64::INFINITY)
        );
        assert_eq!(
            bins[0].x,
            AxisError {
                mean_abs: 1.0,
                mean: 0.0,
                std: 1.0,
                q1_abs: 1.0,
                median_abs: 1.0,
                q3_abs: 1.0
            }
        );
        // |z errors| 1 and 3: quartiles 1.5, 2, 2.5.
        assert_eq!(
            bins[0].z,
            AxisError {
                mean_abs: 2.0,
                mean: -1.0,
                std: 2.0,
                q1_abs: 1.5,
                median_abs: 2.0,
                q3_abs: 2.5
            }
        );
        assert_eq!(bins[1].z.mean, 0.5);
        assert_eq!(bins[2].z.mean_abs, 15.0);
    }

    #[test]
    fn detection_metrics_by_hand() {
        // 3 objects; detections by score: hit, miss, hit, (below threshold) hit.
        let m = detection_metrics(
            vec![(0.9, true), (0.8, false), (0.7, true), (0.2, true)],
            3,
            0.5,
        );
        assert!((m.precision - 2.0 / 3.0).abs() < 1e-12 && (m.recall - 2.0 / 3.0).abs() < 1e-12);
        // PR points (recall, precision): (1/3, 1), (1/3, 1/2), (2/3, 2/3), (1, 3/4); the
        // envelope (best precision at that recall or beyond) 1, 3/4, 3/4, 3/4.
        // All points: 1/3 * 1 + 1/3 * 3/4 + 1/3 * 3/4 = 5/6.
        // R40: r = 1/40 .. 13/40 (<= 1/3) see 1, r = 14/40 .. 40/40 see 3/4:
        // (13 * 1 + 27 * 3/4) / 40 = 33.25 / 40 = 0.83125.
        assert!((m.ap_all_points - 5.0 / 6.0).abs() < 1e-12, "{m:?}");
        assert!((m.ap_r40 - 0.83125).abs() < 1e-12, "{m:?}");
        let perfect = detection_metrics(vec![(0.9, true), (0.8, true)], 2, 0.5);
        assert_eq!(
            (
                perfect.precision,
                perfect.recall,
                perfect.ap_all_points,
                perfect.ap_r40
            ),
            (1.0, 1.0, 1.0, 1.0)
        );
    }

    #[test]
    fn ap_r40_counts_unreached_recall_as_zero() {
        // 3 objects, recall stops at 2/3: PR points (1/3, 1), (1/3, 1/2), (2/3, 2/3).
        // All points: 1/3 * 1 + 1/3 * 2/3 = 5/9 = 0.5556.
        // R40: r = 1/40 .. 13/40 see 1; r = 14/40 .. 26/40 (<= 2/3) see 2/3; r = 27/40 .. 1
        // are never reached, 0: (13 + 13 * 2/3) / 40 = 0.541667.
        let m = detection_metrics(vec![(0.9, true), (0.8, false), (0.6, true)], 3, 0.5);
        assert!((m.ap_all_points - 5.0 / 9.0).abs() < 1e-12, "{m:?}");
        assert!(
            (m.ap_r40 - (13.0 + 13.0 * 2.0 / 3.0) / 40.0).abs() < 1e-12,
            "{m:?}"
        );
        // A recall of exactly k/40 reaches the point k/40: 40 objects, the first found at
        // precision 1, then nothing but false positives; only r = 1/40 scores.
        let mut scored = vec![(1.0, true)];
        scored.extend((0..5).map(|i| (0.5 - 0.01 * i as f64, false)));
        let m = detection_metrics(scored, 40, 0.5);
        assert!((m.ap_r40 - 1.0 / 40.0).abs() < 1e-12, "{m:?}");
        // No objects, or no detections: 0.
        assert_eq!(detection_metrics(vec![(0.9, false)], 0, 0.5).ap_r40, 0.0);
        assert_eq!(detection_metrics(vec![], 3, 0.5).ap_r40, 0.0);
    }
}
