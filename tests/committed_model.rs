//! The committed models of the synthetic benchmark (models/README.md) still see what they were
//! measured to see: on synthetic frames of a seed they were not trained on, they find most cars
//! of KITTI's moderate difficulty with a box at IoU 0.5 and their distance within a few
//! percent, and the sigma model's one- and two-sigma intervals hold about as many true
//! distances as a Gaussian's.
//! This fails on a damaged model file, and on a change to the engine's numerics, the decoding,
//! the resizing or the generator that costs accuracy.

use anchordist::boxes::BBox;
use anchordist::camera::{object_distance, DistanceTo, Intrinsics};
use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};
use anchordist::detector::Detector;
use anchordist::eval::protocol::Difficulty;

/// The committed models, each with the recall of moderate cars and the median relative
/// distance error measured when it was committed, and the bounds checked here: room for a few
/// cars flipping on another machine's f32 rounding, not for a regression.
const MODELS: [(&str, [f64; 2], [f64; 2]); 3] = [
    (
        "synth-car-k5-mult0.25-416x128.adw",
        [0.774, 0.079],
        [0.70, 0.10],
    ),
    (
        "synth-car-k5-mult0.25-416x128-sigma.adw",
        [0.758, 0.080],
        [0.70, 0.10],
    ),
    (
        "synth-car-k5-mult0.25-640x192.adw",
        [0.887, 0.073],
        [0.82, 0.10],
    ),
];

fn iou(a: &BBox, b: &[f64; 4]) -> f64 {
    let (al, at, ar, ab) = (a.left as f64, a.top as f64, a.right as f64, a.bottom as f64);
    let w = (ar.min(b[2]) - al.max(b[0])).max(0.0);
    let h = (ab.min(b[3]) - at.max(b[1])).max(0.0);
    let inter = w * h;
    inter / ((ar - al) * (ab - at) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
}

#[test]
fn committed_models_find_moderate_cars_at_their_distance() {
    for (file, measured, [min_recall, max_error]) in MODELS {
        let path = format!("{}/models/{file}", env!("CARGO_MANIFEST_DIR"));
        let mut detector = Detector::from_file(path.as_ref(), 2).unwrap();
        let (recall, median, within) = recall_and_median_error(&mut detector);
        eprintln!("{file}: recall {recall:.3}, median relative distance error {median:.3} (measured at commit: {measured:?}), within one and two sigma {within:?}");
        // The sigma model's sigmas are honest on new frames: 68% and 95% if calibrated, with
        // room for the 100 or so cars of 24 frames.
        assert_eq!(
            within.is_some(),
            detector.predicts_distance_sigma(),
            "{file}"
        );
        if let Some((one, two)) = within {
            assert!(
                (0.55..=0.82).contains(&one),
                "{file}: {one:.3} within one sigma"
            );
            assert!(two >= 0.85, "{file}: {two:.3} within two sigma");
        }
        assert!(
            recall >= min_recall,
            "{file}: recall {recall:.3} < {min_recall}"
        );
        assert!(
            median <= max_error,
            "{file}: median error {median:.3} > {max_error}"
        );
    }
}

/// Recall at IoU 0.5 of moderate cars in 24 frames of seed 777, and the median relative
/// distance error of the found ones, and with sigmas the shares of their true distances within
/// one and two sigma.
fn recall_and_median_error(detector: &mut Detector) -> (f64, f64, Option<(f64, f64)>) {
    let (mut cars, mut errors, mut z) = (0, Vec::new(), Vec::new());
    for index in 0..24 {
        // Seed 777: the benchmark's frames come from seed 0.
        let frame = generate_frame(
            777,
            index,
            &FrameCamera::kitti(1242, 375),
            &SceneDetail::default(),
        )
        .unwrap();
        let camera = Intrinsics::from_projection(frame.calib.p2());
        let detections = detector.detect(&frame.image(), &camera).unwrap().to_vec();
        for car in frame.render.objects.iter().filter(|o| o.class == "Car") {
            let height = (car.bbox.bottom - car.bbox.top) as f64;
            if Difficulty::of(height, car.occluded, car.truncated as f64)
                .is_none_or(|d| d > Difficulty::Moderate)
            {
                continue;
            }
            cars += 1;
            let truth = object_distance(
                car.location.map(f64::from),
                car.dimensions.height as f64,
                DistanceTo::BottomCentre,
            );
            if let Some(d) = detections
                .iter()
                .filter(|d| iou(&car.bbox, &d.bbox) >= 0.5)
                .max_by(|a, b| iou(&car.bbox, &a.bbox).total_cmp(&iou(&car.bbox, &b.bbox)))
            {
                errors.push((d.distance - truth).abs() / truth);
                z.extend(
                    d.distance_sigma
                        .map(|sigma| (d.distance - truth).abs() / sigma),
                );
            }
        }
    }
    assert!(cars >= 40, "{cars} moderate cars in 24 frames");
    let recall = errors.len() as f64 / cars as f64;
    errors.sort_by(f64::total_cmp);
    let share = |k: f64| z.iter().filter(|&&z| z <= k).count() as f64 / z.len() as f64;
    let within = (!z.is_empty()).then(|| (share(1.0), share(2.0)));
    (recall, errors[errors.len() / 2], within)
}
