//! Model files made to exhaust memory are refused for what they declare before anything is
//! allocated for it, through the library and through the binary; loading a model costs about
//! its parameters, and a first inference what the budget says. (Its own test binary: the
//! counting allocator sees every thread of the process.)

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};

use anchordist::camera::Intrinsics;
use anchordist::config::ModelConfig;
use anchordist::detector::Detector;
use anchordist::model::Model;
use anchordist::network::{Network, NetworkSpec, MAX_INFERENCE_BYTES};
use anchordist_weights::{DarknetHeader, Tensor, WeightFile};

#[path = "support/counting_allocator.rs"]
mod counting_allocator;
use counting_allocator::{held_bytes, peak_bytes, reset_peak};

const COMMITTED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);
const MIB: usize = 1 << 20;

/// Held by every test, so that each one's allocations are counted alone.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(PoisonError::into_inner)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("anchordist-hostile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Bytes allocated at the peak of `f`, above what was held before it.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = held_bytes();
    reset_peak();
    let out = f();
    (out, peak_bytes().saturating_sub(before))
}

#[path = "support/hostile_files.rs"]
mod hostile_files;
use hostile_files::{edited_model, wide_cfg, with_input_size};

/// The committed 416x128 model with its configuration's input size changed.
fn committed_at(dir: &Path, width: usize, height: usize) -> PathBuf {
    let out = dir.join(format!("committed-{width}x{height}.adw"));
    edited_model(Path::new(COMMITTED), &out, |cfg| {
        with_input_size(cfg, width, height)
    })
}

/// A model file in `dir` holding `cfg` and no tensors.
fn bare_model(dir: &Path, cfg: &str) -> PathBuf {
    hostile_files::bare_model(&dir.join("bare.adw"), cfg)
}

#[path = "support/binary.rs"]
mod binary;

fn anchordist(args: &[&str]) -> (i32, String) {
    let run = binary::run(args);
    (run.code.unwrap_or(-1), run.text())
}

#[test]
fn declared_tensors_are_the_built_networks() {
    let _serial = serial();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut specs: Vec<NetworkSpec> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "cfg"))
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            ModelConfig::from_cfg(&text).unwrap().network
        })
        .collect();
    assert!(specs.len() >= 7);
    specs.push(NetworkSpec::darknet19_classifier(1000, 0.25));
    for spec in specs {
        let declared = spec.declared_tensors().unwrap();
        let net = Network::new(spec, 0).unwrap();
        let built: Vec<(String, Vec<usize>)> = net
            .named_tensors()
            .into_iter()
            .map(|t| (t.name, t.shape))
            .collect();
        let declared: Vec<(String, Vec<usize>)> =
            declared.into_iter().map(|t| (t.name, t.shape)).collect();
        assert_eq!(declared, built);
    }
}

#[test]
fn the_published_network_fits_the_inference_budget() {
    let _serial = serial();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/anchordist-1280x384.cfg"),
    )
    .unwrap();
    let config = ModelConfig::from_cfg(&text).unwrap();
    let memory = config
        .network
        .inference_memory([1, 3, config.height, config.width])
        .unwrap();
    assert!(
        memory.total() < MAX_INFERENCE_BYTES / 2,
        "{memory:?}: the published network must fit with room to spare"
    );
}

#[test]
fn a_huge_input_in_a_models_configuration_is_refused_before_allocating() {
    let _serial = serial();
    let dir = temp_dir("input");
    let path = committed_at(&dir, 8192, 8192);
    let (result, peak) = peak_of(|| Model::load(&path));
    let message = result.unwrap_err().to_string();
    assert!(
        message.contains(&path.display().to_string())
            && message.contains("[net]")
            && message.contains("width=8192, height=8192")
            && message.contains("more than the 3.0 GiB"),
        "{message}"
    );
    assert!(peak < 64 * MIB, "refusing cost {peak} bytes");
    // The same model at a size within the budget loads and detects.
    let path = committed_at(&dir, 640, 192);
    let mut detector = Detector::from_file(&path, 1).unwrap();
    let image = image::RgbImage::from_pixel(64, 32, image::Rgb([90, 90, 90]));
    let camera = Intrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 32.0,
        cy: 16.0,
    };
    detector.detect(&image, &camera).unwrap();
    // A camera that cannot be one is refused, not turned into distances of 1e306 m.
    for bad in [
        Intrinsics {
            fx: 1e308,
            ..camera
        },
        Intrinsics { fy: 0.0, ..camera },
        Intrinsics {
            cx: f64::NAN,
            ..camera
        },
    ] {
        let message = detector.detect(&image, &bad).unwrap_err().to_string();
        assert!(message.starts_with("camera: "), "{message}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_tiny_file_declaring_many_parameters_is_refused_at_once() {
    let _serial = serial();
    let dir = temp_dir("tiny");
    // 1.2e8 weights: within every limit of the configuration, but not in a 1 KiB file.
    let path = bare_model(&dir, &wide_cfg(3636));
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(size < 2048, "{size} bytes");
    let (result, peak) = peak_of(|| Model::load(&path));
    let message = result.unwrap_err().to_string();
    let parameters = 3636 * 32768 + 32768 * 3 * 9 + 32768 + 3636;
    assert!(
        message.starts_with(&path.display().to_string())
            && message.contains(&format!("declares {parameters} parameters"))
            && message.contains("holds 0 bytes of tensor data"),
        "{message}"
    );
    assert!(peak < 16 * MIB, "refusing cost {peak} bytes");
    // 2.66e8 weights: the configuration alone is refused.
    let path = bare_model(&dir, &wide_cfg(8112));
    let (result, peak) = peak_of(|| Model::load(&path));
    let message = result.unwrap_err().to_string();
    assert!(
        message.starts_with(&path.display().to_string()),
        "{message}"
    );
    assert!(peak < 16 * MIB, "refusing cost {peak} bytes: {message}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_tensor_is_named_before_the_network_is_built() {
    let _serial = serial();
    let dir = temp_dir("missing");
    let mut file = WeightFile::load(COMMITTED).unwrap();
    file.tensors.retain(|t| t.name() != "head.3.conv.weight");
    // As f32, so that the file holds bytes enough for the parameters without it.
    file.tensors = file
        .tensors
        .iter()
        .map(|t| {
            let values = t.view().to_f32().unwrap();
            Tensor::from_f32(t.name(), t.shape().to_vec(), &values).unwrap()
        })
        .collect();
    let path = dir.join("missing.adw");
    file.save(&path).unwrap();
    let message = Model::load(&path).unwrap_err().to_string();
    assert!(
        message.starts_with(&path.display().to_string())
            && message.contains("tensor `head.3.conv.weight`")
            && message.contains("missing"),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_huge_file_is_refused_after_reading_its_header() {
    let _serial = serial();
    let dir = temp_dir("huge");
    let path = dir.join("huge.adw");
    std::fs::copy(COMMITTED, &path).unwrap();
    // 3 GiB of zeros after the model (a sparse file: no disk is used).
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(3 << 30).unwrap();
    drop(f);
    let (result, peak) = peak_of(|| Model::load(&path));
    let message = result.unwrap_err().to_string();
    assert!(
        message.starts_with(&path.display().to_string()) && message.contains("appended"),
        "{message}"
    );
    assert!(peak < 16 * MIB, "refusing cost {peak} bytes");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn darknet_weights_are_checked_against_the_cfg_before_building() {
    let _serial = serial();
    let dir = temp_dir("darknet");
    let path = dir.join("tiny.weights");
    let header = DarknetHeader {
        major: 0,
        minor: 2,
        revision: 0,
        seen: 0,
    };
    std::fs::write(
        &path,
        anchordist_weights::darknet::to_bytes(&header, &[0.5; 200]).unwrap(),
    )
    .unwrap();
    let config = ModelConfig::from_cfg(&wide_cfg(3636)).unwrap();
    let (result, peak) = peak_of(|| Model::from_darknet(config, &path));
    let message = result.unwrap_err().to_string();
    assert!(
        message.starts_with(&path.display().to_string()) && message.contains("ended after 200 of"),
        "{message}"
    );
    assert!(peak < 16 * MIB, "refusing cost {peak} bytes");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn loading_costs_about_the_parameters_and_a_first_inference_what_the_budget_says() {
    let _serial = serial();
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/synth-car-k5-mult0.25-640x192.adw");
    let (model, load_peak) = peak_of(|| Model::load(&path).unwrap());
    let config = model.config.clone();
    let memory = config
        .network
        .inference_memory([1, 3, config.height, config.width])
        .unwrap();
    let parameter_bytes = memory.parameter_bytes as usize;
    // The file (f16: half the parameters' f32 bytes) and the network's parameters.
    assert!(
        load_peak <= 2 * parameter_bytes,
        "loading {} parameter bytes cost {load_peak}",
        parameter_bytes
    );
    let image = image::RgbImage::from_pixel(1242, 375, image::Rgb([90, 90, 90]));
    let camera = Intrinsics {
        fx: 721.5,
        fy: 721.5,
        cx: 609.6,
        cy: 172.9,
    };
    // The GEMM library's per-thread scratch, made on its first use and kept, is no part of the
    // model's cost: a first detection on a copy makes it.
    let mut warm_up = Detector::new(model.clone(), 1).unwrap();
    warm_up.detect(&image, &camera).unwrap();
    drop(warm_up);
    let (_, detect_peak) = peak_of(|| {
        let mut detector = Detector::new(model, 1).unwrap();
        detector.detect(&image, &camera).unwrap();
        detector
    });
    // The parameters were held already; the resizer's buffers come on top of the budget.
    let cost = detect_peak + parameter_bytes;
    let allowed = memory.total() as usize + 8 * MIB;
    assert!(
        cost <= allowed,
        "a first inference cost {cost} bytes, more than the budget's {allowed}: {memory:?}"
    );
    // And the budget is an estimate, not a ceiling far above: the weight copies it counts
    // (Winograd's transformed and the packed products' weights) depend on the paths this CPU
    // takes, and so does the measured cost.
    assert!(
        memory.total() <= 2 * cost as u64,
        "the budget {} is more than twice a first inference's cost {cost}: {memory:?}",
        memory.total()
    );
}

#[test]
fn detect_refuses_a_huge_input_or_an_undersized_model_with_a_message() {
    let _serial = serial();
    let dir = temp_dir("cli");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    image::RgbImage::from_pixel(64, 32, image::Rgb([90, 90, 90]))
        .save(images.join("000000.png"))
        .unwrap();
    let huge = committed_at(&dir, 8192, 8192);
    let undersized = bare_model(&dir, &wide_cfg(3636));
    for (model, words) in [
        (&huge, "width=8192, height=8192"),
        (&undersized, "declares"),
    ] {
        let out = dir.join("out");
        let (code, text) = anchordist(&[
            "detect",
            "--weights",
            model.to_str().unwrap(),
            "--dir",
            images.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(code == 1 || code == 2, "exit {code}: {text}");
        assert!(
            text.contains(&model.display().to_string()) && text.contains(words),
            "{text}"
        );
        assert!(
            !out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(),
            "nothing is written"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn import_darknet_refuses_a_cfg_larger_than_its_weights() {
    let _serial = serial();
    let dir = temp_dir("cli-darknet");
    let cfg = dir.join("wide.cfg");
    std::fs::write(&cfg, wide_cfg(3636)).unwrap();
    let weights = dir.join("tiny.weights");
    let header = DarknetHeader {
        major: 0,
        minor: 2,
        revision: 0,
        seen: 0,
    };
    std::fs::write(
        &weights,
        anchordist_weights::darknet::to_bytes(&header, &[0.5; 200]).unwrap(),
    )
    .unwrap();
    let out = dir.join("out.adw");
    let (code, text) = anchordist(&[
        "import",
        "darknet",
        "--cfg",
        cfg.to_str().unwrap(),
        "--weights",
        weights.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(code == 1 || code == 2, "exit {code}: {text}");
    assert!(
        text.contains(&weights.display().to_string()) && text.contains("ended after 200 of"),
        "{text}"
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_detector_refuses_a_model_whose_input_was_enlarged_in_memory() {
    let _serial = serial();
    let mut model = Model::load(Path::new(COMMITTED)).unwrap();
    (model.config.width, model.config.height) = (8192, 8192);
    let (result, peak) = peak_of(|| Detector::new(model, 1));
    let message = result.unwrap_err().to_string();
    assert!(
        message.contains("8192x8192") && message.contains("more than the 3.0 GiB"),
        "{message}"
    );
    assert!(peak < MIB, "refusing cost {peak} bytes");
}

#[test]
fn a_detectors_first_inference_finds_its_weight_copies_made() {
    let _serial = serial();
    let model = Model::load(Path::new(COMMITTED)).unwrap();
    let image = image::RgbImage::from_pixel(64, 32, image::Rgb([90, 90, 90]));
    let camera = Intrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 32.0,
        cy: 16.0,
    };
    // The GEMM library's per-thread scratch is made by a first detection on a copy.
    let mut warm_up = Detector::new(model.clone(), 1).unwrap();
    warm_up.detect(&image, &camera).unwrap();
    drop(warm_up);
    let memory = model
        .config
        .network
        .inference_memory([1, 3, model.config.height, model.config.width])
        .unwrap();
    // The detector made every buffer and weight copy, fallibly: its first detection allocates
    // little beyond the resizer's buffers.
    let mut detector = Detector::new(model, 1).unwrap();
    let (_, peak) = peak_of(|| detector.detect(&image, &camera).unwrap().len());
    assert!(
        (peak as u64) < memory.weight_copy_bytes / 8,
        "a first detection allocated {peak} bytes: {memory:?}"
    );
}
