//! `anchordist import` / `export` end to end: a Darknet classifier, its backbone copied into a
//! detector, a safetensors round trip and a half-precision model file.

use std::path::{Path, PathBuf};

use anchordist::config::ModelConfig;
use anchordist::model::Model;
use anchordist::network::{Network, NetworkSpec};
use anchordist::rng::Rng;
use anchordist::weights::to_darknet;
use anchordist_weights::DarknetHeader;

#[path = "support/binary.rs"]
mod binary;

fn anchordist(args: &[&str]) -> (bool, String) {
    let run = binary::run(args);
    (run.ok(), run.text())
}

fn temp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-import-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Every tensor of `a` has the name of `b`'s and its values within `relative` of them (plus
/// f16's smallest subnormal step, for values near zero).
fn assert_same_weights(a: &Model, b: &Model, relative: f32) {
    let (a, b) = (a.network.named_tensors(), b.network.named_tensors());
    assert_eq!(a.len(), b.len());
    for (a, b) in a.iter().zip(&b) {
        assert_eq!(a.name, b.name);
        for (x, y) in a.values.iter().zip(b.values) {
            let slack = if relative == 0.0 { 0.0 } else { 1e-7 };
            assert!(
                (x - y).abs() <= y.abs() * relative + slack,
                "{}: {x} vs {y}",
                a.name
            );
        }
    }
}

#[test]
fn darknet_classifier_backbone_and_safetensors() {
    let dir = temp_dir();
    // A darknet19 classifier at width 1/8, with random weights, as Darknet would store it.
    let config = ModelConfig {
        width: 64,
        height: 64,
        channels: 3,
        network: NetworkSpec::darknet19_classifier(10, 0.125),
        head: None,
        darknet_net_options: Vec::new(),
        darknet_output: Vec::new(),
    };
    let cfg = dir.join("darknet19-small.cfg");
    std::fs::write(&cfg, config.to_cfg()).unwrap();
    let mut classifier = Network::new(config.network.clone(), 1).unwrap();
    let mut rng = Rng::new(2);
    for t in classifier.named_tensors_mut() {
        let positive = t.name.ends_with("running_var");
        t.values.iter_mut().for_each(|v| {
            *v = if positive {
                rng.range(0.5, 1.5)
            } else {
                rng.range(-0.3, 0.3)
            } as f32
        });
    }
    let header = DarknetHeader {
        major: 0,
        minor: 2,
        revision: 0,
        seen: 1000,
    };
    let weights = dir.join("darknet19-small.weights");
    std::fs::write(&weights, to_darknet(&classifier, &header).unwrap()).unwrap();

    let imported = dir.join("classifier.adw");
    // `--config`, the spelling of every command; `--cfg` below, its old one, still works.
    let (ok, out) = anchordist(&[
        "import",
        "darknet",
        "--config",
        s(&cfg),
        "--weights",
        s(&weights),
        "--out",
        s(&imported),
    ]);
    assert!(ok, "{out}");
    let model = Model::load(&imported).unwrap();
    for (a, b) in model
        .network
        .named_tensors()
        .iter()
        .zip(classifier.named_tensors())
    {
        assert_eq!(a.name, b.name);
        assert_eq!(a.values, b.values, "{}", a.name);
    }

    // The backbone into the shipped width-1/8 detector.
    let detector_cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/anchordist-mult0.125-416x128.cfg"
    ));
    let detector = dir.join("detector.adw");
    let (ok, out) = anchordist(&[
        "import",
        "darknet",
        "--cfg",
        s(&cfg),
        "--weights",
        s(&weights),
        "--backbone-into",
        s(detector_cfg),
        "--out",
        s(&detector),
    ]);
    assert!(ok, "{out}");
    assert!(out.contains("copied 90 backbone tensors"), "{out}");
    let detector_model = Model::load(&detector).unwrap();
    let source = classifier.named_tensors();
    let copied = detector_model
        .network
        .named_tensors()
        .into_iter()
        .filter(|t| t.name.starts_with("backbone."))
        .inspect(|t| {
            assert_eq!(
                source.iter().find(|s| s.name == t.name).unwrap().values,
                t.values
            )
        })
        .count();
    assert_eq!(copied, 90);

    // safetensors out and back in.
    let st = dir.join("detector.safetensors");
    let (ok, out) = anchordist(&[
        "export",
        "safetensors",
        "--weights",
        s(&detector),
        "--out",
        s(&st),
    ]);
    assert!(ok, "{out}");
    let back = dir.join("back.adw");
    let (ok, out) = anchordist(&[
        "import",
        "safetensors",
        "--config",
        s(detector_cfg),
        "--weights",
        s(&st),
        "--out",
        s(&back),
    ]);
    assert!(ok, "{out}");
    assert_same_weights(&Model::load(&back).unwrap(), &detector_model, 0.0);
    // The file's own configuration, from its metadata, when --config is left out.
    let own = dir.join("own.adw");
    let (ok, out) = anchordist(&[
        "import",
        "safetensors",
        "--weights",
        s(&st),
        "--out",
        s(&own),
    ]);
    assert!(ok, "{out}");
    let own_model = Model::load(&own).unwrap();
    assert_eq!(own_model.config, detector_model.config);
    assert_same_weights(&own_model, &detector_model, 0.0);
    let file = std::fs::read(&st).unwrap();
    let reader = anchordist_weights::SafetensorsReader::parse(&file).unwrap();
    let anchors: serde_json::Value = serde_json::from_str(&reader.metadata()["anchors"]).unwrap();
    let head = detector_model.config.head.as_ref().unwrap();
    assert_eq!(anchors.as_array().unwrap().len(), head.predictors());
    assert_eq!(anchors[0]["distance"], head.anchor_distances[0]);
    // A file without a configuration needs --config, and says so.
    let bare = dir.join("bare.safetensors");
    let tensors = anchordist::weights::to_tensors(&detector_model.network);
    let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
    anchordist_weights::safetensors::save(&bare, &views, &Default::default()).unwrap();
    let (ok, out) = anchordist(&[
        "import",
        "safetensors",
        "--weights",
        s(&bare),
        "--out",
        s(&dir.join("bare.adw")),
    ]);
    assert!(
        !ok && out.contains("bare.safetensors") && out.contains("--config"),
        "{out}"
    );
    assert!(!dir.join("bare.adw").exists());

    // A weights file for another network: an error naming both files.
    let (ok, out) = anchordist(&[
        "import",
        "darknet",
        "--cfg",
        s(detector_cfg),
        "--weights",
        s(&weights),
        "--out",
        s(&dir.join("x.adw")),
    ]);
    assert!(!ok);
    assert!(
        out.contains("darknet19-small.weights") && out.contains("anchordist-mult0.125-416x128.cfg"),
        "{out}"
    );
    assert!(!dir.join("x.adw").exists());

    // A half-precision model file: every weight within f16's rounding, half the bytes.
    let half = dir.join("half.adw");
    let (ok, out) = anchordist(&[
        "export",
        "adw",
        "--weights",
        s(&detector),
        "--dtype",
        "f16",
        "--out",
        s(&half),
    ]);
    assert!(ok, "{out}");
    assert_same_weights(&Model::load(&half).unwrap(), &detector_model, 1.0 / 1024.0);
    let size = |p: &Path| std::fs::metadata(p).unwrap().len() as f64;
    assert!(size(&half) < 0.6 * size(&detector));
    let (ok, out) = anchordist(&[
        "export",
        "adw",
        "--weights",
        s(&detector),
        "--dtype",
        "f8",
        "--out",
        s(&half),
    ]);
    assert!(!ok && out.contains("--dtype f8"), "{out}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A safetensors file whose metadata declares another, larger network than its tensors hold
/// is refused, naming a missing tensor, before a network of the declared size is built.
#[test]
fn import_refuses_a_metadata_configuration_its_tensors_do_not_fill_before_building_it() {
    let dir = temp_dir().join("metadata-mismatch");
    std::fs::create_dir_all(&dir).unwrap();
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    );
    let exported = dir.join("small.safetensors");
    let (ok, text) = anchordist(&[
        "export",
        "safetensors",
        "--weights",
        model,
        "--out",
        s(&exported),
    ]);
    assert!(ok, "{text}");
    // The same tensors under the published network's configuration (50 M parameters).
    let published = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/anchordist-1280x384.cfg"
    ))
    .unwrap();
    let bytes = anchordist_weights::AlignedBytes::read(&exported).unwrap();
    let reader = anchordist_weights::SafetensorsReader::parse(bytes.as_bytes()).unwrap();
    let views: Vec<_> = reader.tensors().collect();
    let mut metadata = reader.metadata().clone();
    metadata.insert("config".into(), published.clone());
    let hostile = dir.join("hostile.safetensors");
    anchordist_weights::safetensors::save(&hostile, &views, &metadata).unwrap();

    let config = ModelConfig::from_cfg(&published).unwrap();
    let e = Model::check_tensors(&config, reader.tensors(), "hostile.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("hostile.safetensors") && e.contains("has shape"),
        "{e}"
    );
    let out = dir.join("m.adw");
    let (ok, text) = anchordist(&[
        "import",
        "safetensors",
        "--weights",
        s(&hostile),
        "--out",
        s(&out),
    ]);
    assert!(
        !ok && text.contains("does not fit its own metadata's configuration"),
        "{text}"
    );
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
