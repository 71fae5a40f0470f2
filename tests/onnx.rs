//! `anchordist export onnx` and `detect --raw-out` through the binary: what the graph holds,
//! the refusals of an output that is the input or exists. ONNX Runtime's agreement with the
//! engine is checked by `.ci/onnx` (Python).

use std::path::{Path, PathBuf};

use anchordist::model::Model;
use anchordist_weights::{AlignedBytes, SafetensorsReader};

#[path = "support/binary.rs"]
mod binary;

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-onnx-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    haystack.windows(needle.len()).any(|w| w == needle)
}

#[test]
fn export_onnx_writes_the_folded_graph_and_refuses_to_overwrite() {
    let dir = temp_dir("export");
    let out = dir.join("m.onnx");
    let run = binary::run(["export", "onnx", "--weights", MODEL, "--out", s(&out)]);
    assert!(run.ok(), "{}", run.text());
    assert!(run.text().contains("[1, 30, 4, 13]"), "{}", run.text());
    let bytes = std::fs::read(&out).unwrap();
    let model = Model::load(Path::new(MODEL)).unwrap();
    let onnx = anchordist::onnx::to_onnx(&model).unwrap().to_bytes();
    assert_eq!(bytes, onnx, "the file is the library's encoding");
    for op in ["Conv", "LeakyRelu", "MaxPool"] {
        assert!(contains(&bytes, op.as_bytes()), "no {op}");
    }
    assert!(!contains(&bytes, b"BatchNormalization"));
    assert!(contains(&bytes, b"anchordist.head") && contains(&bytes, b"prior_boxes"));
    // Every convolution's weights are there.
    let weights: usize = (model.network.named_tensors().iter())
        .filter(|t| t.name.ends_with("conv.weight"))
        .map(|t| t.values.len())
        .sum();
    assert!(bytes.len() > 4 * weights, "{} bytes", bytes.len());

    let again = binary::run(["export", "onnx", "--weights", MODEL, "--out", s(&out)]);
    assert!(
        !again.ok() && again.text().contains("--force"),
        "{}",
        again.text()
    );
    let forced = binary::run([
        "export",
        "onnx",
        "--weights",
        MODEL,
        "--out",
        s(&out),
        "--force",
    ]);
    assert!(forced.ok(), "{}", forced.text());

    let copy = dir.join("copy.adw");
    std::fs::copy(MODEL, &copy).unwrap();
    let onto_input = binary::run([
        "export",
        "onnx",
        "--weights",
        s(&copy),
        "--out",
        s(&copy),
        "--force",
    ]);
    assert!(!onto_input.ok(), "{}", onto_input.text());
    assert!(
        onto_input.text().contains("--weights"),
        "{}",
        onto_input.text()
    );
    assert_eq!(std::fs::read(&copy).unwrap(), std::fs::read(MODEL).unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn detect_raw_out_writes_the_network_input_and_raw_output() {
    let dir = temp_dir("raw");
    let image = dir.join("frame.png");
    image::RgbImage::from_fn(100, 40, |x, y| image::Rgb([x as u8, y as u8, 128]))
        .save(&image)
        .unwrap();
    let raw = dir.join("raw");
    let run = binary::run([
        "detect",
        "--weights",
        MODEL,
        "--image",
        s(&image),
        "--camera",
        "100,100,50,20",
        "--raw-out",
        s(&raw),
    ]);
    assert!(run.ok(), "{}", run.text());
    let bytes = AlignedBytes::read(raw.join("frame.safetensors")).unwrap();
    let file = SafetensorsReader::parse(bytes.as_bytes()).unwrap();
    let shapes: Vec<(String, Vec<usize>)> = file
        .tensors()
        .map(|t| (t.name().to_string(), t.shape().to_vec()))
        .collect();
    assert!(
        shapes.contains(&("input".into(), vec![1, 3, 128, 416])),
        "{shapes:?}"
    );
    assert!(
        shapes.contains(&("pred".into(), vec![1, 30, 4, 13])),
        "{shapes:?}"
    );

    let onto_input = binary::run([
        "detect",
        "--weights",
        MODEL,
        "--image",
        s(&image),
        "--raw-out",
        s(&dir),
    ]);
    assert!(!onto_input.ok(), "{}", onto_input.text());
    std::fs::remove_dir_all(&dir).unwrap();
}
