//! Distance uncertainty: a model file written before the log-variances existed loads and
//! detects as it did, with no sigma; the same model widened for training them predicts the
//! same boxes and distances, with the initial sigma on every detection; `calibrate` makes
//! those sigmas honest on held-out frames, and `detect` and `eval` report them.

#[path = "support/binary.rs"]
mod binary;
#[path = "support/temp_dir.rs"]
mod temp_dir;

use temp_dir::TempDir;

use anchordist::camera::Intrinsics;
use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};
use anchordist::detector::Detector;
use anchordist::head::INITIAL_LOG_VARIANCE;
use anchordist::layers::ConvSpec;
use anchordist::model::Model;
use anchordist::network::LayerSpec;

/// The committed 416x128 model, without log-variances.
const COMMITTED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

fn committed() -> Model {
    Model::load(COMMITTED.as_ref()).unwrap()
}

/// `model`'s configuration with distance log-variances in its head.
fn with_log_variances(model: &Model) -> anchordist::config::ModelConfig {
    let mut config = model.config.clone();
    let head = config.head.as_mut().unwrap();
    head.distance_uncertainty = true;
    let channels = head.output_channels();
    let Some(LayerSpec::Conv(ConvSpec { filters, .. })) =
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
        before.extend_from_slice(&detector.detect(&image, &camera).unwrap());
        after.extend_from_slice(&widened_detector.detect(&image, &camera).unwrap());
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

fn run_ok(args: &[&str]) -> String {
    let run = binary::run(args);
    assert!(run.ok(), "anchordist {args:?}:\n{}", run.text());
    run.stdout
}

#[test]
fn calibrate_scales_the_sigmas_and_detect_and_eval_report_them() {
    let dir = TempDir::new("uncertainty-calibrate");
    let data = dir.str("data");
    run_ok(&[
        "synth",
        "--out",
        &data,
        "--frames",
        "24",
        "--seed",
        "31",
        "--val-fraction",
        "1",
    ]);
    let model = committed();
    let widened_path = dir.str("widened.adw");
    model
        .with_distance_uncertainty(with_log_variances(&model))
        .unwrap()
        .save(widened_path.as_ref())
        .unwrap();
    // The committed model has no sigmas to calibrate; the output may not be the input.
    let plain = binary::run([
        "calibrate",
        "--weights",
        COMMITTED,
        "--data",
        &data,
        "--out",
        &dir.str("x.adw"),
    ]);
    assert!(
        !plain.ok() && plain.text().contains("predicts no distance sigmas"),
        "{}",
        plain.text()
    );
    let same = binary::run([
        "calibrate",
        "--weights",
        &widened_path,
        "--data",
        &data,
        "--out",
        &widened_path,
    ]);
    assert!(!same.ok(), "{}", same.text());

    let calibrated = dir.str("calibrated.adw");
    let said = run_ok(&[
        "calibrate",
        "--weights",
        &widened_path,
        "--data",
        &data,
        "--out",
        &calibrated,
    ]);
    assert!(
        said.contains("before: ") && said.contains("after: "),
        "{said}"
    );
    // One initial sigma for every object is far from honest; the fit brings it nearer.
    let line = |start: &str| said.lines().find(|l| l.starts_with(start)).unwrap();
    let shares = |start: &str| -> (f64, f64) {
        let words: Vec<&str> = line(start).split_whitespace().collect();
        let percent = |w: &str| w.trim_end_matches('%').parse::<f64>().unwrap();
        (percent(words[1]), percent(words[5]))
    };
    let miss = |(one, two): (f64, f64)| (one - 68.27).powi(2) + (two - 95.45).powi(2);
    assert!(miss(shares("after:")) < miss(shares("before:")), "{said}");
    assert!((shares("after:").0 - 68.3).abs() < 15.0, "{said}");
    // Few detections per predictor here: every predictor gets the overall scale.
    let scales: Vec<f64> = line("sigma scale per predictor: ")
        .trim_start_matches("sigma scale per predictor: ")
        .split(", ")
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(scales.len(), 5);
    assert!(scales.iter().all(|&s| s == scales[0] && s != 1.0), "{said}");
    let metrics = run_ok(&[
        "eval",
        "--weights",
        &calibrated,
        "--data",
        &data,
        "--json",
        "--out",
        &dir.str("eval"),
    ]);
    let v: serde_json::Value = serde_json::from_str(metrics.trim()).unwrap();
    let c = &v["calibration"];
    assert!(c["objects"].as_u64().unwrap() > 10, "{c}");
    assert!((c["within_1_sigma"].as_f64().unwrap() * 100.0 - shares("after:").0).abs() < 0.06);
    assert!(std::path::Path::new(&dir.str("eval/calibration.png")).exists());
    let plain_metrics = run_ok(&[
        "eval",
        "--weights",
        COMMITTED,
        "--data",
        &data,
        "--json",
        "--out",
        &dir.str("eval-plain"),
    ]);
    let v: serde_json::Value = serde_json::from_str(plain_metrics.trim()).unwrap();
    assert!(v["calibration"].is_null());

    // detect: sigma in the JSON, the text, and a side file beside the KITTI results.
    let image = format!("{data}/training/image_2/000000.png");
    let calib = format!("{data}/training/calib/000000.txt");
    let json = run_ok(&[
        "detect",
        "--weights",
        &calibrated,
        "--image",
        &image,
        "--calib",
        &calib,
        "--json",
        "--kitti-results",
        &dir.str("results"),
    ]);
    let d: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let first = &d["detections"][0];
    let (distance, sigma) = (
        first["distance"].as_f64().unwrap(),
        first["distance_sigma"].as_f64().unwrap(),
    );
    let initial = (0.5 * INITIAL_LOG_VARIANCE as f64).exp();
    assert!(
        (sigma / distance / (initial * scales[0]) - 1.0).abs() < 0.01,
        "{first}: sigma {sigma} at {distance}, scale {}",
        scales[0]
    );
    let side = std::fs::read_to_string(dir.str("results/distance_sigma/000000.txt")).unwrap();
    let first_line: Vec<f64> = side
        .lines()
        .next()
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!((first_line[0] - distance).abs() < 1e-3 && (first_line[1] - sigma).abs() < 1e-3);
    let text = run_ok(&[
        "detect",
        "--weights",
        &calibrated,
        "--image",
        &image,
        "--calib",
        &calib,
    ]);
    assert!(
        text.contains(&format!("distance {distance:.1} \u{b1} {sigma:.1} m")),
        "{text}"
    );
}

#[test]
fn a_recalibration_maps_every_objectness_logit_and_nothing_else() {
    let mut model = committed();
    let head = model.config.head.clone().unwrap();
    let frame = generate_frame(
        777,
        1,
        &FrameCamera::kitti(1242, 375),
        &SceneDetail::default(),
    )
    .unwrap();
    let image = frame.image();
    let raw = |model: &Model| {
        let mut detector = Detector::new(model.clone(), 1).unwrap();
        let view = anchordist::data::resize::PixelView::rgb(&image);
        detector.forward_raw(&view).unwrap().pred.data().to_vec()
    };
    let before = raw(&model);
    assert!(model.recalibrate_objectness(0.5, -1.0));
    assert!(
        !model.recalibrate_objectness(0.0, 0.0) && !model.recalibrate_objectness(1.0, f64::NAN)
    );
    let after = raw(&model);
    let plane = before.len() / head.output_channels();
    for (c, (b, a)) in before.chunks(plane).zip(after.chunks(plane)).enumerate() {
        let objectness = c % head.values_per_predictor() == 5;
        for (x, y) in b.iter().zip(a) {
            let want = if objectness { x / 2.0 - 1.0 } else { *x };
            assert!(
                (y - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "channel {c}: {y} vs {want}"
            );
        }
    }
}
