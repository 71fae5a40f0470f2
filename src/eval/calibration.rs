//! Calibration of the predicted distance uncertainty: whether a model's sigma is honest.
//!
//! For a Gaussian error, the true distance lies within one predicted sigma of the estimate
//! 68.27% of the time and within two 95.45%; [`calibration`] reports both shares overall and
//! per bin of true distance. It also bins the objects by their predicted sigma (equal counts)
//! and compares each bin's root mean variance (RMV, the sigma the model claims) with the
//! root mean squared error it makes: the expected normalised calibration error is the mean of
//! `|RMV - RMSE| / RMV` over the bins (Levi et al., "Evaluating and calibrating uncertainty
//! prediction in regression tasks", 2022), 0 for a calibrated model; the bins are the points
//! of the reliability diagram ([`reliability_diagram`]).
//!
//! Detection scores are calibrated when a detection of score s is a true one with probability
//! s: [`score_calibration`] bins the detections by score and compares each bin's precision with
//! its mean score (the expected calibration error of classifiers, Guo et al. 2017), and
//! [`calibrate`] can fit a scale and shift to the objectness logits (Platt scaling).

use image::RgbImage;

use super::evaluate::AP_MIN_SCORE;
use super::run::{evaluate, EvalError, EvalOptions};
use crate::data::loader::Loader;
use crate::model::Model;
use crate::Threads;

use super::metrics::DISTANCE_BIN_EDGES;
use crate::picture::draw::Marker;
use crate::picture::figures::PALETTE;
use crate::picture::plot::{lines, Chart, Series};

/// The share of a Gaussian within one standard deviation of its mean.
pub const ONE_SIGMA: f64 = 0.682_689_492_137_085_9;

/// The share of a Gaussian within two standard deviations of its mean.
pub const TWO_SIGMA: f64 = 0.954_499_736_103_641_6;

/// Bins of predicted sigma for the expected normalised calibration error.
pub const SIGMA_BINS: usize = 10;

/// Detections of one predictor below which [`log_variance_offsets`] gives it the offset of
/// all predictors together rather than its own.
pub const MIN_PREDICTOR_SAMPLES: usize = 30;

/// One object's distance: true, predicted, and the predicted standard deviation (metres), and
/// the predictor that gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceSample {
    /// The predictor's index in its cell.
    pub predictor: usize,
    /// The true distance.
    pub truth: f64,
    /// The predicted distance.
    pub predicted: f64,
    /// The predicted standard deviation.
    pub sigma: f64,
}

impl DistanceSample {
    /// The error in predicted standard deviations.
    fn z(&self) -> f64 {
        (self.truth - self.predicted) / self.sigma
    }
}

/// The shares within one and two sigma of the objects of one bin of true distance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CoverageBin {
    /// Lower edge, metres.
    pub lo: f64,
    /// Upper edge, metres (`null` in JSON for the open last bin).
    pub hi: f64,
    /// Objects whose true distance is in the bin.
    pub objects: usize,
    /// Their share within one sigma.
    pub within_1_sigma: f64,
    /// Their share within two sigma.
    pub within_2_sigma: f64,
}

/// One bin of objects of similar predicted sigma.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SigmaBin {
    /// Objects in the bin.
    pub objects: usize,
    /// The root mean predicted variance, metres.
    pub rmv: f64,
    /// The root mean squared distance error, metres.
    pub rmse: f64,
}

/// How honest the predicted sigmas are (see the module documentation).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CalibrationReport {
    /// Objects with a predicted sigma.
    pub objects: usize,
    /// The share of true distances within one sigma ([`ONE_SIGMA`] if calibrated).
    pub within_1_sigma: f64,
    /// The share within two sigma ([`TWO_SIGMA`] if calibrated).
    pub within_2_sigma: f64,
    /// The expected normalised calibration error over [`SIGMA_BINS`] bins of predicted sigma.
    pub ence: f64,
    /// The same shares per bin of true distance ([`DISTANCE_BIN_EDGES`]).
    pub distance_bins: Vec<CoverageBin>,
    /// The bins of predicted sigma, smallest first.
    pub sigma_bins: Vec<SigmaBin>,
}

fn shares(samples: &[DistanceSample]) -> (f64, f64) {
    let n = samples.len().max(1) as f64;
    let within = |k: f64| samples.iter().filter(|s| s.z().abs() <= k).count() as f64 / n;
    (within(1.0), within(2.0))
}

/// The calibration of `samples`; `None` when there are none (a model without sigmas).
/// Samples whose sigma is not a positive finite number are left out.
pub fn calibration(samples: &[DistanceSample]) -> Option<CalibrationReport> {
    let mut samples: Vec<DistanceSample> = samples
        .iter()
        .copied()
        .filter(|s| s.sigma > 0.0 && s.sigma.is_finite())
        .collect();
    if samples.is_empty() {
        return None;
    }
    let (within_1_sigma, within_2_sigma) = shares(&samples);
    let distance_bins = DISTANCE_BIN_EDGES
        .iter()
        .enumerate()
        .map(|(b, &lo)| {
            let hi = DISTANCE_BIN_EDGES
                .get(b + 1)
                .copied()
                .unwrap_or(f64::INFINITY);
            let inside: Vec<DistanceSample> = samples
                .iter()
                .copied()
                .filter(|s| s.truth >= lo && s.truth < hi)
                .collect();
            let (one, two) = shares(&inside);
            CoverageBin {
                lo,
                hi,
                objects: inside.len(),
                within_1_sigma: one,
                within_2_sigma: two,
            }
        })
        .collect();
    samples.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
    let n = samples.len();
    let sigma_bins: Vec<SigmaBin> = (0..SIGMA_BINS.min(n))
        .map(|b| {
            let bin = &samples[b * n / SIGMA_BINS.min(n)..(b + 1) * n / SIGMA_BINS.min(n)];
            let mean = |f: &dyn Fn(&DistanceSample) -> f64| {
                bin.iter().map(f).sum::<f64>() / bin.len() as f64
            };
            SigmaBin {
                objects: bin.len(),
                rmv: mean(&|s| s.sigma * s.sigma).sqrt(),
                rmse: mean(&|s| (s.predicted - s.truth).powi(2)).sqrt(),
            }
        })
        .collect();
    let ence = sigma_bins
        .iter()
        .map(|b| (b.rmv - b.rmse).abs() / b.rmv)
        .sum::<f64>()
        / sigma_bins.len() as f64;
    Some(CalibrationReport {
        objects: n,
        within_1_sigma,
        within_2_sigma,
        ence,
        distance_bins,
        sigma_bins,
    })
}

/// The sigma scales [`interval_scale`] tries: 2^(i/100) for i in -400..=400, from 1/16 to 16.
const SCALE_STEPS: i32 = 400;

/// The factor c by which `samples`' sigmas are multiplied so that their one- and two-sigma
/// intervals hold as many true distances as a Gaussian's do: the c of the grid 2^(i/100),
/// from 1/16 to 16, least in `(share within c - 68.27%)^2 + (share within 2c - 95.45%)^2`
/// of the errors |z| in predicted sigmas (the first of equals). The likelihood's own scale,
/// `sqrt(mean z^2)`, is pulled up by the few large errors of a distribution with heavier
/// tails than a Gaussian's (occluded or mismatched cars), and then claims too wide an
/// interval for most objects; fitting both intervals is what a tracker that gates on them
/// needs.
fn interval_scale(samples: &[&DistanceSample]) -> f64 {
    let mut errors: Vec<f64> = samples.iter().map(|s| s.z().abs()).collect();
    errors.sort_by(f64::total_cmp);
    let n = errors.len().max(1) as f64;
    let within = |bound: f64| errors.partition_point(|&e| e <= bound) as f64 / n;
    let miss = |c: f64| (within(c) - ONE_SIGMA).powi(2) + (within(2.0 * c) - TWO_SIGMA).powi(2);
    (-SCALE_STEPS..=SCALE_STEPS)
        .map(|i| 2f64.powf(i as f64 / 100.0))
        .fold((f64::MAX, 1.0), |(best, at), c| {
            let m = miss(c);
            if m < best {
                (m, c)
            } else {
                (best, at)
            }
        })
        .1
}

/// What to add to each of `predictors` predictors' log-variances so that the sigmas of
/// `samples` become honest: `2 ln c` of the interval scale (the factor c by which the sigmas
/// are multiplied so that their one- and two-sigma intervals hold as many errors as a
/// Gaussian's) over the predictor's samples, or
/// over all samples for a predictor with fewer than [`MIN_PREDICTOR_SAMPLES`]. Each
/// predictor covers a range of distances, so one offset each corrects a spread that grows
/// with distance faster or slower than the network learnt. `None` without usable samples.
pub fn log_variance_offsets(samples: &[DistanceSample], predictors: usize) -> Option<Vec<f64>> {
    let usable: Vec<&DistanceSample> = samples
        .iter()
        .filter(|s| s.sigma > 0.0 && s.sigma.is_finite())
        .collect();
    let offset = |of: &[&DistanceSample]| 2.0 * interval_scale(of).ln();
    if usable.is_empty() {
        return None;
    }
    let all = offset(&usable);
    Some(
        (0..predictors)
            .map(|p| {
                let mine: Vec<&DistanceSample> = usable
                    .iter()
                    .copied()
                    .filter(|s| s.predictor == p)
                    .collect();
                if mine.len() >= MIN_PREDICTOR_SAMPLES {
                    offset(&mine)
                } else {
                    all
                }
            })
            .collect(),
    )
}

/// Bins of detection score, each a tenth of [0, 1], for [`score_calibration`].
pub const SCORE_BINS: usize = 10;

/// The detections of one bin of score.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ScoreBin {
    /// Lower edge of the bin's scores.
    pub lo: f64,
    /// Detections in the bin.
    pub detections: usize,
    /// Their mean score (0 for an empty bin).
    pub mean_score: f64,
    /// The share of them that are true (0 for an empty bin).
    pub precision: f64,
}

/// How well detection scores say how likely a detection is true.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScoreCalibration {
    /// Detections counted.
    pub detections: usize,
    /// The expected calibration error: the mean over bins, weighted by their detections, of
    /// `|precision - mean score|`.
    pub ece: f64,
    /// The [`SCORE_BINS`] bins, lowest scores first.
    pub bins: Vec<ScoreBin>,
}

/// The calibration of `(score, true)` detections; `None` without any.
pub fn score_calibration(scored: &[(f64, bool)]) -> Option<ScoreCalibration> {
    if scored.is_empty() {
        return None;
    }
    let bins: Vec<ScoreBin> = (0..SCORE_BINS)
        .map(|b| {
            let lo = b as f64 / SCORE_BINS as f64;
            let inside: Vec<&(f64, bool)> = scored
                .iter()
                .filter(|(s, _)| ((s * SCORE_BINS as f64) as usize).min(SCORE_BINS - 1) == b)
                .collect();
            let n = inside.len().max(1) as f64;
            ScoreBin {
                lo,
                detections: inside.len(),
                mean_score: inside.iter().map(|(s, _)| s).sum::<f64>() / n,
                precision: inside.iter().filter(|(_, t)| *t).count() as f64 / n,
            }
        })
        .collect();
    let ece = bins
        .iter()
        .map(|b| b.detections as f64 * (b.precision - b.mean_score).abs())
        .sum::<f64>()
        / scored.len() as f64;
    Some(ScoreCalibration {
        detections: scored.len(),
        ece,
        bins,
    })
}

/// Newton steps of [`score_recalibration`]'s fit; it converges in a handful.
const PLATT_STEPS: usize = 50;

/// The `[a, b]` that make `sigmoid(a logit(s) + b)` of `(score, true)` detections most
/// likely (least binary cross-entropy; Platt 1999): a temperature `1 / a` and a shift, by
/// Newton's method from `[1, 0]`. A temperature alone (Guo et al. 2017) keeps the score 0.5
/// where it is; detectors' middle scores are the overconfident ones, which the shift moves.
/// `[1, 0]` without detections of both kinds.
pub fn score_recalibration(scored: &[(f64, bool)]) -> [f64; 2] {
    let logits: Vec<(f64, f64)> = scored
        .iter()
        .map(|&(s, t)| {
            let s = s.clamp(1e-7, 1.0 - 1e-7);
            ((s / (1.0 - s)).ln(), f64::from(u8::from(t)))
        })
        .collect();
    let positives = logits.iter().filter(|(_, t)| *t == 1.0).count();
    if positives == 0 || positives == logits.len() {
        return [1.0, 0.0];
    }
    let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
    let cross_entropy = |a: f64, b: f64| -> f64 {
        logits
            .iter()
            .map(|&(l, t)| {
                // -ln sigmoid(z) for a true detection, -ln(1 - sigmoid(z)) for a false one.
                let z = a * l + b;
                let x = if t == 1.0 { -z } else { z };
                x.max(0.0) + (-x.abs()).exp().ln_1p()
            })
            .sum()
    };
    let (mut a, mut b) = (1.0f64, 0.0f64);
    let mut current = cross_entropy(a, b);
    for _ in 0..PLATT_STEPS {
        // Gradient and Hessian of the cross-entropy in (a, b).
        let (mut ga, mut gb, mut haa, mut hab, mut hbb) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(l, t) in &logits {
            let p = sigmoid(a * l + b);
            let (r, w) = (p - t, p * (1.0 - p));
            ga += r * l;
            gb += r;
            haa += w * l * l;
            hab += w * l;
            hbb += w;
        }
        let det = haa * hbb - hab * hab;
        if det <= 1e-12 * haa * hbb {
            break;
        }
        let (da, db) = ((hbb * ga - hab * gb) / det, (haa * gb - hab * ga) / det);
        // Damped: halve the step until the cross-entropy falls.
        let mut step = 1.0;
        while step > 1e-6 && cross_entropy(a - step * da, b - step * db) > current {
            step /= 2.0;
        }
        let next = cross_entropy(a - step * da, b - step * db);
        if next > current {
            break;
        }
        (a, b) = (a - step * da, b - step * db);
        let converged = current - next < 1e-12 * current.max(1.0);
        current = next;
        if converged {
            break;
        }
    }
    if a.is_finite() && b.is_finite() && a > 0.0 {
        [a, b]
    } else {
        [1.0, 0.0]
    }
}

/// What [`calibrate`] did to the distance sigmas: before and after on the calibration frames
/// (after: on the frames it was fitted on), and the offsets it added.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaCalibrated {
    /// Before.
    pub before: CalibrationReport,
    /// After.
    pub after: CalibrationReport,
    /// What each predictor's log-variance got ([`log_variance_offsets`]).
    pub offsets: Vec<f64>,
}

/// What [`calibrate`] did to the detection scores.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoresCalibrated {
    /// Before.
    pub before: ScoreCalibration,
    /// After, on the same frames.
    pub after: ScoreCalibration,
    /// The objectness logits' scale and shift ([`score_recalibration`]).
    pub recalibration: [f64; 2],
}

/// What [`calibrate`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibrated {
    /// The distance sigmas, for a model that predicts them.
    pub sigmas: Option<SigmaCalibrated>,
    /// The scores, when asked for.
    pub scores: Option<ScoresCalibrated>,
}

/// Why [`calibrate`] could not calibrate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrateError {
    /// The evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Nothing to calibrate: no sigmas and no scores asked for.
    #[error(
        "the model predicts no distance sigmas (its head has distance_uncertainty=0) and the \
         scores were not asked for"
    )]
    NoSigmas,
    /// No detection matched an object.
    #[error("no detection scoring at least {0} matched an object: nothing to calibrate on")]
    NoMatches(f64),
}

/// Makes `model`'s distance sigmas honest on the frames of `loader` (frames it was not
/// trained on, such as a validation split): evaluates it, adds [`log_variance_offsets`] of the
/// detections scoring at least `score_threshold` to its log-variances, and, with `scores`,
/// maps its objectness logits by the [`score_recalibration`] of every detection counted for
/// AP (a monotone map: the ranking, and so AP, stays); then evaluates
/// again. The sigmas are fitted on the detections of the scores as they were. `progress` is
/// told the frames of each batch of both passes.
pub fn calibrate(
    model: &mut Model,
    threads: &Threads,
    loader: &Loader,
    score_threshold: f64,
    scores: bool,
    progress: &mut dyn FnMut(usize),
) -> Result<Calibrated, CalibrateError> {
    let head = model.config.head.clone().ok_or(EvalError::NotADetector)?;
    if !head.distance_uncertainty && !scores {
        return Err(CalibrateError::NoSigmas);
    }
    let options = EvalOptions {
        score_threshold,
        ..EvalOptions::default()
    };
    let first = evaluate(model, threads, loader, options.clone(), progress)?.report;
    let sigma_fit = if head.distance_uncertainty {
        let (Some(before), Some(offsets)) = (
            first.calibration.clone(),
            log_variance_offsets(&first.distance_samples, head.predictors()),
        ) else {
            return Err(CalibrateError::NoMatches(score_threshold));
        };
        model.shift_log_variances(&offsets);
        Some((before, offsets))
    } else {
        None
    };
    let score_fit = if scores {
        let before = first
            .score_calibration
            .clone()
            .ok_or(CalibrateError::NoMatches(AP_MIN_SCORE))?;
        let [scale, shift] = score_recalibration(&first.scored_detections);
        model.recalibrate_objectness(scale, shift);
        Some((before, [scale, shift]))
    } else {
        None
    };
    let second = evaluate(model, threads, loader, options, progress)?.report;
    let sigmas = match (sigma_fit, second.calibration) {
        (Some((before, offsets)), Some(after)) => Some(SigmaCalibrated {
            before,
            after,
            offsets,
        }),
        (Some(_), None) => return Err(CalibrateError::NoMatches(score_threshold)),
        _ => None,
    };
    let scores = match (score_fit, second.score_calibration) {
        (Some((before, recalibration)), Some(after)) => Some(ScoresCalibrated {
            before,
            after,
            recalibration,
        }),
        (Some(_), None) => return Err(CalibrateError::NoMatches(AP_MIN_SCORE)),
        _ => None,
    };
    Ok(Calibrated { sigmas, scores })
}

/// The reliability diagram of `scores`: each bin's precision against its mean score, beside
/// the diagonal of calibrated scores.
pub fn score_reliability_diagram(title: &str, scores: &ScoreCalibration) -> RgbImage {
    let points: Vec<(f64, f64)> = scores
        .bins
        .iter()
        .filter(|b| b.detections > 0)
        .map(|b| (b.mean_score, b.precision))
        .collect();
    let labels: Vec<String> = scores
        .bins
        .iter()
        .filter(|b| b.detections > 0)
        .map(|b| b.detections.to_string())
        .collect();
    let diagonal = [(0.0, 0.0), (1.0, 1.0)];
    let caption = format!(
        "{title}: {} detections, ECE {:.3}",
        scores.detections, scores.ece
    );
    let chart = Chart::new(
        &caption,
        "mean score of the bin",
        "precision of the bin (IoU 0.5)",
    );
    lines(
        &chart,
        &[
            Series::new("calibrated", &diagonal, PALETTE[5], Marker::Plus),
            Series {
                labels: &labels,
                ..Series::new("detections (per bin)", &points, PALETTE[1], Marker::Square)
            },
        ],
    )
}

/// The reliability diagram of `report`: each sigma bin's RMSE against its RMV (metres),
/// beside the diagonal of a calibrated model; points under the diagonal claim more spread
/// than the model has, points over it less.
pub fn reliability_diagram(title: &str, report: &CalibrationReport) -> RgbImage {
    let points: Vec<(f64, f64)> = report.sigma_bins.iter().map(|b| (b.rmv, b.rmse)).collect();
    let top = points
        .iter()
        .flat_map(|&(x, y)| [x, y])
        .fold(0.0f64, f64::max)
        .max(1e-3)
        * 1.05;
    let diagonal = [(0.0, 0.0), (top, top)];
    let labels: Vec<String> = report
        .sigma_bins
        .iter()
        .map(|b| format!("{}", b.objects))
        .collect();
    let caption = format!(
        "{title}: {:.1}% within 1 sigma, {:.1}% within 2, ENCE {:.3}",
        100.0 * report.within_1_sigma,
        100.0 * report.within_2_sigma,
        report.ence
    );
    let chart = Chart::new(
        &caption,
        "predicted sigma: root mean variance of the bin (m)",
        "observed error: RMSE of the bin (m)",
    );
    lines(
        &chart,
        &[
            Series::new("calibrated", &diagonal, PALETTE[5], Marker::Plus),
            Series {
                labels: &labels,
                ..Series::new(
                    "model (objects per bin)",
                    &points,
                    PALETTE[0],
                    Marker::Circle,
                )
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Objects whose errors are Gaussian with the stated sigma times `honesty`.
    fn samples(honesty: f64, n: usize) -> Vec<DistanceSample> {
        let mut rng = Rng::new(5);
        (0..n)
            .map(|_| {
                let truth = rng.range(2.0, 80.0);
                let sigma = 0.05 * truth * rng.range(0.5, 2.0);
                // Box-Muller.
                let (u, v) = (rng.range(1e-12, 1.0), rng.range(0.0, 1.0));
                let normal = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
                DistanceSample {
                    predictor: (truth / 20.0) as usize,
                    truth,
                    predicted: truth + honesty * sigma * normal,
                    sigma,
                }
            })
            .collect()
    }

    #[test]
    fn honest_sigmas_cover_as_a_gaussian_does_and_wrong_ones_do_not() {
        let honest = calibration(&samples(1.0, 20_000)).unwrap();
        assert!(
            (honest.within_1_sigma - ONE_SIGMA).abs() < 0.01,
            "{honest:?}"
        );
        assert!((honest.within_2_sigma - TWO_SIGMA).abs() < 0.006);
        assert!(honest.ence < 0.04, "{}", honest.ence);
        for bin in honest.distance_bins.iter().filter(|b| b.objects >= 1000) {
            assert!((bin.within_1_sigma - ONE_SIGMA).abs() < 0.04, "{bin:?}");
        }
        assert_eq!(honest.sigma_bins.len(), SIGMA_BINS);
        assert!(honest.sigma_bins.windows(2).all(|w| w[0].rmv <= w[1].rmv));
        // Sigmas half the true spread: too few within, an ENCE near 1.
        let overconfident = calibration(&samples(2.0, 20_000)).unwrap();
        assert!(overconfident.within_1_sigma < 0.45, "{overconfident:?}");
        assert!((overconfident.ence - 1.0).abs() < 0.1);
        // Twice the spread: too many within.
        let timid = calibration(&samples(0.5, 20_000)).unwrap();
        assert!(timid.within_1_sigma > 0.9 && (timid.ence - 0.5).abs() < 0.05);
    }

    #[test]
    fn offsets_make_each_predictors_sigmas_honest() {
        // Predictor 0 (under 20 m) claims half its spread, predictor 1 twice, the others are
        // honest; predictor 9 has no samples and takes the overall offset.
        let mut samples = samples(1.0, 20_000);
        for s in &mut samples {
            match s.predictor {
                0 => s.sigma /= 2.0,
                1 => s.sigma *= 2.0,
                _ => {}
            }
        }
        let offsets = log_variance_offsets(&samples, 10).unwrap();
        let all: Vec<&DistanceSample> = samples.iter().collect();
        assert_eq!(offsets[9], 2.0 * interval_scale(&all).ln());
        assert!((offsets[0] - 4f64.ln()).abs() < 0.1, "{offsets:?}");
        assert!((offsets[1] - 0.25f64.ln()).abs() < 0.1, "{offsets:?}");
        assert!(offsets[2].abs() < 0.1 && offsets[3].abs() < 0.1);
        let before = calibration(&samples).unwrap();
        for s in &mut samples {
            s.sigma *= (0.5 * offsets[s.predictor]).exp();
        }
        let after = calibration(&samples).unwrap();
        assert!(
            after.ence < 0.05 && before.ence > 0.2,
            "{before:?} {after:?}"
        );
        assert!((after.within_1_sigma - ONE_SIGMA).abs() < 0.01);
        assert_eq!(log_variance_offsets(&[], 3), None);
    }

    #[test]
    fn heavy_tails_get_honest_intervals_where_the_likelihoods_scale_is_too_wide() {
        // Laplace errors of scale b (sqrt(mean z^2) = sqrt(2) b) with sigma = b: the
        // likelihood's scale would cover 1 - e^-sqrt(2) = 76% within one sigma.
        let mut rng = Rng::new(9);
        let samples: Vec<DistanceSample> = (0..20_000)
            .map(|_| {
                let u = rng.range(-0.5, 0.5);
                let laplace = -u.signum() * (1.0 - 2.0 * u.abs()).max(1e-300).ln();
                DistanceSample {
                    predictor: 0,
                    truth: 30.0 + laplace,
                    predicted: 30.0,
                    sigma: 1.0,
                }
            })
            .collect();
        let c = interval_scale(&samples.iter().collect::<Vec<_>>());
        let likelihood = (samples.iter().map(|s| s.z().powi(2)).sum::<f64>() / 20_000.0).sqrt();
        assert!((likelihood - 2f64.sqrt()).abs() < 0.05, "{likelihood}");
        assert!(c < likelihood - 0.1, "{c} vs {likelihood}");
        let scaled = |c: f64| -> CalibrationReport {
            let samples: Vec<DistanceSample> = samples
                .iter()
                .map(|s| DistanceSample {
                    sigma: s.sigma * c,
                    ..*s
                })
                .collect();
            calibration(&samples).unwrap()
        };
        let miss = |r: &CalibrationReport| {
            (r.within_1_sigma - ONE_SIGMA).powi(2) + (r.within_2_sigma - TWO_SIGMA).powi(2)
        };
        // No one scale gives a Laplace both Gaussian shares; the fit misses both by less than
        // the likelihood's scale misses the one-sigma share.
        let (fitted, wide) = (scaled(c), scaled(likelihood));
        assert!(wide.within_1_sigma > ONE_SIGMA + 0.06, "{wide:?}");
        assert!(miss(&fitted) < miss(&wide) / 2.0, "{fitted:?} {wide:?}");
        assert!(
            (fitted.within_1_sigma - ONE_SIGMA).abs() < 0.03,
            "{fitted:?}"
        );
        assert!(
            (fitted.within_2_sigma - TWO_SIGMA).abs() < 0.05,
            "{fitted:?}"
        );
    }

    #[test]
    fn scores_recalibration_undoes_overconfidence_and_a_bias() {
        // Detections whose true chance is sigmoid(l / 2 - 1) but whose score is sigmoid(l).
        let mut rng = Rng::new(13);
        let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
        let scored: Vec<(f64, bool)> = (0..20_000)
            .map(|_| {
                let l = rng.range(-6.0, 6.0);
                (sigmoid(l), rng.uniform() < sigmoid(l / 2.0 - 1.0))
            })
            .collect();
        let before = score_calibration(&scored).unwrap();
        let [a, b] = score_recalibration(&scored);
        assert!((a - 0.5).abs() < 0.03 && (b + 1.0).abs() < 0.06, "{a} {b}");
        let after: Vec<(f64, bool)> = scored
            .iter()
            .map(|&(s, true_one)| (sigmoid(a * (s / (1.0 - s)).ln() + b), true_one))
            .collect();
        let after = score_calibration(&after).unwrap();
        assert!(
            before.ece > 0.1 && after.ece < 0.02,
            "{} -> {}",
            before.ece,
            after.ece
        );
        assert_eq!(after.bins.len(), SCORE_BINS);
        assert_eq!(
            after.bins.iter().map(|b| b.detections).sum::<usize>(),
            scored.len()
        );
        // Honest scores keep about [1, 0]; one kind only gives exactly [1, 0].
        let honest: Vec<(f64, bool)> = scored
            .iter()
            .map(|&(s, _)| (s, rng.uniform() < s))
            .collect();
        let [a, b] = score_recalibration(&honest);
        assert!((a - 1.0).abs() < 0.1 && b.abs() < 0.1, "{a} {b}");
        assert_eq!(score_recalibration(&[(0.9, true), (0.2, true)]), [1.0, 0.0]);
        assert_eq!(score_calibration(&[]), None);
    }

    #[test]
    fn no_sigmas_no_report_and_degenerate_sigmas_are_left_out() {
        assert_eq!(calibration(&[]), None);
        let bad = DistanceSample {
            predictor: 0,
            truth: 10.0,
            predicted: 11.0,
            sigma: 0.0,
        };
        assert_eq!(calibration(&[bad]), None);
        let one = DistanceSample { sigma: 2.0, ..bad };
        let report = calibration(&[bad, one]).unwrap();
        assert_eq!((report.objects, report.within_1_sigma), (1, 1.0));
        assert_eq!(report.sigma_bins.len(), 1);
        assert!(reliability_diagram("one object", &report).width() > 0);
    }
}
