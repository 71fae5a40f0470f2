//! `anchordist debug dump` end to end: the file holds the batch, the outputs, every parameter's
//! gradient and the loss terms, is the same on a second run, and bad input is refused.

use std::path::PathBuf;

use anchordist::model::Model;
use anchordist_weights::SafetensorsReader;

#[path = "support/binary.rs"]
mod binary;

fn anchordist(args: &[&str]) -> (bool, String) {
    let run = binary::run(args);
    (run.ok(), run.text())
}

#[test]
fn dump_holds_a_whole_step_and_is_deterministic() {
    let dir = std::env::temp_dir().join(format!("anchordist-dump-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = |name: &str| -> PathBuf { dir.join(name) };
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let data = path("data");
    let model = model_path();
    let (ok, out) = anchordist(&[
        "synth",
        "--out",
        &s(&data),
        "--frames",
        "3",
        "--width",
        "207",
        "--height",
        "63",
    ]);
    assert!(ok, "{out}");
    let dump = |name: &str| {
        let out_path = path(name);
        let (ok, out) = anchordist(&[
            "--threads",
            "1",
            "debug",
            "dump",
            "--weights",
            model,
            "--data",
            &s(&data),
            "--frames",
            "2",
            "--out",
            &s(&out_path),
        ]);
        assert!(ok, "{out}");
        assert!(out.contains("loss"), "{out}");
        std::fs::read(out_path).unwrap()
    };
    let (first, second) = (dump("a.safetensors"), dump("b.safetensors"));
    assert_eq!(first, second, "two dumps of the same step differ");
    let reader = SafetensorsReader::parse(&first).unwrap();
    let model = Model::load(model.as_ref()).unwrap();
    let head = model.config.head.as_ref().unwrap();
    assert_eq!(
        reader.tensor("images").unwrap().shape(),
        &[2, 3, model.config.height, model.config.width]
    );
    let output = [
        2,
        head.output_channels(),
        model.config.height / 32,
        model.config.width / 32,
    ];
    for name in ["output", "inference_output", "output_grad"] {
        assert_eq!(reader.tensor(name).unwrap().shape(), &output, "{name}");
    }
    for t in model.network.trainable_tensors() {
        let grad = reader.tensor(&format!("grad.{}", t.name)).unwrap();
        assert_eq!(grad.shape(), t.shape.as_slice(), "{}", t.name);
    }
    let layers = model.config.network.layers.len();
    assert!(reader.tensor(&format!("layer.{}", layers - 1)).is_some());
    let terms: serde_json::Value = serde_json::from_str(&reader.metadata()["terms"]).unwrap();
    assert!(terms["total"].as_f64().unwrap() > 0.0);
    let frames: Vec<String> = serde_json::from_str(&reader.metadata()["frames"]).unwrap();
    assert_eq!(frames, ["000000", "000001"]);

    // With an augmentation seed the images change and the metadata says how.
    let augmented = path("augmented.safetensors");
    let (ok, out) = anchordist(&[
        "--threads",
        "1",
        "debug",
        "dump",
        "--weights",
        model_path(),
        "--data",
        &s(&data),
        "--frames",
        "2",
        "--augment-seed",
        "16",
        "--out",
        &s(&augmented),
    ]);
    assert!(ok, "{out}");
    let bytes = std::fs::read(&augmented).unwrap();
    let other = SafetensorsReader::parse(&bytes).unwrap();
    assert_ne!(
        other.tensor("images").unwrap().to_f32().unwrap(),
        reader.tensor("images").unwrap().to_f32().unwrap()
    );
    let changes: serde_json::Value =
        serde_json::from_str(&other.metadata()["augmentations"]).unwrap();
    assert_eq!(changes.as_array().unwrap().len(), 2);
    assert!(changes[0]["brightness"].is_number(), "{changes}");

    // More frames than the dataset has, and an existing output without --force.
    let (ok, out) = anchordist(&[
        "debug",
        "dump",
        "--weights",
        model_path(),
        "--data",
        &s(&data),
        "--frames",
        "9",
        "--out",
        &s(&path("c.safetensors")),
    ]);
    assert!(!ok && out.contains("fewer than the 9"), "{out}");
    assert!(!path("c.safetensors").exists());
    let (ok, out) = anchordist(&[
        "debug",
        "dump",
        "--weights",
        model_path(),
        "--data",
        &s(&data),
        "--out",
        &s(&path("a.safetensors")),
    ]);
    assert!(!ok && out.contains("--force"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn model_path() -> &'static str {
    concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    )
}
