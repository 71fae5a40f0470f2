//! Models to and from `.adw` files: exact round trips, and clear errors for corrupt files,
//! foreign tensors and NaN weights.

use std::path::Path;

use anchordist::config::ModelConfig;
use anchordist::layers::Mode;
use anchordist::model::Model;
use anchordist::tensor::Tensor;
use anchordist::Threads;
use anchordist_weights::WeightFile;

fn small_model() -> Model {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/anchordist-mult0.125-416x128.cfg"
    ));
    let config = ModelConfig::from_cfg(&std::fs::read_to_string(path).unwrap()).unwrap();
    Model::new(config, 4).unwrap()
}

#[test]
fn save_and_load_give_the_same_outputs() {
    let model = small_model();
    let dir = std::env::temp_dir().join(format!("anchordist-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m.adw");
    model.save(&path).unwrap();
    let loaded = Model::load(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let from_bytes = Model::from_bytes(&bytes).unwrap();
    assert_eq!(loaded.config, model.config);
    let x = Tensor::from_vec(
        [1, 3, 128, 416],
        (0..3 * 128 * 416).map(|i| (i % 17) as f32 / 17.0).collect(),
    )
    .unwrap();
    let threads = Threads::single();
    let want = model
        .network
        .clone()
        .forward(&threads, &x, Mode::Inference)
        .unwrap()
        .clone();
    for mut m in [loaded, from_bytes] {
        assert_eq!(
            m.network
                .forward(&threads, &x, Mode::Inference)
                .unwrap()
                .data(),
            want.data()
        );
    }
    let file = WeightFile::load(&path).unwrap();
    assert_eq!(file.anchors.len(), 5);
    assert!(file.config_text.contains("[anchor_distance]"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn corrupt_and_mismatched_files_are_clear_errors() {
    let model = small_model();
    let bytes = model.to_weight_file().to_bytes().unwrap();
    // Truncated.
    let e = Model::from_bytes(&bytes[..bytes.len() / 2])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("model bytes:"), "{e}");
    // A flipped data byte fails the tensor's checksum.
    let mut flipped = bytes.clone();
    let at = flipped.len() - 100;
    flipped[at] ^= 0x40;
    let e = Model::from_bytes(&flipped).unwrap_err().to_string();
    assert!(
        e.to_lowercase().contains("checksum") || e.contains("crc"),
        "{e}"
    );
    // Tensors of another network.
    let mut file = model.to_weight_file();
    file.tensors.retain(|t| !t.name().starts_with("head.3"));
    let e = Model::from_bytes(&file.to_bytes().unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("head.3.conv.weight") && e.contains("missing"),
        "{e}"
    );
    // A NaN weight, named.
    let mut file = model.to_weight_file();
    let t = &file.tensors[0];
    let mut values: Vec<f32> = t.view().to_f32().unwrap().into_owned();
    values[3] = f32::NAN;
    file.tensors[0] =
        anchordist_weights::Tensor::from_f32(t.name(), t.shape().to_vec(), &values).unwrap();
    let e = Model::from_bytes(&file.to_bytes().unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("backbone.0.conv.weight"), "{e}");
    // A broken configuration names its line.
    let mut file = model.to_weight_file();
    file.config_text = file.config_text.replace("filters=4\n", "filters=four\n");
    let e = Model::from_bytes(&file.to_bytes().unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("line") && e.contains("filters"), "{e}");
    // A missing file names the path.
    let e = Model::load(Path::new("/nonexistent/m.adw"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/m.adw"), "{e}");
}

#[test]
fn a_model_stored_as_f16_keeps_its_outputs_within_a_tolerance() {
    let mut model = small_model();
    let x = Tensor::from_vec(
        [1, 3, 128, 416],
        (0..3 * 128 * 416).map(|i| (i % 23) as f32 / 23.0).collect(),
    )
    .unwrap();
    let threads = Threads::single();
    let want = model
        .network
        .forward(&threads, &x, Mode::Inference)
        .unwrap()
        .clone();
    for dtype in [
        anchordist_weights::DType::F16,
        anchordist_weights::DType::BF16,
    ] {
        let bytes = model.to_weight_file_as(dtype).unwrap().to_bytes().unwrap();
        assert!(bytes.len() < model.to_weight_file().to_bytes().unwrap().len() * 6 / 10);
        let mut half = Model::from_bytes(&bytes).unwrap();
        let got = half.network.forward(&threads, &x, Mode::Inference).unwrap();
        let scale = want.data().iter().map(|v| v.abs()).fold(0.0, f32::max);
        let err = got
            .data()
            .iter()
            .zip(want.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
            / scale;
        // f16 keeps 11 significant bits, bf16 8: through 23 layers the output moves by about
        // that many bits' worth, relative to the output's scale.
        let tolerance = if dtype == anchordist_weights::DType::F16 {
            5e-3
        } else {
            5e-2
        };
        assert!(
            err < tolerance,
            "{dtype:?}: max error {err} of the output scale {scale}"
        );
    }
}

#[test]
fn a_tensor_whose_shape_disagrees_with_the_cfg_is_named() {
    let model = small_model();
    let channels = model.config.head.as_ref().unwrap().output_channels();
    let mut file = model.to_weight_file();
    let i = file
        .tensors
        .iter()
        .position(|t| t.name() == "head.3.conv.bias")
        .unwrap();
    let wrong = vec![0.0; channels + 1];
    file.tensors[i] =
        anchordist_weights::Tensor::from_f32("head.3.conv.bias", vec![channels + 1], &wrong)
            .unwrap();
    let e = Model::from_bytes(&file.to_bytes().unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("head.3.conv.bias")
            && e.contains(&format!("[{}]", channels + 1))
            && e.contains(&format!("[{channels}]")),
        "{e}"
    );
}
