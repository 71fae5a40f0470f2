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

/// One object's distance: true, predicted, and the predicted standard deviation (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceSample {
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
    fn no_sigmas_no_report_and_degenerate_sigmas_are_left_out() {
        assert_eq!(calibration(&[]), None);
        let bad = DistanceSample {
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
