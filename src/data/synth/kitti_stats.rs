//! Statistics of KITTI's `Car` labels that the generator reproduces, embedded so that it works
//! without the dataset.
//!
//! Computed from all 7481 files of KITTI's `training/label_2` (28742 `Car` objects) by
//! `cargo test --release --test synth_kitti_stats -- --nocapture`, which prints these tables
//! again from the label files and fails if they differ from the ones below.

use crate::rng::Rng;

/// Number of `Car` labels the tables were computed from.
pub const CAR_COUNT: usize = 28742;

/// Percentiles 0, 1, ..., 100 of the `Car` distance (Euclidean norm of `location`, the bottom
/// centre), in metres; linear interpolation between order statistics
/// (`sorted[p / 100 * (n - 1)]`).
pub const CAR_DISTANCE_PERCENTILES: [f64; 101] = [
    2.882, 4.448, 5.096, 5.902, 6.568, 7.187, 7.834, 8.453, 8.954, 9.395, 9.930, 10.381, 10.867,
    11.339, 11.805, 12.228, 12.658, 13.095, 13.524, 13.890, 14.357, 14.789, 15.186, 15.614, 16.059,
    16.473, 16.888, 17.374, 17.754, 18.193, 18.636, 19.052, 19.414, 19.834, 20.263, 20.629, 21.028,
    21.444, 21.847, 22.251, 22.662, 23.036, 23.467, 23.822, 24.196, 24.599, 24.989, 25.409, 25.872,
    26.314, 26.783, 27.276, 27.754, 28.179, 28.669, 29.145, 29.628, 30.086, 30.586, 31.111, 31.582,
    32.051, 32.575, 33.033, 33.566, 34.026, 34.535, 35.098, 35.645, 36.220, 36.809, 37.357, 37.923,
    38.534, 39.207, 39.882, 40.487, 41.200, 41.829, 42.610, 43.366, 44.162, 44.982, 45.821, 46.606,
    47.411, 48.256, 49.232, 50.346, 51.498, 52.679, 54.152, 55.273, 56.445, 58.345, 60.250, 62.507,
    65.435, 68.743, 72.881, 86.435,
];

/// Mean `Car` dimensions (height, width, length), metres.
pub const CAR_DIMENSION_MEAN: [f64; 3] = [1.526083, 1.628590, 3.883954];

/// Covariance of `Car` dimensions (height, width, length), m², population normalisation.
pub const CAR_DIMENSION_COVARIANCE: [[f64; 3]; 3] = [
    [0.018686, 0.004260, 0.010077],
    [0.004260, 0.010437, 0.015206],
    [0.010077, 0.015206, 0.181405],
];

/// Smallest `Car` dimensions (height, width, length) in the labels, metres.
pub const CAR_DIMENSION_MIN: [f64; 3] = [1.14, 1.14, 2.19];

/// Largest `Car` dimensions (height, width, length) in the labels, metres.
pub const CAR_DIMENSION_MAX: [f64; 3] = [2.48, 2.04, 6.67];

/// Histogram of `Car` `rotation_y` in 36 bins of 10°, bin `k` covering
/// `[-pi + k * pi / 18, -pi + (k + 1) * pi / 18)` (the last bin includes pi).
pub const CAR_YAW_HISTOGRAM: [u32; 36] = [
    865, 170, 55, 261, 326, 156, 143, 337, 5141, 5250, 477, 290, 137, 739, 150, 89, 141, 686, 1088,
    65, 25, 81, 124, 60, 94, 159, 4547, 4409, 649, 213, 88, 107, 197, 174, 133, 1116,
];

/// Number of frames with `k` `Car` labels, for `k = 0, 1, ...`.
pub const CARS_PER_FRAME_HISTOGRAM: [u32; 20] = [
    797, 1418, 1097, 823, 752, 610, 512, 423, 293, 225, 170, 122, 95, 60, 47, 25, 4, 3, 4, 1,
];

/// A distance drawn from KITTI's `Car` distance distribution: uniform between neighbouring
/// percentiles, i.e. the inverse of the piecewise-linear CDF through the table.
pub fn sample_distance(rng: &mut Rng) -> f64 {
    let t = rng.uniform() * 100.0;
    let k = (t as usize).min(99);
    let f = t - k as f64;
    let p = &CAR_DISTANCE_PERCENTILES;
    p[k] + f * (p[k + 1] - p[k])
}

/// Dimensions (height, width, length) drawn from a normal distribution with KITTI's mean and
/// covariance, clamped to the range KITTI's labels span.
pub fn sample_dimensions(rng: &mut Rng) -> [f64; 3] {
    let l = cholesky(&CAR_DIMENSION_COVARIANCE);
    let g = [rng.normal(), rng.normal(), rng.normal()];
    std::array::from_fn(|i| {
        let x = CAR_DIMENSION_MEAN[i] + (0..=i).map(|j| l[i][j] * g[j]).sum::<f64>();
        x.clamp(CAR_DIMENSION_MIN[i], CAR_DIMENSION_MAX[i])
    })
}

/// A `rotation_y` drawn from KITTI's histogram: a bin by its count, uniform inside the bin.
pub fn sample_yaw(rng: &mut Rng) -> f64 {
    let k = pick_bin(rng, &CAR_YAW_HISTOGRAM);
    let width = std::f64::consts::TAU / CAR_YAW_HISTOGRAM.len() as f64;
    -std::f64::consts::PI + (k as f64 + rng.uniform()) * width
}

/// A number of cars for one frame, drawn from KITTI's cars-per-frame histogram.
pub fn sample_car_count(rng: &mut Rng) -> usize {
    pick_bin(rng, &CARS_PER_FRAME_HISTOGRAM)
}

/// A bin index drawn with probability proportional to its count.
fn pick_bin(rng: &mut Rng, counts: &[u32]) -> usize {
    let total: u32 = counts.iter().sum();
    let mut r = rng.below(total as usize) as u32;
    for (k, &c) in counts.iter().enumerate() {
        if r < c {
            return k;
        }
        r -= c;
    }
    unreachable!("r < total = sum of counts")
}

/// Lower-triangular `L` with `L L^T = a`, for a symmetric positive definite 3x3 `a`.
fn cholesky(a: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut l = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            l[i][j] = if i == j {
                (a[i][i] - s).sqrt()
            } else {
                (a[i][j] - s) / l[j][j]
            };
        }
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampled_distances_reproduce_the_percentiles() {
        let mut rng = Rng::new(5);
        let mut d: Vec<f64> = (0..100_000).map(|_| sample_distance(&mut rng)).collect();
        d.sort_by(f64::total_cmp);
        for k in [10, 50, 90] {
            let got = d[k * d.len() / 100];
            let want = CAR_DISTANCE_PERCENTILES[k];
            assert!((got / want - 1.0).abs() < 0.01, "p{k}: {got} vs {want}");
        }
    }

    #[test]
    fn sampled_dimensions_have_kittis_moments() {
        let mut rng = Rng::new(6);
        let n = 50_000;
        let s: Vec<[f64; 3]> = (0..n).map(|_| sample_dimensions(&mut rng)).collect();
        for i in 0..3 {
            let mean = s.iter().map(|d| d[i]).sum::<f64>() / n as f64;
            let var = s.iter().map(|d| (d[i] - mean).powi(2)).sum::<f64>() / n as f64;
            let want = CAR_DIMENSION_COVARIANCE[i][i];
            assert!((mean - CAR_DIMENSION_MEAN[i]).abs() < 0.01, "{i}: {mean}");
            assert!((var / want - 1.0).abs() < 0.05, "{i}: {var} vs {want}");
        }
        // Width and length are strongly correlated in KITTI (long cars are wide).
        let cov = s
            .iter()
            .map(|d| (d[1] - CAR_DIMENSION_MEAN[1]) * (d[2] - CAR_DIMENSION_MEAN[2]))
            .sum::<f64>()
            / n as f64;
        assert!(
            (cov / CAR_DIMENSION_COVARIANCE[1][2] - 1.0).abs() < 0.1,
            "{cov}"
        );
    }

    #[test]
    fn yaw_and_count_follow_their_histograms() {
        let mut rng = Rng::new(7);
        let n = 100_000;
        let mut yaw = [0u32; 36];
        let mut count = [0u32; 20];
        for _ in 0..n {
            let y = sample_yaw(&mut rng);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&y));
            yaw[((y + std::f64::consts::PI) / std::f64::consts::TAU * 36.0) as usize] += 1;
            count[sample_car_count(&mut rng)] += 1;
        }
        let total: u32 = CAR_YAW_HISTOGRAM.iter().sum();
        for k in [8, 9, 26, 27] {
            let want = CAR_YAW_HISTOGRAM[k] as f64 / total as f64;
            let got = yaw[k] as f64 / n as f64;
            assert!((got - want).abs() < 0.01, "yaw bin {k}: {got} vs {want}");
        }
        let frames: u32 = CARS_PER_FRAME_HISTOGRAM.iter().sum();
        let got = count[1] as f64 / n as f64;
        let want = CARS_PER_FRAME_HISTOGRAM[1] as f64 / frames as f64;
        assert!((got - want).abs() < 0.01, "{got} vs {want}");
    }
}
