//! Every command that reads a file, run through the release binary under a 6 GiB address-space
//! limit on inputs made to exhaust memory or break a reader: models that declare huge inputs
//! or more parameters than they hold, truncated, corrupt and sparse huge files, configurations
//! of huge layers, PNG headers of 60000x60000, huge thread counts and input sizes. Each must
//! end with exit code 0, 1 or 2 (never a panic's 101, never a signal: an allocation failure
//! aborts), name the file at fault, and leave every input as it was.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

#[path = "support/address_limit.rs"]
mod address_limit;
#[path = "support/binary.rs"]
mod binary;
#[path = "support/hostile_files.rs"]
mod hostile_files;
#[path = "support/temp_dir.rs"]
mod temp_dir;

use address_limit::{limited, LIMIT_KIB};
use hostile_files::*;
use temp_dir::TempDir;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// What a file was: its length, modification time, and its bytes where it is small.
type Fingerprint = (u64, Option<SystemTime>, Option<Vec<u8>>);

/// Every file under `dir`, by path.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Fingerprint> {
    let mut files = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::metadata(&path).unwrap();
            if meta.is_dir() {
                stack.push(path);
            } else {
                // The sparse huge model is compared by its length and time alone.
                let bytes = (meta.len() < 64 << 20).then(|| std::fs::read(&path).unwrap());
                files.insert(path, (meta.len(), meta.modified().ok(), bytes));
            }
        }
    }
    files
}

/// The hostile inputs, all under `inputs/`; outputs go under `out/`.
struct Inputs {
    dir: TempDir,
}

impl Inputs {
    fn make() -> Inputs {
        let dir = TempDir::new("address-space");
        let inputs = dir.path("inputs");
        std::fs::create_dir_all(&inputs).unwrap();
        std::fs::create_dir_all(dir.path("out")).unwrap();
        let committed = Path::new(ROOT).join(COMMITTED_MODEL);
        let small_cfg = std::fs::read_to_string(
            Path::new(ROOT).join("configs/anchordist-mult0.125-416x128.cfg"),
        )
        .unwrap();
        // A small synthetic dataset, and a copy with one image's header claiming 60000x60000.
        let data = dir.str("inputs/data");
        let run = binary::run([
            "synth", "--out", &data, "--frames", "4", "--width", "416", "--height", "128",
        ]);
        assert!(run.ok(), "{}", run.text());
        let huge_image = dir.path("inputs/huge-image");
        copy_dir(Path::new(&data), &huge_image);
        let png = png_header_only(60000, 60000);
        std::fs::write(huge_image.join("training/image_2/000000.png"), &png).unwrap();
        std::fs::write(dir.path("inputs/huge.png"), &png).unwrap();
        let small = image::RgbImage::from_pixel(64, 32, image::Rgb([90, 90, 90]));
        small.save(dir.path("inputs/small.png")).unwrap();
        // Models; one whose single-image inference fits the limit on models, its batches of
        // evaluation (at a shape no detector reserved) not the address space.
        bad_models(&committed, &dir.path("inputs"));
        edited_model(&committed, &dir.path("inputs/big-input.adw"), |cfg| {
            with_input_size(cfg, 4096, 4096)
        });
        // Configurations and the files that go with them.
        std::fs::write(
            dir.path("inputs/huge-input.cfg"),
            with_input_size(&small_cfg, 8192, 8192),
        )
        .unwrap();
        std::fs::write(dir.path("inputs/wide.cfg"), wide_cfg(3636)).unwrap();
        std::fs::write(
            dir.path("inputs/heavy-head.cfg"),
            heavy_head_cfg(&small_cfg),
        )
        .unwrap();
        let header = anchordist_weights::DarknetHeader {
            major: 0,
            minor: 2,
            revision: 0,
            seen: 0,
        };
        let weights = anchordist_weights::darknet::to_bytes(&header, &[0.5; 200]).unwrap();
        std::fs::write(dir.path("inputs/tiny.weights"), weights).unwrap();
        std::fs::write(
            dir.path("inputs/huge.safetensors"),
            safetensors_declaring(&[1 << 20, 1 << 20, 3, 3]),
        )
        .unwrap();
        let anchors =
            std::fs::read(Path::new(ROOT).join("models/synth-car-k5-squared-anchors.json"))
                .unwrap();
        std::fs::write(
            dir.path("inputs/truncated.json"),
            &anchors[..anchors.len() / 2],
        )
        .unwrap();
        std::fs::create_dir_all(dir.path("inputs/run")).unwrap();
        std::fs::write(dir.path("inputs/run/metrics.jsonl"), corrupted(&anchors, 0)).unwrap();
        Inputs { dir }
    }

    /// `name` under `inputs/`.
    fn input(&self, name: &str) -> String {
        self.dir.str(&format!("inputs/{name}"))
    }

    /// `name` under `out/`.
    fn out(&self, name: &str) -> String {
        self.dir.str(&format!("out/{name}"))
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

/// One run: its arguments and the input its message must name (if one is at fault).
struct Case {
    args: Vec<String>,
    names: Option<String>,
}

fn case(args: &[&str], names: Option<&str>) -> Case {
    Case {
        args: args.iter().map(|s| s.to_string()).collect(),
        names: names.map(str::to_string),
    }
}

#[test]
fn no_input_makes_a_command_abort_panic_or_die_under_a_6_gib_limit() {
    let binary = env!("CARGO_BIN_EXE_anchordist");
    if limited(binary, LIMIT_KIB).is_none() {
        return;
    }
    let inputs = Inputs::make();
    let i = |name: &str| inputs.input(name);
    let o = |name: &str| inputs.out(name);
    let run_init = o("run-init");
    let huge_cfg = i("huge-input.cfg");
    let committed = format!("{ROOT}/{COMMITTED_MODEL}");
    let small_cfg = format!("{ROOT}/configs/anchordist-mult0.125-416x128.cfg");
    let anchors = format!("{ROOT}/models/synth-car-k5-squared-anchors.json");
    let (data, huge_data) = (i("data"), i("huge-image"));
    let bad_models = [
        "huge-input.adw",
        "undersized.adw",
        "huge-cfg.adw",
        "truncated.adw",
        "corrupt.adw",
        "sparse.adw",
    ];
    let huge = ["--max-width", "60000", "--max-height", "60000"];
    let mut cases = Vec::new();
    // Every bad model through detect; the commands that load one, through a few of them.
    for model in bad_models {
        let m = i(model);
        let args = ["detect", "--weights", &m, "--image", &i("small.png")];
        cases.push(case(&args, Some(&m)));
    }
    for model in ["huge-input.adw", "truncated.adw", "sparse.adw"] {
        let m = i(model);
        let w = ["--weights", m.as_str()];
        let d = ["--data", data.as_str()];
        for args in [
            [&["eval"][..], &w, &d].concat(),
            [&["calibrate"][..], &w, &d, &["--out", &o("calibrated.adw")]].concat(),
            [&["adapt"][..], &w, &d, &["--out", &o("adapted.adw")]].concat(),
            [&["debug", "dump"][..], &w, &d, &["--out", &o("dump.st")]].concat(),
            [&["export", "safetensors"][..], &w, &["--out", &o("m.st")]].concat(),
            [&["export", "onnx"][..], &w, &["--out", &o("m.onnx")]].concat(),
            [
                &["export", "adw"][..],
                &w,
                &["--dtype", "f32", "--out", &o("m.adw")],
            ]
            .concat(),
            [
                &["train", "--init"][..],
                &[m.as_str()],
                &d,
                &["--config", &small_cfg],
            ]
            .concat(),
        ] {
            let mut args = args.to_vec();
            if args[0] == "train" {
                args.extend(["--out", &run_init, "--minutes", "0.01"]);
            }
            cases.push(case(&args, Some(&m)));
        }
    }
    // Evaluation's batches of a large input (a shape no detector reserved): their buffers are
    // allocated fallibly, the error naming the model.
    let big = i("big-input.adw");
    let eval = ["eval", "--weights", &big, "--data", &data];
    cases.push(case(&eval, Some(&big)));
    // Configurations of huge layers or inputs, through train, import and repro.
    for cfg in [i("huge-input.cfg"), i("wide.cfg")] {
        let train = [
            "train",
            "--data",
            &data,
            "--config",
            &cfg,
            "--out",
            &o("run"),
            "--minutes",
            "0.01",
        ];
        cases.push(case(&train, Some(&cfg)));
        let import = [
            "import",
            "darknet",
            "--config",
            &cfg,
            "--weights",
            &i("tiny.weights"),
            "--out",
            &o("imported.adw"),
        ];
        cases.push(case(&import, None));
        let repro = [
            "repro",
            "--data",
            &data,
            "--config",
            &cfg,
            "--out",
            &o("repro"),
            "--ks",
            "1",
        ];
        cases.push(case(&repro, Some(&cfg)));
    }
    let st = i("huge.safetensors");
    let import = [
        "import",
        "safetensors",
        "--weights",
        &st,
        "--out",
        &o("st.adw"),
    ];
    cases.push(case(&import, Some(&st)));
    let import = [&import[..], &["--config", &huge_cfg]].concat();
    cases.push(case(&import, None));
    // A huge image, alone and in a dataset, with the image limits raised to let it through.
    let huge_png = i("huge.png");
    let detect = ["detect", "--weights", &committed, "--image", &huge_png];
    cases.push(case(&detect, Some(&huge_png)));
    let d = ["--data", huge_data.as_str()];
    for args in [
        [&["dataset", "check", "--decode"][..], &d, &huge].concat(),
        [&["dataset", "stats"][..], &d, &huge].concat(),
        [
            &["dataset", "show", "--out", &o("sheet.png")][..],
            &d,
            &huge,
        ]
        .concat(),
        [&["anchors", "--out", &o("anchors.json")][..], &d, &huge].concat(),
        [&["baseline", "svr", "--out", &o("svr.json")][..], &d, &huge].concat(),
        [&["eval", "--weights", &committed][..], &d].concat(),
        [
            &["detect", "--weights", &committed, "--dir"][..],
            &[&format!("{huge_data}/training/image_2")],
            &["--out", &o("detected")],
        ]
        .concat(),
    ] {
        cases.push(case(&args, Some("000000.png")));
    }
    // Truncated or garbage JSON and logs.
    let json = i("truncated.json");
    cases.push(case(
        &["config", "--anchors", &json, "--out", &o("a.cfg")],
        Some(&json),
    ));
    let log = i("garbage.jsonl");
    cases.push(case(
        &["curves", &log, "--out", &o("curves.png")],
        Some(&log),
    ));
    // Huge sizes and thread counts.
    for args in [
        &[
            "config",
            "--anchors",
            &anchors,
            "--width",
            "65536",
            "--height",
            "65536",
            "--out",
            &o("b.cfg"),
        ][..],
        &[
            "synth",
            "--out",
            &o("synth"),
            "--frames",
            "2",
            "--width",
            "60000",
            "--height",
            "60000",
        ],
        &[
            "bench", "infer", "--width", "8192", "--height", "8192", "--runs", "1",
        ],
        &["bench", "infer", "--k", "100000000", "--runs", "1"],
        &[
            "bench",
            "kernels",
            "--width",
            "8192",
            "--height",
            "8192",
            "--seconds",
            "0.01",
        ],
        &[
            "bench", "train", "--width", "8192", "--height", "8192", "--steps", "1",
        ],
        &[
            "train",
            "--data",
            &data,
            "--config",
            &small_cfg,
            "--out",
            &o("sizes"),
            "--sizes",
            "8192x8192",
        ],
        &[
            "--threads",
            "256",
            "detect",
            "--weights",
            &committed,
            "--image",
            &i("small.png"),
        ],
        &[
            "--threads",
            "100000",
            "detect",
            "--weights",
            &committed,
            "--image",
            &i("small.png"),
        ],
    ] {
        cases.push(case(args, None));
    }
    // Within the limit on training's estimate, beyond the address space: refused before the
    // first step by the probe of its memory, naming the flag the size came from.
    let probed = o("sizes-probed");
    let train = [
        "train",
        "--data",
        &data,
        "--config",
        &small_cfg,
        "--out",
        &probed,
        "--sizes",
        "8192x1536",
        "--batch",
        "2",
        "--epochs",
        "1",
        "--val-frames",
        "0",
    ];
    cases.push(case(&train, Some("--sizes 8192x1536")));
    // A model within the limits whose training state is not: refused before the first step,
    // naming the configuration.
    let heavy = i("heavy-head.cfg");
    let train = [
        "train",
        "--data",
        &data,
        "--config",
        &heavy,
        "--out",
        &o("heavy"),
        "--epochs",
        "1",
    ];
    cases.push(case(&train, Some(&heavy)));
    let before = snapshot(&inputs.dir.path("inputs"));
    let mut failures = Vec::new();
    for case in &cases {
        let mut command = limited(binary, LIMIT_KIB).unwrap();
        let run = binary::output(command.args(&case.args));
        let shown = format!("anchordist {}", case.args.join(" "));
        if !matches!(run.code, Some(0..=2)) {
            failures.push(format!(
                "{shown}: exit {:?}\n{}",
                run.code,
                tail(&run.stderr)
            ));
        } else if let Some(name) = &case.names {
            // Stderr, or stdout for `dataset check`, whose report lists the files.
            if run.code != Some(0) && !run.text().contains(name.as_str()) {
                failures.push(format!(
                    "{shown}: the message names no {name}\n{}",
                    tail(&run.stderr)
                ));
            }
        }
        if snapshot(&inputs.dir.path("inputs")) != before {
            failures.push(format!("{shown}: an input changed"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );
}

/// The last lines of a message, for a failure's report.
fn tail(text: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(6)..].join("\n")
}
