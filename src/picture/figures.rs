//! Figures of evaluation results, as PNG-ready images: x or z error against distance with
//! several methods on one plot, RMSE against frames per second, and bird's-eye views of
//! estimates against the truth side by side.

use image::{Rgb, RgbImage};

use crate::eval::evaluate::Estimate;
use crate::eval::metrics::BinErrors;
use crate::picture::draw::{self, MARKERS};
use crate::picture::plot::{lines, Chart, Scale, Series};
use crate::picture::text::{self, Style};
use crate::picture::visualize::{birds_eye, BevEstimate, Truth};

/// Distinct line colours, taken in turn.
pub const PALETTE: [Rgb<u8>; 8] = [
    Rgb([70, 120, 190]),
    Rgb([220, 90, 40]),
    Rgb([60, 160, 80]),
    Rgb([150, 80, 180]),
    Rgb([200, 60, 120]),
    Rgb([120, 120, 120]),
    Rgb([190, 160, 30]),
    Rgb([40, 170, 170]),
];

/// Which coordinate an error figure shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Lateral, metres.
    X,
    /// Depth, metres.
    Z,
}

/// How many times the largest error of one method may exceed another's before the error
/// figures switch to a logarithmic axis, so that the smaller curve is not a flat line at the
/// bottom.
pub const LOG_SCALE_RATIO: f64 = 4.0;

/// The y axis for curves whose largest values are `maxima`: logarithmic when one exceeds
/// another [`LOG_SCALE_RATIO`] times (only positive finite maxima count).
pub fn error_scale(maxima: impl IntoIterator<Item = f64>) -> Scale {
    let (lo, hi) = maxima
        .into_iter()
        .filter(|m| m.is_finite() && *m > 0.0)
        .fold((f64::MAX, 0.0f64), |(lo, hi), m| (lo.min(m), hi.max(m)));
    if hi > LOG_SCALE_RATIO * lo {
        Scale::Log
    } else {
        Scale::Linear
    }
}

/// Mean absolute error against true depth, one line per `(name, bins)` method, each bin's
/// point at its middle (the open last bin 5 m past its edge) with a bar from the first to the
/// third quartile of the absolute error; methods are offset a little along x so that their
/// bars stay apart, and empty bins break the line. The y axis is logarithmic (and says so)
/// when one method's errors dwarf another's ([`error_scale`]).
pub fn error_against_distance(
    title: &str,
    methods: &[(&str, &[BinErrors])],
    axis: Axis,
) -> RgbImage {
    let name = match axis {
        Axis::X => "x",
        Axis::Z => "z",
    };
    // Per method: its points and their quartile bars.
    type PointsAndBars = (Vec<(f64, f64)>, Vec<(f64, f64)>);
    let data: Vec<PointsAndBars> = methods
        .iter()
        .enumerate()
        .map(|(m, (_, bins))| {
            let offset = (m as f64 - (methods.len() as f64 - 1.0) / 2.0) * 0.6;
            bins.iter()
                .map(|b| {
                    let middle = if b.hi.is_finite() {
                        (b.lo + b.hi) / 2.0
                    } else {
                        b.lo + 5.0
                    };
                    let e = match axis {
                        Axis::X => b.x,
                        Axis::Z => b.z,
                    };
                    if b.count == 0 {
                        ((f64::NAN, f64::NAN), (f64::NAN, f64::NAN))
                    } else {
                        ((middle + offset, e.mean_abs), (e.q1_abs, e.q3_abs))
                    }
                })
                .unzip()
        })
        .collect();
    let y_scale = error_scale(data.iter().map(|(points, _)| {
        points
            .iter()
            .map(|p| p.1)
            .filter(|y| y.is_finite())
            .fold(f64::NAN, f64::max)
    }));
    let scale_note = match y_scale {
        Scale::Log => ", log scale",
        Scale::Linear => "",
    };
    let chart = Chart {
        width: 800,
        height: 480,
        y_scale,
        ..Chart::new(
            title,
            "true depth (m)",
            &format!("mean |{name} error| (m{scale_note}); bars: quartiles of |{name} error|"),
        )
    };
    let names = methods.iter().map(|(name, _)| *name);
    method_lines(&chart, names, &data, |line, bars| Series { bars, ..line })
}

/// One model variant's point on the RMSE against speed figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedPoint {
    /// Its number of anchors, written beside the point as `k=...`.
    pub k: usize,
    /// Frames per second.
    pub fps: f64,
    /// Depth RMSE, metres.
    pub rmse: f64,
}

/// RMSE against frames per second, one line and marker shape per `(name, points)` method (its
/// points joined in the given order, e.g. by k), each point labelled with its k.
pub fn rmse_against_fps(title: &str, methods: &[(&str, Vec<SpeedPoint>)]) -> RgbImage {
    let chart = Chart {
        width: 800,
        height: 480,
        ..Chart::new(title, "frames per second (batch 1)", "RMSE (m)")
    };
    // Per method: its points and their labels.
    type PointsAndLabels = (Vec<(f64, f64)>, Vec<String>);
    let data: Vec<PointsAndLabels> = methods
        .iter()
        .map(|(_, points)| {
            points
                .iter()
                .map(|p| ((p.fps, p.rmse), format!("k={}", p.k)))
                .unzip()
        })
        .collect();
    let names = methods.iter().map(|(name, _)| *name);
    method_lines(&chart, names, &data, |line, labels| Series {
        labels,
        ..line
    })
}

/// The line plot of one line per method: method `i`'s line, named by the `i`-th of `names`
/// and joining the points of `data[i]`, in the `i`-th colour of [`PALETTE`] and shape of
/// [`MARKERS`] (each list taken again from its start when it runs out), so that the methods
/// of every figure are told apart alike; `with` adds what else it shows from the rest of
/// `data[i]` (its bars, its point labels).
fn method_lines<'a, T>(
    chart: &Chart,
    names: impl IntoIterator<Item = &'a str>,
    data: &'a [(Vec<(f64, f64)>, T)],
    with: impl Fn(Series<'a>, &'a T) -> Series<'a>,
) -> RgbImage {
    let series: Vec<Series> = names
        .into_iter()
        .zip(data)
        .enumerate()
        .map(|(i, (name, (points, rest)))| {
            let color = PALETTE[i % PALETTE.len()];
            with(
                Series::new(name, points, color, MARKERS[i % MARKERS.len()]),
                rest,
            )
        })
        .collect();
    lines(chart, &series)
}

const PANEL_TITLE: Style = Style::bold(15.0);

/// Bird's-eye views of one image side by side, one per `(title, estimates)` method: every
/// estimate of `image` joined to its truth, within `half_width` metres across and `depth`
/// ahead.
pub fn birds_eye_panels(
    image: usize,
    methods: &[(&str, &[Estimate])],
    half_width: f64,
    depth: f64,
) -> RgbImage {
    let views: Vec<(&str, RgbImage)> = methods
        .iter()
        .map(|(title, estimates)| {
            let mine: Vec<&Estimate> = estimates.iter().filter(|e| e.image == image).collect();
            let est: Vec<BevEstimate> = mine
                .iter()
                .map(|e| BevEstimate {
                    position: [e.estimate[0], e.estimate[2]],
                    relative_sigma: e.relative_sigma,
                })
                .collect();
            let truth: Vec<[f64; 2]> = mine.iter().map(|e| [e.truth[0], e.truth[2]]).collect();
            let pairs: Vec<(usize, usize)> = (0..mine.len()).map(|i| (i, i)).collect();
            let truth = Truth {
                positions: &truth,
                pairs: &pairs,
            };
            (*title, birds_eye(&est, Some(truth), half_width, depth))
        })
        .collect();
    let (w, h) = views
        .first()
        .map_or((1, 1), |(_, v)| (v.width(), v.height()));
    let (_, title_h) = text::size("Ag", PANEL_TITLE);
    let title_band = title_h as u32 + 10;
    let mut out = RgbImage::from_pixel(
        (w + 4) * views.len().max(1) as u32,
        h + title_band,
        Rgb([255, 255, 255]),
    );
    for (i, (title, view)) in views.iter().enumerate() {
        let x = i as i64 * (w as i64 + 4);
        draw::paste(&mut out, view, x, title_band as i64);
        text::draw(&mut out, x + 6, 5, title, PANEL_TITLE, Rgb([30, 30, 30]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::{binned_errors, DISTANCE_BIN_EDGES};

    fn count(img: &RgbImage, color: Rgb<u8>) -> usize {
        img.pixels().filter(|p| **p == color).count()
    }

    #[test]
    fn error_figure_draws_every_method_and_survives_empty_bins() {
        let near: Vec<([f64; 3], [f64; 3])> = (0..40)
            .map(|i| {
                let z = 2.0 + i as f64;
                ([0.0, 1.0, z], [0.1, 1.0, z * 1.05])
            })
            .collect();
        let a = binned_errors(near.iter().copied(), &DISTANCE_BIN_EDGES);
        let b = binned_errors(
            near.iter().map(|(t, e)| (*t, [e[0], e[1], e[2] * 1.2])),
            &DISTANCE_BIN_EDGES,
        );
        assert_eq!(a[6].count, 0, "the 60-70 m bin is empty");
        for axis in [Axis::X, Axis::Z] {
            let img = error_against_distance("t", &[("a", &a), ("b", &b)], axis);
            assert!(count(&img, PALETTE[0]) > 100 && count(&img, PALETTE[1]) > 100);
        }
        let none = error_against_distance("t", &[], Axis::Z);
        assert_eq!(count(&none, PALETTE[0]), 0);
    }

    #[test]
    fn panels_show_each_method_side_by_side() {
        let e = |image, z: f64| Estimate {
            image,
            truth: [1.0, 1.0, z],
            estimate: [1.5, 1.0, z + 2.0],
            relative_sigma: Some(0.1),
        };
        let estimates = [e(0, 20.0), e(1, 30.0), e(0, 40.0)];
        let img = birds_eye_panels(0, &[("a", &estimates), ("b", &estimates[..1])], 20.0, 80.0);
        let single = birds_eye(&[], None, 20.0, 80.0);
        assert_eq!(img.width(), 2 * (single.width() + 4));
        assert!(img.height() > single.height() + 15 && img.height() < single.height() + 40);
    }

    #[test]
    fn rmse_figure_draws_points() {
        let img = rmse_against_fps(
            "t",
            &[
                (
                    "a",
                    vec![
                        SpeedPoint {
                            k: 3,
                            fps: 30.0,
                            rmse: 2.0,
                        },
                        SpeedPoint {
                            k: 5,
                            fps: 28.0,
                            rmse: 1.8,
                        },
                    ],
                ),
                (
                    "b",
                    vec![SpeedPoint {
                        k: 3,
                        fps: 29.0,
                        rmse: 3.0,
                    }],
                ),
            ],
        );
        assert!(count(&img, PALETTE[0]) > 50 && count(&img, PALETTE[1]) > 0);
    }
}
