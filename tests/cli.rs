//! The main job and the commands around a trained model, through the binary: a tiny demo,
//! then `eval --json` and `detect` on a synthetic frame and on a real KITTI frame.

use std::io::Write;
use std::path::Path;
use std::process::Command;

fn anchordist(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "anchordist {args:?} failed:\n{text}");
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn demo_then_eval_and_detect() {
    let dir = std::env::temp_dir().join(format!("anchordist-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let log = anchordist(&[
        "demo",
        "--out",
        out,
        "--frames",
        "16",
        "--minutes",
        "0.05",
        "--mult",
        "0.125",
        "--threads",
        "2",
    ]);
    assert!(
        log.contains("5/5") && log.contains("| association |"),
        "{log}"
    );
    for f in [
        "metrics.md",
        "metrics.json",
        "model.cfg",
        "run/model.adw",
        "run/last.adw",
        "run/metrics.jsonl",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    assert!(std::fs::read_dir(dir.join("frames")).unwrap().count() >= 2);
    // The committed model of the synthetic benchmark, on the same frames.
    let committed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("committed/metrics.json")).unwrap())
            .unwrap();
    let delta1 = committed["association"]["delta1"].as_f64().unwrap();
    assert!(
        delta1 > 0.7,
        "committed model's delta1 {delta1} on the demo's frames: {log}"
    );
    assert!(
        std::fs::read_dir(dir.join("committed/frames"))
            .unwrap()
            .count()
            >= 2
    );

    let model = dir.join("run/model.adw");
    let model = model.to_str().unwrap();
    let json = anchordist(&[
        "eval",
        "--weights",
        model,
        "--data",
        &format!("{out}/data"),
        "--json",
        "--out",
        &format!("{out}/eval"),
    ]);
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    for key in [
        "delta1", "delta2", "delta3", "abs_rel", "sq_rel", "rmse", "rmse_log",
    ] {
        assert!(v["association"][key].is_number(), "{key} in {json}");
    }
    assert_eq!(v["schema"], "anchordist.metrics/2", "{json}");
    let moderate = &v["detection"]["moderate"];
    for key in [
        "precision",
        "recall",
        "ap_all_points_iou50",
        "ap_r40_iou50",
        "ap_r40_iou70",
    ] {
        assert!(moderate[key].is_number(), "{key} in {json}");
    }
    for key in ["delta1", "rmse"] {
        assert!(moderate["depth"][key].is_number(), "{key} in {json}");
    }
    for baseline in ["ipm", "pinhole"] {
        assert!(v["baselines"][baseline]["rmse"].is_number(), "{json}");
        assert_eq!(v["bins"][baseline].as_array().unwrap().len(), 8, "{json}");
    }
    assert!(v["fps"].as_f64().unwrap() > 0.0, "{json}");
    for f in [
        "metrics.md",
        "metrics.csv",
        "bins.csv",
        "metrics.json",
        "x_error.png",
        "z_error.png",
    ] {
        assert!(dir.join("eval").join(f).exists(), "eval's {f} missing");
    }

    // The ablation on the demo's frames, k in {1, 2}, one format: trains 6 tiny models and the
    // 3D-projection network at k = 2, then a second run trains none of them again.
    let repro = format!("{out}/repro");
    let repro_args = [
        "repro",
        "--data",
        &format!("{out}/data"),
        "--out",
        &repro,
        "--ks",
        "1,2",
        "--formats",
        "squared",
        "--batch",
        "4",
        "--threads",
        "2",
    ];
    let log = anchordist(&repro_args);
    let table = std::fs::read_to_string(dir.join("repro/ablation.md")).unwrap();
    assert_eq!(table.lines().count(), 2 + 7 + 3, "{table}");
    for row in [
        "anchor distance (squared)",
        "| 3D proj (fitted 3D box) | ",
        "IPM (true box)",
        "SVR (true box)",
    ] {
        assert!(table.contains(row), "{row} missing: {table}");
    }
    let findings = std::fs::read_to_string(dir.join("repro/findings.md")).unwrap();
    assert_eq!(findings.matches("overall").count(), 6, "{findings}");
    assert!(findings.contains("than the SVR"), "{findings}");
    assert!(
        findings.contains("6. 3D proj's error grows with distance faster than anchor distance's")
            && findings.contains("   - squared: 3D proj grows "),
        "{findings}"
    );
    assert!(dir.join("repro/runs/k2-3d-proj/model.adw").exists());
    assert!(dir.join("repro/svr.json").exists());
    for f in ["z_error_k1.png", "x_error_k2.png", "rmse_fps.png"] {
        assert!(
            dir.join("repro/figures").join(f).exists(),
            "{f} missing: {log}"
        );
    }
    let trained = dir.join("repro/runs/k2-anchor-distance-squared/model.adw");
    let modified = || std::fs::metadata(&trained).unwrap().modified().unwrap();
    let before = modified();
    anchordist(&repro_args);
    assert_eq!(modified(), before, "repro trained a finished model again");
    // Its SVR baseline is kept too, and one of another seed is refused.
    let other_seed = Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(repro_args.iter().chain(&["--seed", "1"]))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&other_seed.stderr);
    assert!(
        !other_seed.status.success() && stderr.contains("svr.json") && stderr.contains("seed 0"),
        "{stderr}"
    );

    let frame = dir.join("data/training/image_2/000000.png");
    let detect = |extra: &[&str]| {
        let args = [
            "detect",
            "--weights",
            model,
            "--image",
            frame.to_str().unwrap(),
            "--json",
            "--score-threshold",
            "0.0",
        ];
        let json = anchordist(&[&args[..], extra].concat());
        let first: serde_json::Value = serde_json::from_str(json.lines().next().unwrap()).unwrap();
        (first, json)
    };
    let (v, json) = detect(&[]);
    let first = &v["detections"][0];
    assert!(
        first["distance"].is_number() && first["position"][2].is_number(),
        "{json}"
    );
    // The same frame with half weights: the same first detection, to rounding.
    let (h, half) = detect(&["--half-weights"]);
    let (d, d_half) = (
        first["distance"].as_f64(),
        h["detections"][0]["distance"].as_f64(),
    );
    assert!(
        (d.unwrap() - d_half.unwrap()).abs() <= 1e-2 * d.unwrap().abs(),
        "{json} {half}"
    );

    let kitti = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/kitti/training"
    ));
    match std::fs::read_dir(kitti.join("image_2"))
        .ok()
        .and_then(|mut d| d.next())
    {
        Some(entry) => {
            let image = entry.unwrap().path();
            let id = image.file_stem().unwrap().to_string_lossy().to_string();
            let calib = kitti.join(format!("calib/{id}.txt"));
            let text = anchordist(&[
                "detect",
                "--weights",
                model,
                "--image",
                image.to_str().unwrap(),
                "--calib",
                calib.to_str().unwrap(),
                "--out",
                &format!("{out}/real"),
                "--kitti-results",
                &format!("{out}/real/kitti"),
                "--score-threshold",
                "0.0",
            ]);
            assert!(text.contains("detections"), "{text}");
            assert!(
                dir.join(format!("real/{id}.png")).exists()
                    && dir.join(format!("real/{id}_bev.png")).exists()
            );
            let results =
                std::fs::read_to_string(dir.join(format!("real/kitti/{id}.txt"))).unwrap();
            assert!(
                results.lines().all(|l| l.split(' ').count() == 16),
                "{results}"
            );
        }
        None => {
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED: no KITTI frames at {}",
                kitti.display()
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `bench infer` and `bench train` print the JSON lines `../shared/bench/compare.py` reads.
#[test]
fn bench_infer_and_train_print_json() {
    let common = [
        "--mult", "0.125", "--width", "96", "--height", "64", "--json",
    ];
    let infer = anchordist(&[&["bench", "infer", "--runs", "2"][..], &common].concat());
    let v: serde_json::Value = serde_json::from_str(infer.trim()).unwrap();
    for key in ["median_ms", "min_ms", "gflop", "gflops"] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key} in {infer}");
    }
    assert!(v["half_weights_from_channels"].is_null(), "{infer}");
    // The half-weights flag and its key; the output's distance from im2col's either way.
    let half = anchordist(
        &[
            &["bench", "infer", "--runs", "2", "--half-weights", "64"][..],
            &common,
        ]
        .concat(),
    );
    let h: serde_json::Value = serde_json::from_str(half.trim()).unwrap();
    assert_eq!(h["half_weights_from_channels"].as_u64(), Some(64), "{half}");
    for v in [&v, &h] {
        let (max, rms) = (
            v["max_rel_diff_from_im2col"].as_f64(),
            v["rms_rel_diff_from_im2col"].as_f64(),
        );
        assert!(max.unwrap() < 1e-3 && rms.unwrap() < 1e-3, "{v}");
    }
    let train = anchordist(
        &[
            &["bench", "train", "--batch", "2", "--steps", "2"][..],
            &common,
        ]
        .concat(),
    );
    let v: serde_json::Value = serde_json::from_str(train.trim()).unwrap();
    for key in [
        "median_ms",
        "median_s",
        "ms_per_image",
        "train_gflop",
        "gflops",
    ] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key} in {train}");
    }
    let per_image = v["ms_per_image"].as_f64().unwrap();
    assert!((per_image * 2.0 - v["median_ms"].as_f64().unwrap()).abs() < 1e-6 * per_image);
}

/// `bench train --layers` times every layer's forward and backward, and the shares add up.
#[test]
fn bench_train_layers_prints_every_layer() {
    let out = anchordist(&[
        "bench", "train", "--mult", "0.125", "--width", "96", "--height", "64", "--batch", "2",
        "--steps", "2", "--layers",
    ]);
    let rows: Vec<Vec<&str>> = out
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| layer"))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
        .collect();
    let layers: Vec<&Vec<&str>> = rows.iter().filter(|r| !r[0].is_empty()).collect();
    assert_eq!(layers.len(), 27, "{out}");
    for (i, row) in layers.iter().enumerate() {
        assert_eq!(row[0], i.to_string(), "{out}");
        for ms in [row[3], row[4]] {
            assert!(ms.parse::<f64>().unwrap() >= 0.0, "{out}");
        }
    }
    assert!(layers[0][1].starts_with("conv3x3"), "{out}");
    let share: f64 = rows
        .iter()
        .map(|r| r[5].trim_end_matches('%').parse::<f64>().unwrap())
        .sum();
    assert!((share - 100.0).abs() < 1.0, "shares add to {share}: {out}");
    assert!(rows.iter().any(|r| r[1] == "loss") && rows.iter().any(|r| r[1] == "Adam's update"));
}
