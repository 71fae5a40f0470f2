//! The "3D projection" baseline end to end on a tiny synthetic set: `config --method 3d-proj`
//! writes a head with 3D boxes and the training labels' mean dimensions, `train` trains its
//! dimension and orientation terms (not the distance's), and `eval` and the detector place
//! its detections by fitting their 3D boxes.

#[path = "support/binary.rs"]
mod binary;
#[path = "support/temp_dir.rs"]
mod temp_dir;

use temp_dir::TempDir;

use anchordist::camera::Intrinsics;
use anchordist::config::ModelConfig;
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};
use anchordist::detector::Detector;
use anchordist::model::Model;

fn run_ok(args: &[&str]) -> String {
    let run = binary::run(args);
    assert!(run.ok(), "anchordist {args:?}:\n{}", run.text());
    run.stdout
}

#[test]
fn config_train_eval_and_detect_a_3d_projection_network() {
    let dir = TempDir::new("projection");
    let data = dir.str("data");
    run_ok(&["synth", "--out", &data, "--frames", "16", "--seed", "3"]);
    let anchors = dir.str("anchors.json");
    run_ok(&["anchors", "--data", &data, "--k", "2", "--out", &anchors]);
    let cfg = dir.str("model.cfg");
    let config_args = [
        "config",
        "--anchors",
        &anchors,
        "--method",
        "3d-proj",
        "--mult",
        "0.125",
        "--width",
        "416",
        "--height",
        "128",
    ];
    run_ok(&[&config_args[..], &["--data", &data, "--out", &cfg]].concat());

    // The head: 2D anchors by IoU, 3D boxes with the labels' mean car, no log-variances.
    let text = std::fs::read_to_string(&cfg).unwrap();
    let config = ModelConfig::from_cfg(&text).unwrap();
    let head = config.head.as_ref().unwrap();
    assert!(text.contains("assignment=box_iou") && text.contains("distance_prior=none"));
    assert!(!head.distance_uncertainty, "{text}");
    let (frames, _) = Dataset::open(data.as_ref(), None, DatasetConfig::default())
        .unwrap()
        .all_labels()
        .unwrap();
    let cars: Vec<_> = frames.iter().flat_map(|(_, l)| &l.objects).collect();
    let mean_height =
        cars.iter().map(|o| o.dimensions.height as f64).sum::<f64>() / cars.len() as f64;
    let means = &head.box_3d.as_ref().expect("a 3D-box head").mean_dimensions;
    assert!((means[0][0] - mean_height).abs() < 1e-9, "{means:?}");
    assert_eq!(config.detector_shape().unwrap().output_channels(), 2 * 11);

    // Without --data there are no mean dimensions to store; --data is for 3d-proj only.
    let missing = binary::run(config_args);
    assert!(
        !missing.ok() && missing.stderr.contains("needs --data"),
        "{}",
        missing.text()
    );
    let other = binary::run(["config", "--anchors", &anchors, "--data", &data]);
    assert!(
        !other.ok() && other.stderr.contains("for --method 3d-proj only"),
        "{}",
        other.text()
    );

    let run = dir.str("run");
    run_ok(&[
        "train",
        "--data",
        &data,
        "--config",
        &cfg,
        "--out",
        &run,
        "--epochs",
        "2",
        "--batch",
        "4",
        "--warmup",
        "0",
        "--lr",
        "1e-3",
        "--val-frames",
        "0",
    ]);
    let log = std::fs::read_to_string(dir.path("run/metrics.jsonl")).unwrap();
    let steps: Vec<serde_json::Value> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "step")
        .collect();
    assert!(!steps.is_empty(), "{log}");
    for step in &steps {
        assert_eq!(step["distance"], 0.0, "td is not trained: {step}");
        assert!(step["dimensions"].as_f64().unwrap() >= 0.0, "{step}");
        assert!(step["orientation"].as_f64().unwrap() > 0.0, "{step}");
    }

    let weights = dir.str("run/model.adw");
    let json = run_ok(&["eval", "--weights", &weights, "--data", &data, "--json"]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    let association = &v["association"];
    assert!(association["count"].as_u64().unwrap() > 0, "{json}");
    assert!(association["rmse"].as_f64().unwrap().is_finite(), "{json}");
    assert!(v["bins"]["model"].as_array().unwrap().len() == 8, "{json}");

    // The same network as `eval`'s 3D-projection baseline beside a model: its figures are
    // that model's association figures when the model is itself.
    let json = run_ok(&[
        "eval",
        "--weights",
        &weights,
        "--projection",
        &weights,
        "--data",
        &data,
        "--json",
        "--out",
        &dir.str("eval-beside"),
    ]);
    let beside: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(
        beside["baselines"]["3d_proj"], beside["association"],
        "{json}"
    );
    assert_eq!(beside["bins"]["3d_proj"], beside["bins"]["model"], "{json}");
    let md = std::fs::read_to_string(dir.path("eval-beside/metrics.md")).unwrap();
    assert!(md.contains("| 3D proj (network) |"), "{md}");
    // A network without 3D boxes is refused as the baseline.
    let committed = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    );
    let refused = binary::run([
        "eval",
        "--weights",
        &weights,
        "--projection",
        committed,
        "--data",
        &data,
        "--out",
        &dir.str("eval-refused"),
    ]);
    assert!(
        !refused.ok() && refused.stderr.contains("predicts no 3D boxes"),
        "{}",
        refused.text()
    );

    // The detector places what it finds by the fit: finite distances, no sigma, the centre
    // at that distance.
    let mut detector = Detector::new(Model::load(weights.as_ref()).unwrap(), 1).unwrap();
    detector.score_threshold = 0.0;
    assert!(!detector.predicts_distance_sigma());
    let frame = generate_frame(
        3,
        0,
        &FrameCamera::kitti(1242, 375),
        &SceneDetail::default(),
    )
    .unwrap();
    let camera = Intrinsics::from_projection(frame.calib.p2());
    let found = detector.detect(&frame.image(), &camera).unwrap();
    assert!(!found.is_empty());
    for d in found {
        assert!(d.distance.is_finite() && d.distance > 0.0, "{d:?}");
        assert_eq!(d.distance_sigma, None);
        assert!(d.position[2] > 0.0, "{d:?}");
    }
}
