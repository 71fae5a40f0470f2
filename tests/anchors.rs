//! `anchordist anchors` on KITTI's label files, when they are present.

use std::io::Write;

use std::path::PathBuf;
use std::process::Command;

fn kitti() -> Option<PathBuf> {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti"));
    if root.join("training/label_2").is_dir() {
        Some(root)
    } else {
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: KITTI labels not found at {}",
            root.display()
        );
        None
    }
}

#[test]
fn kitti_car_anchors_in_every_format() {
    let Some(root) = kitti() else { return };
    let dir = std::env::temp_dir().join(format!("anchordist-anchors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut first_anchors = Vec::new();
    for format in ["normal", "log", "squared"] {
        let out = dir.join(format!("{format}.json"));
        let run = Command::new(env!("CARGO_BIN_EXE_anchordist"))
            .args(["anchors", "--data"])
            .arg(&root)
            .args([
                "--split",
                "ImageSets/train.txt",
                "--k",
                "5",
                "--format",
                format,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(
            run.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&run.stderr)
        );
        assert!(
            stdout.contains("| 4 |") && stdout.contains(format),
            "{stdout}"
        );
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let clusters = json["distance_clusters"].as_array().unwrap();
        let distances: Vec<f64> = clusters
            .iter()
            .map(|c| c["distance"].as_f64().unwrap())
            .collect();
        assert!(distances.windows(2).all(|w| w[0] < w[1]), "{distances:?}");
        let total: u64 = clusters.iter().map(|c| c["count"].as_u64().unwrap()).sum();
        assert_eq!(total, json["objects"].as_u64().unwrap());
        // Distance clusters are far tighter in distance than box clusters (docs/method.md §4).
        let mean_var = |key: &str| {
            json[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c["distance_variance"].as_f64().unwrap() * c["count"].as_f64().unwrap())
                .sum::<f64>()
                / total as f64
        };
        assert!(mean_var("distance_clusters") < 0.5 * mean_var("box_clusters"));
        first_anchors.push(distances[0]);
    }
    // Nearest anchor: log < normal < squared.
    assert!(
        first_anchors[1] < first_anchors[0] && first_anchors[0] < first_anchors[2],
        "{first_anchors:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
