//! The detection protocol against an oracle: KITTI's devkit (`cpp/evaluate_object.cpp`, 2D
//! boxes, class Car) transcribed as it is, ground-truth-centric, with the AP over 40 recall
//! points computed from its precision at every score threshold (the definition the devkit
//! samples). On random frames of separated Cars, Vans and DontCare regions of every height,
//! occlusion and truncation, with duplicate, loose, short and false detections, both give the
//! same AP at IoU 0.5 and 0.7 for every level.

use super::metrics::detection_metrics;
use super::protocol::{match_detections, Difficulty, EvalIgnore, EvalObject, EvalPrediction};
use crate::data::dataset::IgnoreKind;
use crate::head::ciou::CentreBox;
use crate::rng::Rng;

const WIDTH: f64 = 1242.0;
const HEIGHT: f64 = 375.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Car,
    Van,
    DontCare,
}

/// A label line: kind, box (left, top, right, bottom, pixels), occlusion, truncation.
#[derive(Debug, Clone, Copy)]
struct Label {
    kind: Kind,
    bbox: [f64; 4],
    occluded: i32,
    truncated: f64,
}

/// A detection: box in pixels and score.
#[derive(Debug, Clone, Copy)]
struct Found {
    bbox: [f64; 4],
    score: f64,
}

/// The devkit's `boxoverlap`: IoU, or with `over_a` the intersection over `a`'s area.
fn overlap(a: &[f64; 4], b: &[f64; 4], over_a: bool) -> f64 {
    let w = a[2].min(b[2]) - a[0].max(b[0]);
    let h = a[3].min(b[3]) - a[1].max(b[1]);
    if w <= 0.0 || h <= 0.0 {
        return 0.0;
    }
    let inter = w * h;
    let area = |b: &[f64; 4]| (b[2] - b[0]) * (b[3] - b[1]);
    if over_a {
        inter / area(a)
    } else {
        inter / (area(a) + area(b) - inter)
    }
}

const MIN_HEIGHT: [f64; 3] = [40.0, 25.0, 25.0];
const MAX_OCCLUSION: [i32; 3] = [0, 1, 2];
const MAX_TRUNCATION: [f64; 3] = [0.15, 0.3, 0.5];

/// The devkit's `cleanData` and `computeStatistics` (with `compute_fp`) for one frame at
/// score threshold `threshold`: true and false positives, and the objects that count.
fn devkit_frame(
    labels: &[Label],
    found: &[Found],
    level: usize,
    min_overlap: f64,
    threshold: f64,
) -> (usize, usize, usize) {
    // ignored_gt: 0 counts, 1 ignored, -1 another class.
    let mut objects = 0;
    let ignored_gt: Vec<i32> = labels
        .iter()
        .map(|l| {
            let height = l.bbox[3] - l.bbox[1];
            let ignore = l.occluded > MAX_OCCLUSION[level]
                || l.truncated > MAX_TRUNCATION[level]
                || height <= MIN_HEIGHT[level];
            match l.kind {
                Kind::Car if !ignore => {
                    objects += 1;
                    0
                }
                Kind::Car | Kind::Van => 1,
                Kind::DontCare => -1,
            }
        })
        .collect();
    let dont_care: Vec<&Label> = labels.iter().filter(|l| l.kind == Kind::DontCare).collect();
    // ignored_det: 1 too short, 0 counts; below the threshold: left out.
    let ignored_det: Vec<i32> = found
        .iter()
        .map(|d| i32::from(d.bbox[3] - d.bbox[1] < MIN_HEIGHT[level]))
        .collect();
    let below = |j: usize| found[j].score < threshold;
    let mut assigned = vec![false; found.len()];
    let (mut tp, mut fp) = (0, 0);
    for (i, label) in labels.iter().enumerate() {
        if ignored_gt[i] == -1 {
            continue;
        }
        let (mut det, mut max_overlap, mut assigned_ignored) = (None, 0.0, false);
        for j in 0..found.len() {
            if assigned[j] || below(j) {
                continue;
            }
            let o = overlap(&found[j].bbox, &label.bbox, false);
            if o > min_overlap && (o > max_overlap || assigned_ignored) && ignored_det[j] == 0 {
                (det, max_overlap, assigned_ignored) = (Some(j), o, false);
            } else if o > min_overlap && det.is_none() && ignored_det[j] == 1 {
                (det, assigned_ignored) = (Some(j), true);
            }
        }
        if let Some(j) = det {
            assigned[j] = true;
            if ignored_gt[i] == 0 && ignored_det[j] == 0 {
                tp += 1;
            }
        }
    }
    for j in 0..found.len() {
        if assigned[j] || ignored_det[j] == 1 || below(j) {
            continue;
        }
        let in_dont_care = dont_care
            .iter()
            .any(|r| overlap(&found[j].bbox, &r.bbox, true) > min_overlap);
        if !in_dont_care {
            fp += 1;
        }
    }
    (tp, fp, objects)
}

/// AP over 40 recall points from the devkit's counts at every score threshold.
fn devkit_ap_r40(frames: &[(Vec<Label>, Vec<Found>)], level: usize, min_overlap: f64) -> f64 {
    let mut scores: Vec<f64> = frames
        .iter()
        .flat_map(|(_, f)| f.iter().map(|d| d.score))
        .collect();
    scores.sort_by(|a, b| b.total_cmp(a));
    let mut points = Vec::new();
    let mut objects = 0;
    for &threshold in &scores {
        let (mut tp, mut fp) = (0, 0);
        objects = 0;
        for (labels, found) in frames {
            let (t, f, o) = devkit_frame(labels, found, level, min_overlap, threshold);
            (tp, fp, objects) = (tp + t, fp + f, objects + o);
        }
        if tp + fp > 0 {
            points.push((tp, tp as f64 / (tp + fp) as f64));
        }
    }
    if objects == 0 {
        return 0.0;
    }
    (1..=40)
        .map(|k| {
            points
                .iter()
                .filter(|&&(tp, _)| tp * 40 >= k * objects)
                .map(|&(_, p)| p)
                .fold(0.0, f64::max)
        })
        .sum::<f64>()
        / 40.0
}

/// The same frames through [`match_detections`] and [`detection_metrics`].
fn protocol_ap_r40(frames: &[(Vec<Label>, Vec<Found>)], level: Difficulty, iou: f64) -> f64 {
    let relative = |b: &[f64; 4]| CentreBox {
        x: (b[0] + b[2]) / 2.0 / WIDTH,
        y: (b[1] + b[3]) / 2.0 / HEIGHT,
        w: (b[2] - b[0]) / WIDTH,
        h: (b[3] - b[1]) / HEIGHT,
    };
    let (mut scored, mut objects) = (Vec::new(), 0);
    for (labels, found) in frames {
        let cars: Vec<EvalObject> = labels
            .iter()
            .filter(|l| l.kind == Kind::Car)
            .map(|l| EvalObject {
                bbox: relative(&l.bbox),
                centre: [0.0; 3],
                difficulty: Difficulty::of(l.bbox[3] - l.bbox[1], l.occluded, l.truncated),
            })
            .collect();
        let ignore: Vec<EvalIgnore> = labels
            .iter()
            .filter_map(|l| {
                let kind = match l.kind {
                    Kind::Car => return None,
                    Kind::Van => IgnoreKind::Neighbour,
                    Kind::DontCare => IgnoreKind::DontCare,
                };
                Some(EvalIgnore {
                    bbox: relative(&l.bbox),
                    kind,
                })
            })
            .collect();
        let detections: Vec<EvalPrediction> = found
            .iter()
            .map(|d| EvalPrediction {
                cell: [0; 3],
                bbox: relative(&d.bbox),
                centre: [0.0; 3],
                score: d.score,
            })
            .collect();
        let m = match_detections(&cars, &detections, &ignore, level, iou, HEIGHT);
        scored.extend(m.scored);
        objects += m.objects;
    }
    detection_metrics(scored, objects, 0.5).ap_r40
}

/// A frame: regions on a grid of cells far enough apart that no box reaches two, each a
/// Car, Van or DontCare of random height, occlusion and truncation (heights around the
/// levels' limits), with 0-2 detections jittered around it; and false detections in empty
/// cells.
fn random_frame(rng: &mut Rng) -> (Vec<Label>, Vec<Found>) {
    let (mut labels, mut found) = (Vec::new(), Vec::new());
    for cell in 0..12 {
        // Cells 205 px apart, boxes at most 56 px from their centre, shifts at most 50.
        let (cx, cy) = (
            100.0 + 205.0 * (cell % 6) as f64,
            100.0 + 200.0 * (cell / 6) as f64,
        );
        // Half of them exactly at a level's limit or a round height.
        let jitter = if rng.below(2) == 0 {
            rng.range(-1.0, 1.0)
        } else {
            0.0
        };
        let h = [20.0, 25.0, 30.0, 40.0, 45.0, 69.0][rng.below(6)] + jitter;
        let w = h * rng.range(1.0, 1.6);
        let bbox = [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0];
        let kind = match rng.below(8) {
            0 => None,
            1 => Some(Kind::Van),
            2 => Some(Kind::DontCare),
            _ => Some(Kind::Car),
        };
        if let Some(kind) = kind {
            labels.push(Label {
                kind,
                bbox,
                occluded: rng.below(4) as i32,
                truncated: [0.0, 0.1, 0.2, 0.4, 0.6][rng.below(5)],
            });
        }
        let detections = if kind.is_some() {
            rng.below(3)
        } else {
            rng.below(2)
        };
        for _ in 0..detections {
            // From exact to loose (IoU below 0.5), sometimes shorter than the label.
            let shift = rng.range(-0.45, 0.45) * w;
            let scale = if rng.below(4) == 0 {
                rng.range(0.5, 1.0)
            } else {
                1.0
            };
            let dh = h * scale;
            found.push(Found {
                bbox: [
                    bbox[0] + shift,
                    cy - dh / 2.0,
                    bbox[2] + shift,
                    cy + dh / 2.0,
                ],
                score: rng.uniform(),
            });
        }
    }
    (labels, found)
}

#[test]
fn the_protocol_gives_the_devkits_ap_r40() {
    let mut rng = Rng::new(7);
    for trial in 0..20 {
        let frames: Vec<_> = (0..4).map(|_| random_frame(&mut rng)).collect();
        for (l, level) in Difficulty::ALL.into_iter().enumerate() {
            for iou in [0.5, 0.7] {
                let want = devkit_ap_r40(&frames, l, iou);
                let got = protocol_ap_r40(&frames, level, iou);
                assert!(
                    (want - got).abs() < 1e-9,
                    "trial {trial}, {} at IoU {iou}: devkit {want}, protocol {got}",
                    level.name()
                );
            }
        }
    }
}
