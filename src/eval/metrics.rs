//! Depth metrics (METHOD.md §7, Zhu et al. ICCV 2019) and detection precision, recall and
//! average precision.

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

/// Precision, recall and average precision of scored detections.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectionMetrics {
    /// True positives at the operating threshold over detections kept there.
    pub precision: f64,
    /// True positives at the operating threshold over ground-truth objects.
    pub recall: f64,
    /// Area under the precision-recall curve over all scores (all-point interpolation, as
    /// PASCAL VOC since 2010 and KITTI's 40-point variant approximate).
    pub ap: f64,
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
    let mut curve: Vec<(f64, f64)> = Vec::with_capacity(scored.len());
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
        let recall = if objects > 0 {
            tp as f64 / objects as f64
        } else {
            0.0
        };
        curve.push((recall, tp as f64 / (tp + fp) as f64));
    }
    // All-point interpolation: precision made monotone from the right, integrated over recall.
    let mut ap = 0.0;
    let mut best = 0.0f64;
    let mut prev_recall = 0.0;
    let mut envelope: Vec<(f64, f64)> = curve
        .iter()
        .rev()
        .map(|&(r, p)| {
            best = best.max(p);
            (r, best)
        })
        .collect();
    envelope.reverse();
    for (r, p) in envelope {
        ap += (r - prev_recall) * p;
        prev_recall = r;
    }
    DetectionMetrics {
        precision: if kept_at > 0 {
            tp_at as f64 / kept_at as f64
        } else {
            0.0
        },
        recall: if objects > 0 {
            tp_at as f64 / objects as f64
        } else {
            0.0
        },
        ap,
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
    pub hi: f64,
    /// Objects in the bin.
    pub count: usize,
    /// Lateral error.
    pub x: AxisError,
    /// Depth error.
    pub z: AxisError,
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
        // PR points: (1/3, 1), (1/3, 1/2), (2/3, 2/3), (1, 3/4); envelope 1, 3/4, 3/4, 3/4.
        let want = 1.0 / 3.0 * 1.0 + 1.0 / 3.0 * 0.75 + 1.0 / 3.0 * 0.75;
        assert!((m.ap - want).abs() < 1e-12, "{}", m.ap);
        let perfect = detection_metrics(vec![(0.9, true), (0.8, true)], 2, 0.5);
        assert_eq!(
            (perfect.precision, perfect.recall, perfect.ap),
            (1.0, 1.0, 1.0)
        );
    }
}
