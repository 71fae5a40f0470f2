//! Image formats through the binary: `detect --dir` detects in the PNG and the JPEG frames of a
//! mixed folder, names the files it skips, says once which camera it assumed without
//! `--calib`, and refuses a folder without any image, naming it.

use std::path::{Path, PathBuf};

use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

/// Runs the binary: its exit code, stdout and stderr.
fn anchordist(args: &[&str]) -> (Option<i32>, String, String) {
    let run = binary::run(args);
    (run.code, run.stdout, run.stderr)
}

#[path = "support/binary.rs"]
mod binary;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-images-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn detect_dir_detects_in_png_and_jpeg_frames_and_names_what_it_skips() {
    let dir = scratch("mixed");
    // Synthetic frames with cars, from a seed the committed model was not trained on.
    for (index, name) in [(0, "a.png"), (1, "b.jpg"), (2, "c.JPEG")] {
        let frame = generate_frame(
            777,
            index,
            &FrameCamera::kitti(1242, 375),
            &SceneDetail::default(),
        )
        .unwrap();
        frame.image().save(dir.join(name)).unwrap();
    }
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
    let (code, stdout, stderr) =
        anchordist(&["detect", "--weights", MODEL, "--dir", s(&dir), "--json"]);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    for (line, name) in lines.iter().zip(["a.png", "b.jpg", "c.JPEG"]) {
        assert!(line["image"].as_str().unwrap().ends_with(name), "{line}");
        assert!(
            !line["detections"].as_array().unwrap().is_empty(),
            "no detection in {name}: {line}"
        );
    }
    assert!(
        stderr.contains("skipped") && stderr.contains("notes.txt"),
        "{stderr}"
    );
    // The default camera is announced once, with its intrinsics and the flag to set.
    assert_eq!(stderr.matches("no --calib given").count(), 1, "{stderr}");
    assert!(
        stderr.contains("fx 707.0, fy 707.0, cx 604.1, cy 180.5")
            && stderr.contains("--calib FILE")
            && stderr.contains("--camera FX,FY,CX,CY"),
        "{stderr}"
    );

    // With --calib there is nothing to announce.
    let calib = dir.join("calib.txt");
    anchordist::data::kitti::write_calib(
        &calib,
        &anchordist::data::synth::camera::calib(1242, 375),
    )
    .unwrap();
    let image = dir.join("a.png");
    let (code, stdout, stderr) = anchordist(&[
        "detect",
        "--weights",
        MODEL,
        "--image",
        s(&image),
        "--calib",
        s(&calib),
    ]);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    assert!(!stderr.contains("--calib"), "{stderr}");

    // --camera FX,FY,CX,CY is the same camera as the calib file's P2.
    let json = |camera: &[&str]| {
        let mut args = vec!["detect", "--weights", MODEL, "--image", s(&image), "--json"];
        args.extend(camera);
        anchordist(&args)
    };
    let p2 = anchordist::data::synth::camera::calib(1242, 375);
    let k = anchordist::camera::Intrinsics::from_projection(p2.p2());
    let given = format!("{},{},{},{}", k.fx, k.fy, k.cx, k.cy);
    let (code, by_camera, stderr) = json(&["--camera", &given]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(!stderr.contains("no --calib"), "{stderr}");
    let (_, by_calib, _) = json(&["--calib", s(&calib)]);
    assert_eq!(by_camera, by_calib);
    for bad in [
        "700,700,600",
        "0,700,600,180",
        "700,nan,600,180",
        "1e308,700,600,180",
        "700,700,600,1e9",
    ] {
        let (code, _, stderr) = json(&["--camera", bad]);
        assert_eq!(code, Some(2), "{bad}: {stderr}");
        assert!(stderr.contains("--camera"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn detect_dir_without_images_is_an_error_naming_the_folder() {
    let dir = scratch("empty");
    std::fs::write(dir.join("frame.bmp.txt"), "no image here").unwrap();
    let (code, stdout, stderr) = anchordist(&["detect", "--weights", MODEL, "--dir", s(&dir)]);
    assert_eq!(code, Some(1), "{stdout}{stderr}");
    assert!(stdout.is_empty(), "{stdout}");
    assert!(
        stderr.contains(s(&dir)) && stderr.contains("image (.png, .jpg or .jpeg)"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
