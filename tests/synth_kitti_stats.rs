//! Recomputes the KITTI `Car` statistics embedded in `data::synth::kitti_stats` from the label
//! files in `../shared/data/kitti/training/label_2`, prints them and checks that they agree;
//! checks the embedded camera against frame 000000's calib file. Skipped, with a message,
//! where the files are not on the machine.

use std::io::Write;

use std::path::Path;

use anchordist::boxes::ObjectClass;
use anchordist::camera::distance;
use anchordist::data::kitti::read_labels;
use anchordist::data::synth::kitti_stats::*;

#[test]
fn embedded_car_statistics_are_kittis() {
    let dir = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/kitti/training/label_2"
    ));
    if !dir.is_dir() {
        let _ = writeln!(
            std::io::stderr(),
            "skipping: KITTI labels {} not found",
            dir.display()
        );
        return;
    }
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    let mut cars = Vec::new();
    let mut per_frame = vec![0u32; CARS_PER_FRAME_HISTOGRAM.len()];
    for f in &files {
        let objects = read_labels(f).unwrap();
        let frame_cars: Vec<_> = objects
            .into_iter()
            .filter(|o| o.object_class() == Some(ObjectClass::Car))
            .collect();
        per_frame[frame_cars.len()] += 1;
        cars.extend(frame_cars);
    }
    eprintln!("{} frames, {} Car labels", files.len(), cars.len());
    assert_eq!(cars.len(), CAR_COUNT);
    assert_eq!(per_frame, CARS_PER_FRAME_HISTOGRAM);

    let mut d: Vec<f64> = cars
        .iter()
        .map(|c| distance(c.location.map(f64::from)))
        .collect();
    d.sort_by(f64::total_cmp);
    let n = d.len();
    let percentile = |p: usize| {
        let x = p as f64 / 100.0 * (n - 1) as f64;
        let (k, f) = (x.floor() as usize, x.fract());
        d[k] + f * (d[(k + 1).min(n - 1)] - d[k])
    };
    let computed: Vec<f64> = (0..=100).map(percentile).collect();
    eprintln!("distance percentiles 0..=100 (m): {computed:.3?}");
    for (p, (&got, &want)) in computed.iter().zip(&CAR_DISTANCE_PERCENTILES).enumerate() {
        assert!((got - want).abs() <= 5e-4 + 1e-9, "p{p}: {got} vs {want}");
    }

    let dims: Vec<[f64; 3]> = cars
        .iter()
        .map(|c| {
            let d = c.dimensions;
            [d.height, d.width, d.length].map(f64::from)
        })
        .collect();
    let mean: [f64; 3] = std::array::from_fn(|i| dims.iter().map(|d| d[i]).sum::<f64>() / n as f64);
    let cov: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            dims.iter()
                .map(|d| (d[i] - mean[i]) * (d[j] - mean[j]))
                .sum::<f64>()
                / n as f64
        })
    });
    let min: [f64; 3] = std::array::from_fn(|i| dims.iter().map(|d| d[i]).fold(f64::MAX, f64::min));
    let max: [f64; 3] = std::array::from_fn(|i| dims.iter().map(|d| d[i]).fold(f64::MIN, f64::max));
    eprintln!("dimensions (h, w, l): mean {mean:.6?}, min {min:.2?}, max {max:.2?}");
    eprintln!("covariance {cov:.6?}");
    for i in 0..3 {
        assert!(
            (mean[i] - CAR_DIMENSION_MEAN[i]).abs() <= 5e-7 + 1e-9,
            "mean {i}"
        );
        assert!((min[i] - CAR_DIMENSION_MIN[i]).abs() < 1e-6, "min {i}");
        assert!((max[i] - CAR_DIMENSION_MAX[i]).abs() < 1e-6, "max {i}");
        for j in 0..3 {
            let want = CAR_DIMENSION_COVARIANCE[i][j];
            assert!((cov[i][j] - want).abs() <= 5e-7 + 1e-9, "cov {i}{j}");
        }
    }

    let bins = CAR_YAW_HISTOGRAM.len();
    let mut yaw = vec![0u32; bins];
    for c in &cars {
        let t = (c.rotation_y as f64 + std::f64::consts::PI) / std::f64::consts::TAU;
        yaw[((t * bins as f64) as usize).min(bins - 1)] += 1;
    }
    eprintln!("rotation_y histogram (10° bins from -180°): {yaw:?}");
    eprintln!("cars per frame: {per_frame:?}");
    assert_eq!(yaw, CAR_YAW_HISTOGRAM);
}

#[test]
fn embedded_camera_is_kitti_frame_000000s() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/kitti/training/calib/000000.txt"
    ));
    if !path.is_file() {
        let _ = writeln!(
            std::io::stderr(),
            "skipping: KITTI calib {} not found",
            path.display()
        );
        return;
    }
    let real = anchordist::data::kitti::read_calib(path).unwrap();
    assert_eq!(anchordist::data::synth::camera::calib(1242, 375), real);
}
