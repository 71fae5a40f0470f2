//! Outputs that alias inputs, through the binary: every command that writes refuses an output
//! that is, holds or lies inside one of its inputs (or a KITTI dataset's folders), and one that would
//! replace a dataset, model or run without `--force`, with exit code 1, a message naming both
//! paths and nothing written. Also: temporaries of killed writers are removed, and errors name
//! their file once.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anchordist::config::ModelConfig;
use anchordist::model::Model;
use anchordist::network::NetworkSpec;

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);
const CONFIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/configs/anchordist-mult0.125-416x128.cfg"
);

#[path = "support/binary.rs"]
mod binary;

/// Runs the binary: its exit code and its stdout and stderr together.
fn anchordist(args: &[&str]) -> (Option<i32>, String) {
    let run = binary::run(args);
    (run.code, run.text())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-paths-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                files.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    files
}

/// Runs `args`, which must be refused with exit code 1 and a message naming every one of
/// `named`, leaving `dir` exactly as it was.
fn refused(dir: &Path, args: &[&str], named: &[&str]) -> String {
    let before = snapshot(dir);
    let (code, text) = anchordist(args);
    assert_eq!(code, Some(1), "{args:?} was not refused:\n{text}");
    for name in named {
        assert!(
            text.contains(name),
            "{args:?}: {name} not named in:\n{text}"
        );
    }
    assert!(
        snapshot(dir) == before,
        "{args:?} wrote or changed files:\n{text}"
    );
    text
}

/// A small KITTI-layout dataset under `dir/data`.
fn dataset(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    let (code, text) = anchordist(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "4",
        "--width",
        "416",
        "--height",
        "128",
        "--threads",
        "1",
    ]);
    assert_eq!(code, Some(0), "{text}");
    data
}

#[test]
fn detect_refuses_to_write_over_its_frames_and_a_datasets_labels() {
    let dir = scratch("detect");
    let data = dataset(&dir);
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for f in ["000000.png", "000001.png"] {
        std::fs::copy(data.join("training/image_2").join(f), frames.join(f)).unwrap();
    }
    let detect = ["detect", "--weights", MODEL];
    refused(
        &dir,
        &[&detect[..], &["--dir", s(&frames), "--out", s(&frames)]].concat(),
        &["--out", "--dir", s(&frames), "is the same as"],
    );
    let image = frames.join("000000.png");
    refused(
        &dir,
        &[&detect[..], &["--image", s(&image), "--out", s(&frames)]].concat(),
        &["contains", s(&image)],
    );
    let labels = data.join("training/label_2");
    refused(
        &dir,
        &[
            &detect[..],
            &[
                "--dir",
                s(&data.join("training/image_2")),
                "--kitti-results",
                s(&labels),
            ],
        ]
        .concat(),
        &["--kitti-results", s(&labels), "KITTI dataset"],
    );
    // The same ground truth reached from frames elsewhere, through `..`.
    let dotted = frames.join("../data/training/label_2");
    refused(
        &dir,
        &[
            &detect[..],
            &["--dir", s(&frames), "--kitti-results", s(&dotted)],
        ]
        .concat(),
        &["KITTI dataset"],
    );
    refused(
        &dir,
        &[
            &detect[..],
            &[
                "--image",
                s(&image),
                "--out",
                s(&dir.join("frames/../frames/x/..")),
            ],
        ]
        .concat(),
        &["contains"],
    );
    // A separate folder is fine.
    let annotated = dir.join("annotated");
    let (code, text) =
        anchordist(&[&detect[..], &["--dir", s(&frames), "--out", s(&annotated)]].concat());
    assert_eq!(code, Some(0), "{text}");
    assert!(annotated.join("000001_bev.png").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn import_and_export_refuse_to_replace_their_input_or_an_existing_model() {
    let dir = scratch("export");
    let model = dir.join("m.adw");
    std::fs::copy(MODEL, &model).unwrap();
    for to in [&["safetensors"][..], &["adw", "--dtype", "f16"]] {
        let mut args = vec!["export"];
        args.extend(to);
        args.extend(["--weights", s(&model), "--out", s(&model)]);
        refused(
            &dir,
            &args,
            &["--weights", "--out", "m.adw", "is the same as"],
        );
        // Even when told to overwrite: that would destroy the input.
        args.push("--force");
        refused(&dir, &args, &["is the same as"]);
    }
    let st = dir.join("m.safetensors");
    let (code, text) = anchordist(&[
        "export",
        "safetensors",
        "--weights",
        s(&model),
        "--out",
        s(&st),
    ]);
    assert_eq!(code, Some(0), "{text}");
    let export_again = [
        "export",
        "safetensors",
        "--weights",
        s(&model),
        "--out",
        s(&st),
    ];
    refused(
        &dir,
        &export_again,
        &["m.safetensors", "already exists", "--force"],
    );
    let (code, text) = anchordist(&[&export_again[..], &["--force"]].concat());
    assert_eq!(code, Some(0), "{text}");
    refused(
        &dir,
        &[
            "import",
            "safetensors",
            "--config",
            CONFIG,
            "--weights",
            s(&st),
            "--out",
            s(&st),
        ],
        &["--out", "--weights", "m.safetensors"],
    );
    refused(
        &dir,
        &[
            "import",
            "safetensors",
            "--config",
            CONFIG,
            "--weights",
            s(&st),
            "--out",
            s(&model),
        ],
        &["m.adw", "already exists"],
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn synth_train_eval_and_repro_refuse_to_replace_data_or_a_run() {
    let dir = scratch("data");
    let data = dataset(&dir);
    let synth = [
        "synth",
        "--out",
        s(&data),
        "--frames",
        "2",
        "--width",
        "416",
        "--height",
        "128",
        "--seed",
        "9",
    ];
    refused(&dir, &synth, &[s(&data), "already exists", "--force"]);
    let (code, text) = anchordist(&[&synth[..], &["--force"]].concat());
    assert_eq!(code, Some(0), "{text}");

    refused(
        &dir,
        &["demo", "--out", s(&data.join("training"))],
        &["--out", "KITTI dataset"],
    );

    // A fresh run where a run's models lie (but no checkpoint) is refused; nothing is written.
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    for f in ["best.adw", "model.adw"] {
        std::fs::copy(MODEL, run.join(f)).unwrap();
    }
    let train = [
        "train",
        "--data",
        s(&data),
        "--config",
        CONFIG,
        "--epochs",
        "1",
    ];
    refused(
        &dir,
        &[&train[..], &["--out", s(&run)]].concat(),
        &[s(&run), "best.adw", "model.adw", "--force"],
    );
    refused(
        &dir,
        &[&train[..], &["--out", s(&data)]].concat(),
        &["--out", "is the same as", "--data"],
    );
    refused(
        &dir,
        &[
            &train[..],
            &[
                "--init",
                s(&run.join("best.adw")),
                "--force",
                "--out",
                s(&run),
            ],
        ]
        .concat(),
        &["contains", "--init"],
    );
    refused(
        &dir,
        &[
            "eval",
            "--weights",
            MODEL,
            "--data",
            s(&data),
            "--out",
            s(&data),
        ],
        &["--out", "--data", "is the same as"],
    );
    refused(
        &dir,
        &[
            "repro",
            "--data",
            s(&data),
            "--out",
            s(&data.join("ImageSets")),
        ],
        &["--out", "lies inside", "--data"],
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn train_names_the_output_folder_it_cannot_create() {
    let dir = scratch("train-out");
    let data = dataset(&dir);
    let file = dir.join("not-a-folder");
    std::fs::write(&file, b"").unwrap();
    let out = file.join("run");
    let (code, text) = anchordist(&[
        "train",
        "--data",
        s(&data),
        "--config",
        CONFIG,
        "--out",
        s(&out),
        "--epochs",
        "1",
    ]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains(s(&out)), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[cfg(target_os = "linux")]
#[test]
fn a_write_into_a_folder_removes_the_temporaries_of_killed_writers() {
    let dir = scratch("stale");
    // No process has an id above the kernel's limit of 2^22.
    let stale = [".last.adw.4999999-0.tmp", ".m.adw.4999998-3.tmp"];
    for name in stale {
        std::fs::write(dir.join(name), b"half a checkpoint").unwrap();
    }
    let keep = dir.join(".notes.tmp");
    std::fs::write(&keep, b"").unwrap();
    let (code, text) = anchordist(&[
        "export",
        "adw",
        "--weights",
        MODEL,
        "--out",
        s(&dir.join("m.adw")),
    ]);
    assert_eq!(code, Some(0), "{text}");
    for name in stale {
        assert!(!dir.join(name).exists(), "{name} is left");
    }
    assert!(keep.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn model_errors_name_the_file_once() {
    let dir = scratch("errors");
    let missing = dir.join("missing.adw");
    let (code, text) = anchordist(&[
        "export",
        "adw",
        "--weights",
        s(&missing),
        "--out",
        s(&dir.join("x.adw")),
    ]);
    assert_eq!(code, Some(1), "{text}");
    assert_eq!(text.matches("missing.adw").count(), 1, "{text}");
    assert_eq!(text.matches("os error 2").count(), 1, "{text}");

    // A model without a detection head, given to detect: the message names the file.
    let classifier = dir.join("classifier.adw");
    let config = ModelConfig {
        width: 64,
        height: 64,
        channels: 3,
        network: NetworkSpec::darknet19_classifier(10, 0.125),
        head: None,
        darknet_net_options: Vec::new(),
        darknet_output: Vec::new(),
    };
    Model::new(config, 0).unwrap().save(&classifier).unwrap();
    let (code, text) = anchordist(&["detect", "--weights", s(&classifier), "--dir", s(&dir)]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("classifier.adw") && text.contains("[anchor_distance] head"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
