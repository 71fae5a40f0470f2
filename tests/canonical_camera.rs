//! Camera-aware distances: the head learns distances in a canonical camera
//! (`HeadConfig::distance_scale`), so that the same picture taken with a lens of twice the focal
//! length means an object twice as far, in training targets and in detections alike; a model
//! without a reference camera predicts metric distances whatever the camera, as before.

use std::path::{Path, PathBuf};

use anchordist::boxes::ObjectClass;
use anchordist::camera::Intrinsics;
use anchordist::camera::KITTI_FOCAL_PER_HEIGHT;
use anchordist::data::augment::{AugmentConfig, InputSize};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::kitti::{parse_label_line, write_calib, write_labels};
use anchordist::data::loader::{Loader, LoaderConfig};
use anchordist::data::synth::FrameCamera;
use anchordist::train::step::ground_truth;
use anchordist::{Detector, Model};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "anchordist-canonical-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Two frames of one picture: `near` with KITTI's camera and a car 20 m ahead, `far` with a
/// lens of twice the focal length and the car twice as far, so that the car's box is the same.
fn write_pair(root: &Path) {
    let training = root.join("training");
    for d in ["image_2", "label_2", "calib"] {
        std::fs::create_dir_all(training.join(d)).unwrap();
    }
    for (id, focal_scale, z) in [("near", 1.0, 20.0), ("far", 2.0, 40.0)] {
        let camera = FrameCamera {
            width: 1242,
            height: 375,
            focal_scale,
            ..FrameCamera::kitti(1242, 375)
        };
        // Along the same ray: x, y and z all scale with the distance.
        let line = format!(
            "Car 0.00 0 -1.57 560.00 160.00 660.00 230.00 1.50 1.70 4.00 {:.2} {:.4} {z:.2} -1.57",
            z / 10.0,
            1.65 * z / 20.0
        );
        let object = parse_label_line(&line).unwrap();
        write_labels(training.join(format!("label_2/{id}.txt")), &[object]).unwrap();
        write_calib(training.join(format!("calib/{id}.txt")), &camera.calib()).unwrap();
        image::RgbImage::new(1242, 375)
            .save(training.join(format!("image_2/{id}.png")))
            .unwrap();
    }
    std::fs::write(root.join("split.txt"), "near\nfar\n").unwrap();
}

#[test]
fn targets_are_the_same_for_the_same_picture_whatever_the_focal_length() {
    let dir = temp_dir("targets");
    write_pair(&dir);
    let dataset =
        Dataset::open(&dir, Some(&dir.join("split.txt")), DatasetConfig::default()).unwrap();
    let loader = Loader::new(
        dataset,
        LoaderConfig {
            batch_size: 2,
            sizes: vec![InputSize::new(640, 192).unwrap()],
            augment: AugmentConfig::none(),
            shuffle: false,
            decode_threads: 1,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let batch = loader.epoch(0).unwrap().next().unwrap().unwrap();
    let model = Model::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-640x192.adw"
    )))
    .unwrap();
    let mut head = model.config.head.clone().unwrap();
    assert_eq!(
        head.reference_focal, None,
        "the committed model predates the field"
    );
    let metric = ground_truth(&batch, &[ObjectClass::Car], &head);
    let (near, far) = (metric[0].objects[0].distance, metric[1].objects[0].distance);
    assert!((far / near - 2.0).abs() < 1e-5, "metric: {near} {far}");

    head.reference_focal = Some(KITTI_FOCAL_PER_HEIGHT);
    let canonical = ground_truth(&batch, &[ObjectClass::Car], &head);
    let (a, b) = (
        canonical[0].objects[0].distance,
        canonical[1].objects[0].distance,
    );
    assert!(
        (a - near).abs() < 1e-4 * near,
        "KITTI's camera is the reference: {a} {near}"
    );
    assert!((a - b).abs() < 1e-4 * a, "canonical: {a} {b}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn detections_scale_with_the_focal_length_only_for_a_model_with_a_reference() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    ));
    let frame = anchordist::data::synth::generate_frame(
        3,
        11,
        &FrameCamera::kitti(1242, 375),
        &anchordist::data::synth::SceneDetail::default(),
    )
    .unwrap();
    let image = frame.image();
    let kitti = Intrinsics::from_projection(frame.calib.p2());
    let long = Intrinsics {
        fx: 2.0 * kitti.fx,
        fy: 2.0 * kitti.fy,
        ..kitti
    };
    let distances = |reference: Option<f64>, camera: &Intrinsics| -> Vec<f64> {
        let mut model = Model::load(path).unwrap();
        model.config.head.as_mut().unwrap().reference_focal = reference;
        let mut detector = Detector::new(model, 1).unwrap();
        detector
            .detect(&image, camera)
            .unwrap()
            .iter()
            .map(|d| d.distance)
            .collect()
    };
    let plain = distances(None, &kitti);
    assert!(
        !plain.is_empty(),
        "the committed model finds the frame's cars"
    );
    assert_eq!(
        distances(None, &long),
        plain,
        "no reference: metric, as before"
    );
    let reference = kitti.fy / 375.0;
    let same = distances(Some(reference), &kitti);
    for (a, b) in same.iter().zip(&plain) {
        assert!((a - b).abs() < 1e-9 * b, "the training camera: unchanged");
    }
    let doubled = distances(Some(reference), &long);
    assert_eq!(doubled.len(), plain.len());
    for (a, b) in doubled.iter().zip(&plain) {
        assert!(
            (a - 2.0 * b).abs() < 1e-9 * b,
            "twice the focal length: {a} vs 2 x {b}"
        );
    }
}
