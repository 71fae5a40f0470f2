//! Distance uncertainty: a model file written before the log-variances existed loads and
//! detects as it did, with no sigma; the same model widened for training them predicts the
//! same boxes and distances, with the initial sigma on every detection.

use anchordist::data::geometry::Intrinsics;
use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};
use anchordist::detector::Detector;
use anchordist::head::INITIAL_LOG_VARIANCE;
use anchordist::model::Model;
use anchordist::network::LayerSpec;

fn committed() -> Model {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    );
    Model::load(path.as_ref()).unwrap()
}

/// `model`'s configuration with distance log-variances in its head.
fn with_log_variances(model: &Model) -> anchordist::config::ModelConfig {
    let mut config = model.config.clone();
    let head = config.head.as_mut().unwrap();
    head.distance_uncertainty = true;
    let channels = head.output_channels();
    let Some(LayerSpec::Conv { filters, .. }) =
        config.network.layers.last_mut().map(|l| &mut l.spec)
    else {
        panic!("a detector ends in a convolution")
    };
    *filters = channels;
    config
}

#[test]
fn a_model_without_log_variances_detects_as_before_and_widened_adds_one_sigma() {
    let model = committed();
    assert!(!model.config.head.as_ref().unwrap().distance_uncertainty);
    let widened = model
        .with_distance_uncertainty(with_log_variances(&model))
        .expect("the same model with log-variances");
    // Not for a configuration that changes anything else, nor twice.
    let mut other = with_log_variances(&model);
    other.network.layers[0].spec = other.network.layers[2].spec.clone();
    assert!(model.with_distance_uncertainty(other).is_none());
    assert!(widened
        .with_distance_uncertainty(widened.config.clone())
        .is_none());

    let mut detector = Detector::new(model, 1).unwrap();
    let mut widened_detector = Detector::new(widened, 1).unwrap();
    assert!(!detector.predicts_distance_sigma() && widened_detector.predicts_distance_sigma());
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for index in 0..6 {
        let frame = generate_frame(
            777,
            index,
            &FrameCamera::kitti(1242, 375),
            &SceneDetail::default(),
        )
        .unwrap();
        let camera = Intrinsics::from_projection(frame.calib.p2());
        let image = frame.image();
        before.extend_from_slice(detector.detect(&image, &camera).unwrap());
        after.extend_from_slice(widened_detector.detect(&image, &camera).unwrap());
    }
    assert!(before.len() >= 2, "{} detections", before.len());
    assert_eq!(before.len(), after.len());
    let relative_sigma = (0.5 * INITIAL_LOG_VARIANCE as f64).exp();
    for (b, a) in before.iter().zip(&after) {
        assert_eq!(b.distance_sigma, None);
        assert!(
            (a.distance - b.distance).abs() <= 1e-4 * b.distance,
            "{a:?} {b:?}"
        );
        assert!((a.score - b.score).abs() <= 1e-5);
        for (x, y) in a.bbox.iter().zip(&b.bbox) {
            assert!((x - y).abs() < 1e-3);
        }
        let sigma = a.distance_sigma.expect("a sigma from the widened model");
        assert!(
            (sigma / a.distance - relative_sigma).abs() < 1e-5,
            "{sigma} at {}",
            a.distance
        );
    }
}
