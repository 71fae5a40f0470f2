//! The report files of an evaluation: markdown tables, CSV rows, the JSON document
//! (`anchordist.metrics/2`), the error-against-distance figures and, for a model that
//! predicts distance sigmas, their calibration table and reliability diagram.

use std::path::{Path, PathBuf};

use super::calibration::{
    reliability_diagram, score_reliability_diagram, CalibrationReport, ScoreCalibration, ONE_SIGMA,
    TWO_SIGMA,
};
use super::evaluate::{baselines, EvalReport, LevelReport};
use super::metrics::{BinErrors, DepthMetrics};
use crate::files::{write_atomic, write_png_atomic};
use crate::picture::figures::{error_against_distance, Axis};

/// A report file or folder that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{action} {}: {error}", path.display())]
pub struct ReportError {
    /// What was being done (`creating`, `writing`).
    pub action: &'static str,
    /// The file or folder.
    pub path: PathBuf,
    /// The system's error.
    pub error: std::io::Error,
}

impl ReportError {
    /// The error of `action` on `path`, for `map_err`.
    fn at(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> ReportError {
        let path = path.to_path_buf();
        move |error| ReportError {
            action,
            path,
            error,
        }
    }
}

/// The metrics of every protocol and baseline as markdown: the model under the association
/// protocol and the detection protocol per difficulty (precision and recall at the score
/// threshold; AP all-point and over 40 recall points, each with its matching IoU), and the
/// baselines on the association protocol's objects; `fps` fills the model's FPS column.
pub fn metrics_table(r: &EvalReport, fps: Option<f64>) -> String {
    let mut s = format!("| protocol | objects | FPS | delta1 | delta2 | delta3 | AbsRel | SqRel | RMSE (m) | RMSE_log | precision (score >= {0}) | recall (score >= {0}) | AP all points, IoU 0.5 | AP R40, IoU 0.5 | AP R40, IoU 0.7 |\n", r.score_threshold);
    s += "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let fps = fps.map_or("-".to_string(), |f| format!("{f:.1}"));
    let depth = |m: &DepthMetrics| {
        format!(
            "{} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.3}",
            m.count, m.delta1, m.delta2, m.delta3, m.abs_rel, m.sq_rel, m.rmse, m.rmse_log
        )
    };
    let (a, count_fps) = (&r.association, fps.as_str());
    let mut row = |name: &str, m: &DepthMetrics, fps: &str, det: Option<&LevelReport>| {
        let d = depth(m);
        let (count, rest) = d.split_once(" | ").expect("formatted above");
        let count = det.map_or(count.to_string(), |d| d.objects.to_string());
        let det = det.map_or("- | - | - | - | -".to_string(), |d| {
            format!(
                "{:.3} | {:.3} | {:.3} | {:.3} | {:.3}",
                d.precision, d.recall, d.ap_all_points_iou50, d.ap_r40_iou50, d.ap_r40_iou70
            )
        });
        s += &format!("| {name} | {count} | {fps} | {rest} | {det} |\n");
    };
    row("association", a, count_fps, None);
    for level in ["easy", "moderate", "hard"] {
        if let Some(d) = r.detection.get(level) {
            row(&format!("detection, {level}"), &d.depth, count_fps, Some(d));
        }
    }
    for (key, label) in baselines() {
        if let Some(m) = r.baselines.get(key) {
            row(label, m, "-", None);
        }
    }
    s
}

fn bins_of(r: &EvalReport) -> Vec<(&'static str, &[BinErrors])> {
    std::iter::once(("model", "model (association)"))
        .chain(baselines())
        .filter_map(|(key, label)| r.bins.get(key).map(|b| (label, b.as_slice())))
        .collect()
}

/// A distance bin's column name: `LO-HI m`, or `LO+ m` for the last, open one.
pub(crate) fn bin_name(b: &BinErrors) -> String {
    if b.hi.is_finite() {
        format!("{:.0}-{:.0} m", b.lo, b.hi)
    } else {
        format!("{:.0}+ m", b.lo)
    }
}

/// Mean absolute x and z errors (and the spread of the signed error) in distance bins, a
/// column pair per method.
pub fn bins_table(r: &EvalReport) -> String {
    let methods = bins_of(r);
    let Some((_, first)) = methods.first() else {
        return String::new();
    };
    let mut s = String::from("| true depth | objects |");
    for (label, _) in &methods {
        s += &format!(" {label}: x error (m) | z error (m) |");
    }
    s += "\n|---|---|";
    s += &"---|---|".repeat(methods.len());
    s += "\n";
    for (i, bin) in first.iter().enumerate() {
        s += &format!("| {} | {} |", bin_name(bin), bin.count);
        for (_, bins) in &methods {
            let b = &bins[i];
            s += &format!(
                " {:.2} ± {:.2} | {:.2} ± {:.2} |",
                b.x.mean_abs, b.x.std, b.z.mean_abs, b.z.std
            );
        }
        s += "\n";
    }
    s
}

/// The calibration of the predicted sigmas as markdown: the shares within one and two sigma
/// overall and per bin of true distance, and the expected normalised calibration error.
pub fn calibration_table(c: &CalibrationReport) -> String {
    let mut s = format!(
        "Distance sigma calibration (detections scoring at least the threshold, matched at IoU 0.5): {} objects, {:.1}% within 1 sigma \
         ({:.1}% if calibrated), {:.1}% within 2 sigma ({:.1}%), ENCE {:.3} over {} sigma bins.\n\n",
        c.objects,
        100.0 * c.within_1_sigma,
        100.0 * ONE_SIGMA,
        100.0 * c.within_2_sigma,
        100.0 * TWO_SIGMA,
        c.ence,
        c.sigma_bins.len()
    );
    s += "| true distance | objects | within 1 sigma | within 2 sigma |\n|---|---|---|---|\n";
    for b in c.distance_bins.iter().filter(|b| b.objects > 0) {
        let name = if b.hi.is_finite() {
            format!("{:.0}-{:.0} m", b.lo, b.hi)
        } else {
            format!("{:.0}+ m", b.lo)
        };
        s += &format!(
            "| {name} | {} | {:.1}% | {:.1}% |\n",
            b.objects,
            100.0 * b.within_1_sigma,
            100.0 * b.within_2_sigma
        );
    }
    s
}

/// The calibration of the detection scores as markdown: the expected calibration error and
/// each score bin's precision.
pub fn score_calibration_table(c: &ScoreCalibration) -> String {
    let mut s = format!(
        "Score calibration ({} detections scoring above 0.01, matched at IoU 0.5): expected \
         calibration error {:.3}.\n\n| score | detections | mean score | precision |\n|---|---|---|---|\n",
        c.detections, c.ece
    );
    for b in c.bins.iter().filter(|b| b.detections > 0) {
        s += &format!(
            "| {:.1}-{:.1} | {} | {:.3} | {:.3} |\n",
            b.lo,
            b.lo + 1.0 / c.bins.len() as f64,
            b.detections,
            b.mean_score,
            b.precision
        );
    }
    s
}

/// Writes `metrics.md` (the tables), `metrics.csv` (a row per protocol and baseline),
/// `bins.csv` (a row per method and distance bin), `metrics.json`, the error-against-
/// distance figures `x_error.png` and `z_error.png` (model and baselines), and with sigmas
/// the reliability diagram `calibration.png`, and the scores' `score_calibration.png`, into
/// `out`.
pub fn write_report(out: &Path, r: &EvalReport, fps: Option<f64>) -> Result<(), ReportError> {
    std::fs::create_dir_all(out).map_err(ReportError::at("creating", out))?;
    let mut csv = String::from(
        "method,protocol,level,objects,delta1,delta2,delta3,abs_rel,sq_rel,rmse,rmse_log,precision,recall,ap_all_points_iou50,ap_r40_iou50,ap_r40_iou70\n",
    );
    let depth = |m: &DepthMetrics| {
        format!(
            "{},{},{},{},{},{},{}",
            m.delta1, m.delta2, m.delta3, m.abs_rel, m.sq_rel, m.rmse, m.rmse_log
        )
    };
    let a = &r.association;
    csv += &format!("model,association,,{},{},,,,,\n", a.count, depth(a));
    for (level, d) in &r.detection {
        csv += &format!(
            "model,detection,{level},{},{},{},{},{},{},{}\n",
            d.objects,
            depth(&d.depth),
            d.precision,
            d.recall,
            d.ap_all_points_iou50,
            d.ap_r40_iou50,
            d.ap_r40_iou70
        );
    }
    for (key, m) in &r.baselines {
        csv += &format!("{key},association,,{},{},,,,,\n", m.count, depth(m));
    }
    let mut bins =
        String::from("method,lo_m,hi_m,objects,x_mean_abs,x_mean,x_std,z_mean_abs,z_mean,z_std\n");
    for (method, list) in &r.bins {
        for b in list {
            let hi = if b.hi.is_finite() {
                b.hi.to_string()
            } else {
                String::new()
            };
            bins += &format!(
                "{method},{},{hi},{},{},{},{},{},{},{}\n",
                b.lo, b.count, b.x.mean_abs, b.x.mean, b.x.std, b.z.mean_abs, b.z.mean, b.z.std
            );
        }
    }
    let methods = bins_of(r);
    for (axis, name) in [(Axis::X, "x"), (Axis::Z, "z")] {
        let figure = error_against_distance(
            &format!("{name} error against distance, {} images", r.images),
            &methods,
            axis,
        );
        let path = out.join(format!("{name}_error.png"));
        write_png_atomic(&path, &figure).map_err(ReportError::at("writing", &path))?;
    }
    let mut markdown = metrics_table(r, fps) + "\n" + &bins_table(r);
    if let Some(c) = &r.calibration {
        markdown += &format!("\n{}", calibration_table(c));
        let figure = reliability_diagram(&format!("{} images", r.images), c);
        let path = out.join("calibration.png");
        write_png_atomic(&path, &figure).map_err(ReportError::at("writing", &path))?;
    }
    if let Some(c) = &r.score_calibration {
        markdown += &format!("\n{}", score_calibration_table(c));
        let figure = score_reliability_diagram(&format!("{} images", r.images), c);
        let path = out.join("score_calibration.png");
        write_png_atomic(&path, &figure).map_err(ReportError::at("writing", &path))?;
    }
    let json = serde_json::to_string_pretty(&r.to_json(fps))
        .map_err(|e| ReportError::at("writing", &out.join("metrics.json"))(e.into()))?
        + "\n";
    for (name, text) in [
        ("metrics.md", markdown),
        ("metrics.csv", csv),
        ("bins.csv", bins),
        ("metrics.json", json),
    ] {
        let path = out.join(name);
        write_atomic(&path, text.as_bytes()).map_err(ReportError::at("writing", &path))?;
    }
    Ok(())
}
