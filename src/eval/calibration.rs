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

use image::RgbImage;

use super::run::{evaluate, EvalError, EvalOptions};
use crate::data::loader::Loader;
use crate::model::Model;
use crate::Threads;

use super::figures::PALETTE;
use super::metrics::DISTANCE_BIN_EDGES;
use crate::draw::Marker;
use crate::plot::{lines, Chart, Series};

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
/// `samples` become honest: `2 ln c` of [`interval_scale`] over the predictor's samples, or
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

/// What [`calibrate`] did: the calibration before and after, and the offsets it added.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibrated {
    /// Before, on the calibration frames.
    pub before: CalibrationReport,
    /// After, on the same frames (the frames it was fitted on).
    pub after: CalibrationReport,
    /// What each predictor's log-variance got ([`log_variance_offsets`]).
    pub offsets: Vec<f64>,
}

/// Why [`calibrate`] could not calibrate.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The model predicts no sigmas.
    #[error("the model predicts no distance sigmas (its head has distance_uncertainty=0)")]
    NoSigmas,
    /// No detection matched an object.
    #[error("no detection scoring at least {0} matched an object: nothing to calibrate on")]
    NoMatches(f64),
}

/// Makes `model`'s distance sigmas honest on the frames of `loader` (frames it was not
/// trained on, such as a validation split, as temperature scaling does for class scores):
/// evaluates it, adds [`log_variance_offsets`] of the detections scoring at least
/// `score_threshold` to its log-variances, and evaluates again. `progress` is told the
/// frames of each batch of both passes.
pub fn calibrate(
    model: &mut Model,
    threads: &Threads,
    loader: &Loader,
    score_threshold: f64,
    progress: &mut dyn FnMut(usize),
) -> Result<Calibrated, CalibrateError> {
    let head = model.config.head.clone().ok_or(EvalError::NotADetector)?;
    if !head.distance_uncertainty {
        return Err(CalibrateError::NoSigmas);
    }
    let options = EvalOptions {
        score_threshold,
        ..EvalOptions::default()
    };
    let first = evaluate(model, threads, loader, options.clone(), progress)?.report;
    let (Some(before), Some(offsets)) = (
        first.calibration,
        log_variance_offsets(&first.distance_samples, head.predictors()),
    ) else {
        return Err(CalibrateError::NoMatches(score_threshold));
    };
    if !model.shift_log_variances(&offsets) {
        return Err(CalibrateError::NoSigmas);
    }
    let after = evaluate(model, threads, loader, options, progress)?
        .report
        .calibration
        .ok_or(CalibrateError::NoMatches(score_threshold))?;
    Ok(Calibrated {
        before,
        after,
        offsets,
    })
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
