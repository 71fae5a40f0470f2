//! The shipped model configurations parse, build, run at their input size, and are exactly
//! what `anchordist config` makes from the shipped anchors.

use std::path::Path;
use std::process::Command;

use anchordist::config::ModelConfig;
use anchordist::network::Network;

#[test]
fn shipped_configs_build_and_match_the_generator() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs"));
    let anchors = dir.join("kitti-car-k5-squared.json");
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "cfg") {
            continue;
        }
        seen += 1;
        let text = std::fs::read_to_string(&path).unwrap();
        let config =
            ModelConfig::from_cfg(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let head = config.head.as_ref().expect("a detector");
        assert_eq!(head.predictors(), 5);
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        // The published network has no distance log-variances; the others one per predictor.
        let published = name == "anchordist-1280x384";
        assert_eq!(head.distance_uncertainty, !published, "{name}");
        let net = Network::new(config.network.clone(), 0).unwrap();
        let out = net
            .output_shapes([1, 3, config.height, config.width])
            .unwrap()
            .pop()
            .unwrap();
        assert_eq!(
            out,
            [
                1,
                if published { 30 } else { 35 },
                config.height / 32,
                config.width / 32
            ],
            "{}",
            path.display()
        );

        let mult = name
            .strip_prefix("anchordist-mult")
            .and_then(|r| r.split('-').next())
            .unwrap_or("1")
            .to_string();
        let run = Command::new(env!("CARGO_BIN_EXE_anchordist"))
            .args(["config", "--anchors"])
            .arg(&anchors)
            .args([
                "--mult",
                &mult,
                "--width",
                &config.width.to_string(),
                "--height",
                &config.height.to_string(),
            ])
            .args(published.then_some("--no-distance-uncertainty"))
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        assert_eq!(
            String::from_utf8_lossy(&run.stdout),
            text,
            "{} is stale: regenerate it (configs/README.md)",
            path.display()
        );
    }
    assert_eq!(seen, 7);
}

#[test]
fn the_published_network_trains_within_the_memory_limit_and_a_huge_input_does_not() {
    use anchordist::data::augment::InputSize;
    use anchordist::train::trainer::{training_memory, MAX_TRAINING_MEMORY};
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/anchordist-1280x384.cfg"
    );
    let config = ModelConfig::from_cfg(&std::fs::read_to_string(path).unwrap()).unwrap();
    let model = anchordist::model::Model::new(config, 0).unwrap();
    let published = training_memory(&model.network, InputSize::new(1280, 384).unwrap(), 8).unwrap();
    assert!(
        published > (4 << 30) && published < MAX_TRAINING_MEMORY,
        "{published} bytes"
    );
    let huge = training_memory(&model.network, InputSize::new(8192, 8192).unwrap(), 1).unwrap();
    assert!(huge > MAX_TRAINING_MEMORY, "{huge} bytes");
}
