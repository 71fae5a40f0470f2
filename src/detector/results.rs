//! The result files of detecting on an image, as `anchordist detect --kitti-results` writes
//! them: a KITTI result file (16 fields per detection; see
//! [`Detection::to_kitti_object`]) and, for a model that predicts distance sigmas, each
//! detection's distance and sigma in `distance_sigma/` under it (a subfolder, so that KITTI's
//! tools, which read every `.txt` of the folder, see only results).

use std::path::Path;

use super::Detection;
use crate::data::kitti::format_label_line;
use crate::files::{create_dir, write_file, FileError};

/// The folder under a results folder that holds the distance sigmas.
pub const DISTANCE_SIGMA_DIR: &str = "distance_sigma";

/// The KITTI result file of `detections`, one line each; `names` holds each one's class
/// name, in order.
pub fn kitti_results(detections: &[Detection], names: &[&str]) -> String {
    detections
        .iter()
        .zip(names)
        .map(|(d, name)| format_label_line(&d.to_kitti_object(name)) + "\n")
        .collect()
}

/// Each detection's distance and its sigma in metres (`NaN` without one), one line each in
/// the order of [`kitti_results`].
pub fn distance_sigmas(detections: &[Detection]) -> String {
    detections
        .iter()
        .map(|d| {
            let sigma = d.distance_sigma.unwrap_or(f64::NAN);
            format!("{:.3} {sigma:.3}\n", d.distance)
        })
        .collect()
}

/// Writes `dir/{stem}.txt` ([`kitti_results`]) and, with `sigmas`,
/// `dir/distance_sigma/{stem}.txt` ([`distance_sigmas`]), each atomically.
pub fn write_kitti_results(
    dir: &Path,
    stem: &str,
    detections: &[Detection],
    names: &[&str],
    sigmas: bool,
) -> Result<(), FileError> {
    write_file(
        &dir.join(format!("{stem}.txt")),
        kitti_results(detections, names).as_bytes(),
    )?;
    if sigmas {
        let folder = dir.join(DISTANCE_SIGMA_DIR);
        create_dir(&folder)?;
        write_file(
            &folder.join(format!("{stem}.txt")),
            distance_sigmas(detections).as_bytes(),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::ObjectClass;

    fn car(distance_sigma: Option<f64>) -> Detection {
        Detection {
            class: 0,
            score: 0.75,
            bbox: [100.0, 120.0, 180.0, 170.0],
            distance: 20.0,
            distance_sigma,
            position: [2.0, 1.0, 19.8],
        }
    }

    #[test]
    fn results_are_kitti_result_lines() {
        let text = kitti_results(&[car(None), car(None)], &["Car", "Bus"]);
        let lines: Vec<Vec<f64>> = text
            .lines()
            .map(|l| l.split(' ').skip(1).map(|f| f.parse().unwrap()).collect())
            .collect();
        assert_eq!(lines.len(), 2);
        let f = &lines[0];
        // type, truncated, occluded, alpha, box, dimensions, location, rotation, score.
        assert_eq!(f.len(), 15);
        assert_eq!(&f[..2], [-1.0, -1.0]);
        assert!((f[2] + 2.0f64.atan2(19.8)).abs() < 1e-2);
        assert_eq!(&f[3..7], [100.0, 120.0, 180.0, 170.0]);
        let height = ObjectClass::Car.mean_dimensions().height as f64;
        assert!((f[7] - height).abs() < 1e-2);
        // The location is the bottom centre: half the class-mean height below the centre.
        assert!((f[11] - (1.0 + height / 2.0)).abs() < 1e-2);
        assert!((f[12] - 19.8).abs() < 1e-2);
        assert_eq!(f[13..], [0.0, 0.75]);
        // A class KITTI does not know is written as a car.
        assert!(text.lines().all(|l| l.starts_with("Car ")), "{text}");
    }

    #[test]
    fn sigmas_go_to_their_subfolder() {
        let dir = std::env::temp_dir().join(format!("anchordist-results-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let found = [car(Some(1.5)), car(None)];
        write_kitti_results(&dir, "000001", &found, &["Car", "Car"], true).unwrap();
        let sigmas = std::fs::read_to_string(dir.join("distance_sigma/000001.txt")).unwrap();
        assert_eq!(sigmas, "20.000 1.500\n20.000 NaN\n");
        assert_eq!(
            std::fs::read_to_string(dir.join("000001.txt")).unwrap(),
            kitti_results(&found, &["Car", "Car"])
        );
        write_kitti_results(&dir, "000002", &found, &["Car", "Car"], false).unwrap();
        assert!(!dir.join("distance_sigma/000002.txt").exists());
        let e = write_kitti_results(&dir.join("missing"), "x", &found, &["Car", "Car"], false)
            .unwrap_err();
        assert_eq!(e.path, dir.join("missing/x.txt"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
