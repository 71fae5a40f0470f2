//! `anchordist dataset check` through the binary, on the shared KITTI frames: a split of
//! frames that are whole passes; one that names frames whose images are not shared fails and
//! names them.

use std::ffi::OsStr;
use std::path::Path;

#[path = "support/binary.rs"]
mod binary;

fn check(split: &Path) -> (bool, String) {
    let args = [
        "dataset",
        "check",
        "--data",
        "../shared/data/kitti",
        "--split",
    ];
    let run = binary::run(args.iter().map(OsStr::new).chain([split.as_os_str()]));
    (run.ok(), run.text())
}

#[test]
fn a_split_is_whole_or_its_missing_files_are_named() {
    let kitti = Path::new("../shared/data/kitti/training/image_2/000000.png");
    if !kitti.exists() {
        eprintln!("skipped: ../shared/data/kitti is absent");
        return;
    }
    let dir = std::env::temp_dir().join(format!("anchordist-check-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let whole = dir.join("whole.txt");
    std::fs::write(&whole, "000000\n000007\n000029\n").unwrap();
    let (ok, text) = check(&whole);
    assert!(ok, "{text}");
    assert!(text.contains("3 frames checked"), "{text}");
    // The labels and calibrations of all 7481 frames are shared, but the images of 30 only.
    let partial = dir.join("partial.txt");
    std::fs::write(&partial, "000000\n000031\n000032\n").unwrap();
    let (ok, text) = check(&partial);
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(!ok, "{text}");
    assert!(text.contains("image missing: 2 frames"), "{text}");
    assert!(text.contains("000031.png"), "names the file: {text}");
}
