//! The picture of a run, drawn from its metrics log: the training loss (smoothed) and the
//! validation loss against steps, beside the validation metrics (association delta1 and
//! AbsRel; detection precision, recall and AP, all-point and over 40 recall points at IoU
//! 0.5, for moderate cars). Rewritten at every
//! validation, so a run can be judged at a glance while it goes.

use image::{Rgb, RgbImage};

use crate::picture::draw::{Marker, MARKERS};
use crate::picture::plot::{lines, Chart, Series};

/// Training-loss points averaged together, at most, so that the curve shows the trend.
const SMOOTHING_POINTS: usize = 200;

/// The metrics a validation line of the log holds, in the order of the chart's series:
/// delta1, AbsRel, and for moderate cars precision, recall, all-point AP and AP over 40 recall
/// points (both at IoU 0.5).
fn validation_metrics(value: &serde_json::Value) -> [Option<f64>; 6] {
    let moderate = &value["detection"]["moderate"];
    // Logs written before AP was labelled hold `[detection, depth]` pairs whose `ap` is the
    // all-point AP at IoU 0.5.
    let (moderate, all_points) = match moderate.get(0) {
        Some(old) => (old, &old["ap"]),
        None => (moderate, &moderate["ap_all_points_iou50"]),
    };
    [
        value["delta1"].as_f64(),
        value["abs_rel"].as_f64(),
        moderate["precision"].as_f64(),
        moderate["recall"].as_f64(),
        all_points.as_f64(),
        moderate["ap_r40_iou50"].as_f64(),
    ]
}

/// The two charts side by side, from the text of a `metrics.jsonl`; lines that are not
/// metrics are passed over.
pub fn training_curves(log: &str) -> RgbImage {
    let mut train = Vec::new();
    let mut val_loss = Vec::new();
    let mut val: [Vec<(f64, f64)>; 6] = Default::default();
    for value in log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
    {
        let (Some(step), Some(loss)) = (value["step"].as_f64(), value["loss"].as_f64()) else {
            continue;
        };
        match value["kind"].as_str() {
            Some("step") => train.push((step, loss)),
            Some("val") => {
                val_loss.push((step, loss));
                for (series, m) in val.iter_mut().zip(validation_metrics(&value)) {
                    series.push((step, m.unwrap_or(f64::NAN)));
                }
            }
            _ => {}
        }
    }
    let window = train.len().div_ceil(SMOOTHING_POINTS).max(1);
    let smoothed: Vec<(f64, f64)> = train
        .chunks(window)
        .map(|c| {
            let n = c.len() as f64;
            (
                c.iter().map(|p| p.0).sum::<f64>() / n,
                c.iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect();
    let loss_name = format!("training (mean of {window} steps)");
    let losses = lines(
        &Chart::new("loss", "training step", "loss per image"),
        &[
            Series::new(&loss_name, &smoothed, Rgb([70, 120, 190]), Marker::Circle),
            Series::new("validation", &val_loss, Rgb([220, 90, 40]), Marker::Square),
        ],
    );
    let names = [
        "delta1 (association)",
        "AbsRel (association)",
        "precision (moderate)",
        "recall (moderate)",
        "AP all points, IoU 0.5 (moderate)",
        "AP R40, IoU 0.5 (moderate)",
    ];
    let colors = [
        Rgb([40, 160, 80]),
        Rgb([200, 60, 60]),
        Rgb([70, 120, 190]),
        Rgb([150, 90, 190]),
        Rgb([30, 30, 30]),
        Rgb([230, 150, 30]),
    ];
    let series: Vec<Series> = names
        .iter()
        .zip(&val)
        .zip(colors)
        .zip(MARKERS)
        .map(|(((name, points), color), marker)| Series::new(name, points, color, marker))
        .collect();
    let metrics = lines(
        &Chart::new(
            "validation",
            "training step",
            "fraction (AbsRel: relative error)",
        ),
        &series,
    );
    let mut out = RgbImage::from_pixel(
        losses.width() + metrics.width(),
        losses.height().max(metrics.height()),
        Rgb([255, 255, 255]),
    );
    image::imageops::replace(&mut out, &losses, 0, 0);
    image::imageops::replace(&mut out, &metrics, losses.width() as i64, 0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_lines_of_both_layouts_are_read() {
        let line = |text: &str| serde_json::from_str::<serde_json::Value>(text).unwrap();
        let labelled = line(
            r#"{"delta1": 0.9, "abs_rel": 0.1, "detection": {"moderate": {"precision": 0.5,
                "recall": 0.6, "ap_all_points_iou50": 0.55, "ap_r40_iou50": 0.54}}}"#,
        );
        assert_eq!(
            validation_metrics(&labelled),
            [0.9, 0.1, 0.5, 0.6, 0.55, 0.54].map(Some)
        );
        let pairs = line(
            r#"{"delta1": 0.9, "abs_rel": 0.1, "detection": {"moderate": [{"precision": 0.5,
                "recall": 0.6, "ap": 0.55}, {"delta1": 0.8}]}}"#,
        );
        assert_eq!(
            validation_metrics(&pairs),
            [Some(0.9), Some(0.1), Some(0.5), Some(0.6), Some(0.55), None]
        );
    }

    #[test]
    fn draws_both_charts_and_passes_over_lines_that_are_not_metrics() {
        let mut log = String::from("not json\n{\"kind\": \"step\"}\n");
        for step in 1..=450 {
            log += &format!(
                "{{\"kind\":\"step\",\"step\":{step},\"loss\":{}}}\n",
                100.0 / step as f64
            );
            if step % 150 == 0 {
                log += &format!(
                    "{{\"kind\":\"val\",\"step\":{step},\"loss\":2.0,\"delta1\":0.9,\"abs_rel\":0.1,\
                     \"detection\":{{\"moderate\":{{\"precision\":0.5,\"recall\":0.6,\
                     \"ap_all_points_iou50\":0.55,\"ap_r40_iou50\":0.54}}}}}}\n"
                );
            }
        }
        let picture = training_curves(&log);
        assert_eq!((picture.width(), picture.height()), (1280, 400));
        let inked = |x0: u32, x1: u32| {
            (x0..x1)
                .flat_map(|x| (0..400).map(move |y| (x, y)))
                .filter(|&(x, y)| picture.get_pixel(x, y).0 != [255, 255, 255])
                .count()
        };
        assert!(inked(0, 640) > 1000 && inked(640, 1280) > 1000);
        // An empty log still gives a picture (with empty charts), not a panic.
        let empty = training_curves("");
        assert_eq!(empty.width(), 1280);
    }
}
