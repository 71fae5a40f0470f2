//! The KITTI reader, dataset, loader and `anchordist dataset` on the real files in
//! `../shared/data/kitti`, read in place; each test skips, saying so, where they are absent.

use std::io::Write;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anchordist::boxes::ObjectClass;
use anchordist::camera::{box_corners, projected_bbox};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::kitti::{format_label_line, parse_labels, read_calib, read_labels, Calib};
use anchordist::data::loader::{Loader, LoaderConfig};

fn kitti_root() -> Option<PathBuf> {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti"));
    if root.join("training/label_2").is_dir() {
        Some(root.to_path_buf())
    } else {
        let _ = writeln!(
            std::io::stderr(),
            "skipping: KITTI data {} not found (see ../shared/data/kitti/SOURCE.md)",
            root.display()
        );
        None
    }
}

fn label_files(root: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root.join("training/label_2"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    files
}

/// Counted independently of this crate, with
/// `cat training/label_2/*.txt | awk '{c[$1]++} END {for (k in c) print k, c[k]}'`.
const CLASS_COUNTS: [(ObjectClass, usize); 9] = [
    (ObjectClass::Car, 28742),
    (ObjectClass::Van, 2914),
    (ObjectClass::Truck, 1094),
    (ObjectClass::Pedestrian, 4487),
    (ObjectClass::PersonSitting, 222),
    (ObjectClass::Cyclist, 1627),
    (ObjectClass::Tram, 511),
    (ObjectClass::Misc, 973),
    (ObjectClass::DontCare, 11295),
];

#[test]
fn all_7481_label_files_parse_with_the_awk_class_counts() {
    let Some(root) = kitti_root() else { return };
    let files = label_files(&root);
    assert_eq!(files.len(), 7481);
    let mut counts = BTreeMap::new();
    for f in &files {
        for o in read_labels(f).unwrap_or_else(|e| panic!("{e}")) {
            *counts.entry(o.object_class().unwrap()).or_insert(0usize) += 1;
        }
    }
    println!("{counts:?}");
    assert_eq!(counts, BTreeMap::from(CLASS_COUNTS));
}

#[test]
fn real_labels_and_calibs_survive_write_then_read_exactly() {
    let Some(root) = kitti_root() else { return };
    for f in label_files(&root).iter().step_by(7) {
        let objects = read_labels(f).unwrap();
        let text: String = objects
            .iter()
            .map(|o| format_label_line(o) + "\n")
            .collect();
        assert_eq!(parse_labels(&text, f).unwrap(), objects, "{}", f.display());
    }
    let dir = std::env::temp_dir().join(format!("anchordist-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for i in 0..30 {
        let c = read_calib(root.join(format!("training/calib/{i:06}.txt"))).unwrap();
        let out = dir.join(format!("{i:06}.txt"));
        anchordist::data::kitti::write_calib(&out, &c).unwrap();
        let back: Calib = read_calib(&out).unwrap();
        assert_eq!(back.to_text(), c.to_text());
        assert_eq!(back, c);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn projected_3d_boxes_match_labelled_2d_boxes_on_real_frames() {
    let Some(root) = kitti_root() else { return };
    let mut ious = Vec::new();
    for i in 0..30 {
        let calib = read_calib(root.join(format!("training/calib/{i:06}.txt"))).unwrap();
        let size = image::ImageReader::open(root.join(format!("training/image_2/{i:06}.png")))
            .unwrap()
            .into_dimensions()
            .unwrap();
        for o in read_labels(root.join(format!("training/label_2/{i:06}.txt"))).unwrap() {
            if o.object_class() != Some(ObjectClass::Car) || o.truncated != 0.0 || o.occluded != 0 {
                continue;
            }
            let corners = box_corners(
                &o.dimensions,
                o.location.map(f64::from),
                o.rotation_y.into(),
            );
            let b = projected_bbox(calib.p2(), &corners, Some(size)).expect("car in front");
            ious.push(b.iou(&o.bbox));
        }
    }
    ious.sort_by(f32::total_cmp);
    let median = ious[ious.len() / 2];
    println!(
        "{} unoccluded untruncated cars: median IoU {median:.4}, min {:.4}",
        ious.len(),
        ious[0]
    );
    assert!(ious.len() >= 20, "only {} cars", ious.len());
    assert!(median >= 0.9, "median IoU {median}");
}

#[test]
fn dataset_stats_prints_the_awk_class_counts_for_all_7481_frames() {
    let Some(root) = kitti_root() else { return };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(["dataset", "stats", "--data", root.to_str().unwrap()])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("7481 frames listed, 7481 read, 0 skipped"),
        "{stdout}"
    );
    for (class, count) in CLASS_COUNTS {
        let line = format!("  {:<15} {count:>7}\n", class.name());
        assert!(stdout.contains(&line), "{line:?} in\n{stdout}");
    }
}

#[test]
fn loader_batches_real_frames_at_network_resolution() {
    let Some(root) = kitti_root() else { return };
    let split = std::env::temp_dir().join(format!("anchordist-split-{}.txt", std::process::id()));
    let ids: String = (0..6).map(|i| format!("{i:06}\n")).collect();
    std::fs::write(&split, ids).unwrap();
    let dataset = Dataset::open(&root, Some(&split), DatasetConfig::default()).unwrap();
    std::fs::remove_file(&split).unwrap();
    let config = LoaderConfig {
        batch_size: 4,
        seed: 1,
        ..LoaderConfig::default()
    };
    let loader = Loader::new(dataset, config).unwrap();
    let batches: Vec<_> = loader.epoch(0).unwrap().map(|b| b.unwrap()).collect();
    assert_eq!(batches.len(), 2);
    assert_eq!(batches[0].images.shape(), [4, 3, 128, 416]);
    assert_eq!(batches[1].images.n(), 2);
    let cars: usize = batches
        .iter()
        .flat_map(|b| &b.targets)
        .map(|t| t.objects.len())
        .sum();
    // Frames 000000-000005 hold 5 cars (awk '$1 == "Car"' on their label files).
    assert_eq!(cars, 5);
    for t in batches.iter().flat_map(|b| &b.targets) {
        for o in &t.objects {
            assert!(
                o.bbox.right <= 415.5 && o.bbox.left >= -0.5,
                "{}: {:?}",
                t.frame,
                o.bbox
            );
            assert!(o.distance > 0.0 && o.distance < 100.0);
        }
    }
    assert!(loader.bad_frames().is_empty());
}

#[test]
fn dataset_stats_finds_the_split_under_the_data_folder() {
    let Some(root) = kitti_root() else { return };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_anchordist"))
        .args(["dataset", "stats", "--data", root.to_str().unwrap()])
        .args(["--split", "ImageSets/val.txt"])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("3769 frames listed, 3769 read, 0 skipped"),
        "{stdout}"
    );
}

/// `ObjectClass::mean_dimensions` is what KITTI's labels say.
#[test]
fn mean_heights_match_the_label_files() {
    let Some(root) = kitti_root() else { return };
    let mut sums: std::collections::HashMap<String, ([f64; 3], usize)> = Default::default();
    for entry in std::fs::read_dir(root.join("training/label_2")).unwrap() {
        let objects = anchordist::data::kitti::read_labels(entry.unwrap().path()).unwrap();
        for o in objects.iter().filter(|o| !o.is_dont_care()) {
            let e = sums.entry(o.class.clone()).or_default();
            let d = &o.dimensions;
            for (s, v) in e.0.iter_mut().zip([d.height, d.width, d.length]) {
                *s += v as f64;
            }
            e.1 += 1;
        }
    }
    for (name, (sum, n)) in sums {
        let class = anchordist::boxes::ObjectClass::parse(&name).unwrap();
        let d = class.mean_dimensions();
        for (want, s) in [d.height, d.width, d.length].into_iter().zip(sum) {
            let mean = s / n as f64;
            assert!(
                (want as f64 - mean).abs() < 6e-4,
                "{name}: {want} vs {mean}"
            );
        }
    }
}
