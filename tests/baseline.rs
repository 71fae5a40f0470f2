//! `anchordist baseline svr` and `eval --svr`, through the binary: the SVR fitted on a small
//! synthetic dataset's training split, written as a model file that `eval` evaluates beside
//! the geometric baselines; an existing file is replaced only with `--force`, an output over
//! the split is refused, and a broken model file is refused naming the file and the field.

use std::path::{Path, PathBuf};

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

#[path = "support/binary.rs"]
mod binary;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-baseline-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn fits_the_svr_and_eval_reports_it_beside_the_geometric_baselines() {
    let dir = scratch();
    let data = dir.join("data");
    let run = binary::run([
        "synth",
        "--out",
        s(&data),
        "--frames",
        "24",
        "--width",
        "416",
        "--height",
        "128",
        "--threads",
        "1",
    ]);
    assert!(run.ok(), "{}", run.text());
    let svr = dir.join("svr.json");
    let fit = |extra: &[&str]| {
        let args = [
            "baseline",
            "svr",
            "--data",
            s(&data),
            "--split",
            "ImageSets/train.txt",
            "--out",
            s(&svr),
            "--threads",
            "2",
        ];
        binary::run(args.iter().chain(extra))
    };
    let run = fit(&[]);
    assert!(run.ok(), "{}", run.text());
    assert!(run.stdout.contains("(chosen)"), "{}", run.stdout);
    let model: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&svr).unwrap()).unwrap();
    assert_eq!(model["format"], "anchordist-svr");
    assert_eq!(model["version"], 1);
    assert_eq!(model["selection"]["grid"].as_array().unwrap().len(), 18);
    assert!(!model["support_vectors"].as_array().unwrap().is_empty());

    // An existing model file is replaced only with --force; the split is never written over.
    let before = std::fs::read(&svr).unwrap();
    let run = fit(&[]);
    assert_eq!(run.code, Some(1), "{}", run.text());
    assert!(run.stderr.contains("--force"), "{}", run.stderr);
    assert_eq!(std::fs::read(&svr).unwrap(), before);
    assert!(fit(&["--force"]).ok());
    assert_eq!(
        std::fs::read(&svr).unwrap(),
        before,
        "the fit is deterministic"
    );
    let split = data.join("ImageSets/train.txt");
    let split_text = std::fs::read(&split).unwrap();
    let run = binary::run([
        "baseline",
        "svr",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--out",
        s(&split),
        "--force",
    ]);
    assert_eq!(run.code, Some(1), "{}", run.text());
    assert_eq!(std::fs::read(&split).unwrap(), split_text);

    let eval = |svr: &Path, out: &str| {
        binary::run([
            "eval",
            "--weights",
            MODEL,
            "--data",
            s(&data),
            "--svr",
            s(svr),
            "--json",
            "--out",
            s(&dir.join(out)),
            "--threads",
            "2",
        ])
    };
    let run = eval(&svr, "eval");
    assert!(run.ok(), "{}", run.text());
    let v: serde_json::Value = serde_json::from_str(run.stdout.trim()).unwrap();
    let (svr_metrics, pinhole) = (&v["baselines"]["svr"], &v["baselines"]["pinhole"]);
    assert_eq!(svr_metrics["count"], pinhole["count"], "{}", run.stdout);
    let abs_rel = svr_metrics["abs_rel"].as_f64().unwrap();
    assert!(
        abs_rel < 0.3,
        "SVR AbsRel {abs_rel} on its own data's val split"
    );
    assert_eq!(v["bins"]["svr"].as_array().unwrap().len(), 8);
    let table = std::fs::read_to_string(dir.join("eval/metrics.md")).unwrap();
    assert!(table.contains("| SVR (true box) |"), "{table}");

    // A broken model file: the error names the file and the field.
    let broken = dir.join("broken.json");
    let text = std::fs::read_to_string(&svr)
        .unwrap()
        .replacen("\"gamma\": ", "\"gamma\": -", 1);
    std::fs::write(&broken, text).unwrap();
    let run = eval(&broken, "eval-broken");
    assert_eq!(run.code, Some(1), "{}", run.text());
    assert!(
        run.stderr.contains("broken.json") && run.stderr.contains("params.gamma"),
        "{}",
        run.stderr
    );
    assert!(!dir.join("eval-broken").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
