//! Hostile values through the binary: numeric flags out of range, a closed stdout, bad frames
//! and bad images, weights and calibrations that no model or camera can have. Each ends in a
//! clear refusal (clap's exit 2 for flags, 1 for data) or a quiet end, never a panic (101)
//! or a signal, and writes nothing it should not.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use anchordist::model::Model;

#[path = "support/temp_dir.rs"]
mod temp_dir;

use temp_dir::TempDir;

const SMALL_CFG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/configs/anchordist-mult0.125-416x128.cfg"
);
const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(args)
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Runs and expects exit status `code` with `needle` in the output.
fn expect(args: &[&str], code: i32, needle: &str) -> String {
    let out = run(args);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(code), "anchordist {args:?}:\n{t}");
    assert!(
        t.contains(needle),
        "anchordist {args:?} lacks {needle:?}:\n{t}"
    );
    t
}

/// A synthetic dataset of 8 frames (4 train, 4 val) in `dir/data`.
fn synth(dir: &TempDir) -> String {
    let data = dir.str("data");
    expect(
        &["synth", "--out", &data, "--frames", "8", "--threads", "2"],
        0,
        "8 frames",
    );
    data
}

fn frame_file(data: &str, folder: &str, id: &str, ext: &str) -> PathBuf {
    Path::new(data)
        .join("training")
        .join(folder)
        .join(format!("{id}.{ext}"))
}

#[test]
fn numeric_flags_out_of_range_are_usage_errors_that_write_nothing() {
    let dir = TempDir::new("refusals-flags");
    let out = dir.str("out");
    let train = [
        "train", "--data", "nowhere", "--config", SMALL_CFG, "--out", &out,
    ];
    for (flag, value) in [
        ("--minutes", "-1"),
        ("--minutes", "nan"),
        ("--minutes", "1e300"),
        ("--minutes", "inf"),
        ("--lr", "-1"),
        ("--lr", "nan"),
        ("--lr", "0"),
        ("--lr", "1e19"),
        ("--weight-decay", "nan"),
        ("--batch", "0"),
        ("--epochs", "0"),
        ("--epochs", "18446744073709551615"),
        ("--bbox-weight", "-1"),
        ("--max-bad-frames", "1.5"),
        ("--sizes", "416x100"),
        ("--sizes", "8224x8192"),
        ("--threads", "0"),
        ("--threads", "257"),
        ("--threads", "100000000000"),
        ("--zoom", "0.5"),
        ("--zoom", "5"),
        ("--zoom", "nan"),
        ("--zoom-p", "2"),
    ] {
        let arg = format!("{flag}={value}");
        expect(&[&train[..], &[arg.as_str()]].concat(), 2, flag);
    }
    for (cmd, flag, value) in [
        ("demo", "--minutes", "nan"),
        ("demo", "--minutes", "-1"),
        ("demo", "--minutes", "1e300"),
        ("demo", "--mult", "0"),
        ("repro", "--minutes-per-model", "nan"),
        ("repro", "--minutes-per-model", "1e300"),
        ("repro", "--lr", "-1"),
        ("repro", "--lr", "2"),
        ("repro", "--epochs-per-model", "0"),
    ] {
        let arg = format!("{flag}={value}");
        let data: &[&str] = if cmd == "repro" {
            &["--data", "nowhere"]
        } else {
            &[]
        };
        expect(&[&[cmd, "--out", &out, &arg], data].concat(), 2, flag);
    }
    for (flag, value) in [
        ("--mult", "0"),
        ("--mult", "nan"),
        ("--mult", "-0.25"),
        ("--mult", "1e30"),
        ("--width", "100"),
        ("--height", "0"),
        ("--width", "1000000"),
        ("--variant", "box"),
    ] {
        let arg = format!("{flag}={value}");
        expect(
            &["config", "--anchors", "a.json", "--out", &out, &arg],
            2,
            flag,
        );
    }
    for (flag, value) in [
        ("--score-threshold", "1.5"),
        ("--score-threshold", "nan"),
        ("--nms-iou", "-0.1"),
        ("--max-bad-frames", "-1"),
    ] {
        let arg = format!("{flag}={value}");
        expect(
            &[
                "detect",
                "--weights",
                MODEL,
                "--dir",
                "x",
                "--out",
                &out,
                &arg,
            ],
            2,
            flag,
        );
    }
    expect(
        &[
            "eval",
            "--weights",
            MODEL,
            "--data",
            "x",
            "--score-threshold=2",
        ],
        2,
        "--score-threshold",
    );
    expect(&["bench", "infer", "--width", "100"], 2, "--width");
    expect(&["bench", "train", "--mult", "nan"], 2, "--mult");
    expect(&["bench", "train", "--batch", "0"], 2, "--batch");
    expect(&["bench", "kernels", "--seconds", "nan"], 2, "--seconds");
    // Repetitions that would be kept in one allocation (it aborted), and times and frames
    // without end.
    expect(&["bench", "infer", "--runs", "99999999999"], 2, "--runs");
    expect(&["bench", "train", "--steps", "99999999999"], 2, "--steps");
    expect(&["bench", "kernels", "--seconds", "1e300"], 2, "--seconds");
    for cmd in ["synth", "demo"] {
        expect(
            &[cmd, "--out", &out, "--frames", "99999999999"],
            2,
            "--frames",
        );
    }
    assert!(
        !dir.path("out").exists(),
        "a refused command wrote its --out"
    );
}

#[test]
fn an_input_size_too_large_to_train_is_refused_before_any_step() {
    let dir = TempDir::new("refusals-sizes");
    let data = synth(&dir);
    let run_dir = dir.str("run");
    let t = expect(
        &[
            "train",
            "--data",
            &data,
            "--config",
            SMALL_CFG,
            "--out",
            &run_dir,
            "--sizes",
            "8192x8192",
            "--threads",
            "2",
        ],
        1,
        "8192x8192",
    );
    assert!(t.contains("more than the limit"), "{t}");
    assert!(!dir.path("run/model.adw").exists());
    assert!(!dir.path("run/last.adw").exists());
    expect(
        &[
            "bench",
            "train",
            "--width",
            "8192",
            "--height",
            "8192",
            "--threads",
            "1",
        ],
        1,
        "more than the limit",
    );
}

#[test]
fn zoom_is_refused_for_a_model_with_metric_distances_before_any_step() {
    let dir = TempDir::new("refusals-zoom");
    let data = synth(&dir);
    let run_dir = dir.str("run");
    // The committed models predate canonical distances.
    let metric_cfg = MODEL.replace(".adw", ".cfg");
    let zoom = |config: &str| {
        run(&[
            "train",
            "--data",
            &data,
            "--config",
            config,
            "--out",
            &run_dir,
            "--zoom",
            "1.5",
            "--epochs",
            "1",
            "--batch",
            "2",
            "--threads",
            "2",
        ])
    };
    let out = zoom(&metric_cfg);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains("zoom needs a head with canonical distances"),
        "{t}"
    );
    assert!(!dir.path("run/model.adw").exists());
    assert!(!dir.path("run/last.adw").exists());
    // A configuration with canonical distances trains with it.
    let out = zoom(SMALL_CFG);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(dir.path("run/model.adw").exists());
}

/// Starts `args` with its stdout a pipe whose reading end is closed at once, and returns its
/// exit status code (`None`: killed by a signal).
fn with_closed_stdout(args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn a_closed_stdout_ends_the_program_quietly() {
    let dir = TempDir::new("refusals-pipe");
    let data = synth(&dir);
    let images = format!("{data}/training/image_2");
    for args in [
        vec!["dataset", "stats", "--data", &data],
        vec![
            "detect",
            "--weights",
            MODEL,
            "--dir",
            &images,
            "--json",
            "--threads",
            "1",
        ],
        vec![
            "detect",
            "--weights",
            MODEL,
            "--dir",
            &images,
            "--threads",
            "1",
        ],
    ] {
        let (code, stderr) = with_closed_stdout(&args);
        assert!(
            matches!(code, Some(0) | Some(141)),
            "{args:?}: status {code:?}\n{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn a_resume_needs_a_checkpoint_and_survives_a_damaged_log() {
    let dir = TempDir::new("refusals-resume");
    let data = synth(&dir);
    let run_dir = dir.str("run");
    let train = |epochs: &str, resume: bool| {
        let mut args = vec![
            "train",
            "--data",
            &data,
            "--config",
            SMALL_CFG,
            "--out",
            &run_dir,
            "--epochs",
            epochs,
            "--batch",
            "2",
            "--threads",
            "2",
        ];
        if resume {
            args.push("--resume");
        }
        run(&args)
    };
    // Nothing to resume: refused naming the checkpoint, and nothing written.
    let out = train("1", true);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains("last.adw") && t.contains("no checkpoint"), "{t}");
    assert!(!dir.path("run").exists(), "{t}");
    // A log that is not even UTF-8 is cleaned on resuming, and the run draws its curves.
    let out = train("1", false);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let log = dir.path("run/metrics.jsonl");
    let mut damaged = std::fs::read(&log).unwrap();
    damaged.extend_from_slice(b"\xff\xfe garbage\n");
    std::fs::write(&log, damaged).unwrap();
    let out = train("2", true);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let kept = std::fs::read_to_string(&log).unwrap();
    assert!(
        !kept.contains("garbage") && kept.contains("\"step\""),
        "{kept}"
    );
}

#[test]
fn with_every_label_garbage_train_fails_and_writes_no_model() {
    let dir = TempDir::new("refusals-garbage");
    let data = synth(&dir);
    for entry in std::fs::read_dir(Path::new(&data).join("training/label_2")).unwrap() {
        std::fs::write(entry.unwrap().path(), "garbage\n").unwrap();
    }
    let run_dir = dir.str("run");
    for max in ["0.01", "1"] {
        let t = expect(
            &[
                "train",
                "--data",
                &data,
                "--config",
                SMALL_CFG,
                "--out",
                &run_dir,
                "--epochs",
                "1",
                "--threads",
                "2",
                "--max-bad-frames",
                max,
            ],
            1,
            "frames are bad",
        );
        assert!(t.contains("frame 00000"), "names no frame: {t}");
        assert!(!dir.path("run/model.adw").exists(), "{t}");
        assert!(!dir.path("run/last.adw").exists(), "{t}");
    }
}

#[test]
fn bad_frames_are_reported_by_train_and_eval_and_fail_them_above_the_limit() {
    let dir = TempDir::new("refusals-bad");
    let data = synth(&dir);
    let train_ids = std::fs::read_to_string(format!("{data}/ImageSets/train.txt")).unwrap();
    let val_ids = std::fs::read_to_string(format!("{data}/ImageSets/val.txt")).unwrap();
    let (bad_train, bad_val) = (
        train_ids.lines().next().unwrap(),
        val_ids.lines().next().unwrap(),
    );
    std::fs::write(frame_file(&data, "image_2", bad_train, "png"), b"not a png").unwrap();
    std::fs::write(frame_file(&data, "label_2", bad_val, "txt"), b"garbage\n").unwrap();
    let run_dir = dir.str("run");
    let train = |max: &str| {
        run(&[
            "train",
            "--data",
            &data,
            "--config",
            SMALL_CFG,
            "--out",
            &run_dir,
            "--epochs",
            "1",
            "--batch",
            "2",
            "--threads",
            "2",
            "--max-bad-frames",
            max,
        ])
    };
    // The default, 1%: one bad frame of four fails the run, naming it.
    let out = train("0.01");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains("frames are bad") && t.contains(bad_train), "{t}");
    assert!(!dir.path("run/model.adw").exists());
    std::fs::remove_dir_all(dir.path("run")).unwrap();
    // Allowed, they are reported with their ids and reasons.
    let out = train("0.5");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(0), "{t}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("1 of 4 training frames were bad")
            && stderr.contains(&format!("skipped frame {bad_train}: ")),
        "{stderr}"
    );
    assert!(
        stderr.contains("1 of 4 validation frames were bad")
            && stderr.contains(&format!("skipped frame {bad_val}: ")),
        "{stderr}"
    );
    let model = dir.str("run/model.adw");
    let eval = |max: &str| {
        run(&[
            "eval",
            "--weights",
            &model,
            "--data",
            &data,
            "--out",
            &dir.str("eval"),
            "--threads",
            "2",
            "--max-bad-frames",
            max,
        ])
    };
    let out = eval("0.01");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains("1 of 4 frames are bad") && t.contains(bad_val),
        "{t}"
    );
    let out = eval("0.25");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    assert!(
        stderr.contains("1 of 4 evaluation frames were bad")
            && stderr.contains(&format!("skipped frame {bad_val}: ")),
        "{stderr}"
    );
    // The commands that read every label (anchors, the SVR, 3D proj's mean dimensions) warn
    // once per bad frame, with one "warning:", and count them as train and eval do; anchors
    // reads the images' sizes too, so the bad image is a bad frame there, not the end.
    let anchors =
        |extra: &[&str]| run(&[&["anchors", "--data", &data, "--k", "2"][..], extra].concat());
    let out = anchors(&["--max-bad-frames", "0.25"]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    for id in [bad_train, bad_val] {
        assert!(
            stderr.contains(&format!("warning: skipped frame {id}: ")),
            "{stderr}"
        );
    }
    assert!(!stderr.contains("warning: warning:"), "{stderr}");
    assert!(stdout.contains("6 frames (2 skipped as bad)"), "{stdout}");
    // The default, 1%, fails naming both; --strict stops at the first, naming its file.
    let out = anchors(&[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains("2 of 8 frames are bad") && t.contains(bad_train) && t.contains(bad_val),
        "{t}"
    );
    let out = anchors(&["--strict"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains("error: ") && t.contains(&data), "{t}");
}

#[test]
fn detect_reports_a_bad_image_and_goes_on_with_the_others() {
    let dir = TempDir::new("refusals-detect-dir");
    let images = dir.path("images");
    std::fs::create_dir_all(&images).unwrap();
    let frame = image::RgbImage::from_pixel(416, 128, image::Rgb([90, 100, 110]));
    for name in ["a", "c"] {
        frame.save(images.join(format!("{name}.png"))).unwrap();
    }
    std::fs::write(images.join("b.png"), b"\x89PNG\r\n\x1a\n truncated").unwrap();
    let images = images.to_str().unwrap();
    let annotated = dir.str("annotated");
    let detect = |max: &str| {
        run(&[
            "detect",
            "--weights",
            MODEL,
            "--dir",
            images,
            "--out",
            &annotated,
            "--threads",
            "1",
            "--max-bad-frames",
            max,
        ])
    };
    let out = detect("0.5");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(0), "{t}");
    assert!(t.contains("a.png: ") && t.contains("c.png: "), "{t}");
    assert!(t.contains("skipped image") && t.contains("b.png"), "{t}");
    assert!(dir.path("annotated/c.png").exists());
    // Above the limit, the readable images are still done, then the command fails.
    std::fs::remove_dir_all(dir.path("annotated")).unwrap();
    let out = detect("0.01");
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains("1 of 3 frames are bad") && t.contains("b.png"),
        "{t}"
    );
    assert!(dir.path("annotated/c.png").exists(), "{t}");
}

#[test]
fn a_calibration_without_a_positive_focal_length_is_refused_naming_the_file() {
    let dir = TempDir::new("refusals-calib");
    let image = dir.path("frame.png");
    image::RgbImage::from_pixel(416, 128, image::Rgb([90, 100, 110]))
        .save(&image)
        .unwrap();
    let results = dir.str("results");
    for fx in ["0", "-721.5"] {
        let row = |fx: &str| format!("{fx} 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003");
        let identity = "1 0 0 0 0 1 0 0 0 0 1 0";
        let calib = format!(
            "P0: {p}\nP1: {p}\nP2: {p2}\nP3: {p}\nR0_rect: 1 0 0 0 1 0 0 0 1\n\
             Tr_velo_to_cam: {identity}\nTr_imu_to_velo: {identity}\n",
            p = row("721.5"),
            p2 = row(fx),
        );
        let calib_path = dir.path("calib.txt");
        std::fs::write(&calib_path, calib).unwrap();
        let t = expect(
            &[
                "detect",
                "--weights",
                MODEL,
                "--image",
                image.to_str().unwrap(),
                "--calib",
                calib_path.to_str().unwrap(),
                "--kitti-results",
                &results,
            ],
            1,
            "calib.txt",
        );
        assert!(t.contains("focal length"), "{t}");
        assert!(!dir.path("results/frame.txt").exists(), "{t}");
    }
}

#[test]
fn export_to_f16_refuses_a_weight_beyond_its_range_naming_the_tensor() {
    let dir = TempDir::new("refusals-f16");
    let mut model = Model::load(Path::new(MODEL)).unwrap();
    let name = {
        let mut tensors = model.network.named_tensors_mut();
        let t = tensors
            .iter_mut()
            .find(|t| t.name.ends_with("conv.weight"))
            .unwrap();
        t.values[3] = 70000.0;
        t.name.clone()
    };
    let big = dir.path("big.adw");
    model.save(&big).unwrap();
    let out = dir.str("small.adw");
    let t = expect(
        &[
            "export",
            "adw",
            "--weights",
            big.to_str().unwrap(),
            "--dtype",
            "f16",
            "--out",
            &out,
        ],
        1,
        &name,
    );
    assert!(t.contains("65504"), "{t}");
    assert!(!dir.path("small.adw").exists());
    // bf16 holds it.
    expect(
        &[
            "export",
            "adw",
            "--weights",
            big.to_str().unwrap(),
            "--dtype",
            "bf16",
            "--out",
            &out,
        ],
        0,
        "wrote",
    );
}

#[test]
fn importers_refuse_non_finite_weights_and_negative_variances_naming_the_tensor() {
    let dir = TempDir::new("refusals-import");
    let cfg = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.cfg"
    );
    let safetensors = dir.str("model.safetensors");
    expect(
        &[
            "export",
            "safetensors",
            "--weights",
            MODEL,
            "--out",
            &safetensors,
        ],
        0,
        "wrote",
    );
    let model = Model::load(Path::new(MODEL)).unwrap();
    for (suffix, value, needle) in [
        ("conv.weight", f32::NAN, "must be finite"),
        ("conv.weight", f32::INFINITY, "must be finite"),
        ("bn.running_var", -1.0, "variance"),
    ] {
        let mut bad = model.clone();
        let name = {
            let mut tensors = bad.network.named_tensors_mut();
            let t = tensors
                .iter_mut()
                .find(|t| t.name.ends_with(suffix))
                .unwrap();
            t.values[0] = value;
            t.name.clone()
        };
        let tensors = anchordist::weights::to_tensors(&bad.network);
        let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
        let bad_file = dir.path("bad.safetensors");
        anchordist_weights::safetensors::save(&bad_file, &views, &Default::default()).unwrap();
        let out = dir.str("imported.adw");
        let t = expect(
            &[
                "import",
                "safetensors",
                "--config",
                cfg,
                "--weights",
                bad_file.to_str().unwrap(),
                "--out",
                &out,
            ],
            1,
            &name,
        );
        assert!(t.contains(needle), "{t}");
        assert!(!dir.path("imported.adw").exists());
    }
}

#[cfg(unix)]
#[test]
fn an_output_that_is_not_a_regular_file_is_refused_and_left_as_it_was() {
    use std::os::unix::fs::FileTypeExt as _;
    // A socket stands for /dev/null and the other special files: the atomic write's rename
    // replaced them with a file (as root, /dev/null itself).
    let dir = TempDir::new("refusals-special");
    let socket = dir.path("socket");
    let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
    let anchors = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-squared-anchors.json"
    );
    let out = dir.str("socket");
    expect(
        &["config", "--anchors", anchors, "--out", &out],
        1,
        "not a regular file",
    );
    expect(
        &[
            "export",
            "safetensors",
            "--weights",
            MODEL,
            "--out",
            &out,
            "--force",
        ],
        1,
        "not a regular file",
    );
    assert!(std::fs::symlink_metadata(&socket)
        .unwrap()
        .file_type()
        .is_socket());
}
