//! Where a 3D box of known size and yaw must stand for its projection to fill a 2D box: the
//! geometric step of the "3D projection" baseline (Mousavian et al., 2017), which predicts an
//! object's dimensions and orientation and recovers its distance from the camera.
//!
//! Each side of a tight 2D box touches the projection of one of the 3D box's eight corners.
//! For a corner with offset `a` from the box's bottom centre `T`, touching the left side `u`
//! means `fx (a_x + T_x) = (u - cx) (a_z + T_z)`: linear in `T`. The four sides give four such
//! equations in three unknowns; for every assignment of corners to sides (8^4) the least-squares
//! `T` is solved in closed form, and the one whose projected box is closest to the 2D box wins.

use crate::boxes::Dimensions;
use crate::camera::{box_corners, Intrinsics};

/// The bottom centre (KITTI's `location`, camera coordinates) of a box of `dimensions` and yaw
/// `rotation_y` whose projection with `camera` is the 2D box `[left, top, right, bottom]`
/// (pixels), and the largest distance in pixels between that projection's sides and the 2D
/// box's; `None` when no placement has the box in front of the camera.
pub fn fit_location(
    bbox: [f64; 4],
    dimensions: &Dimensions,
    rotation_y: f64,
    camera: &Intrinsics,
) -> Option<([f64; 3], f64)> {
    let offsets = box_corners(dimensions, [0.0; 3], rotation_y);
    let mut best: Option<([f64; 3], f64)> = None;
    for assignment in 0..8usize.pow(4) {
        let corner = |side: usize| offsets[(assignment >> (3 * side)) & 7];
        // Rows of A T = b: left and right constrain x and z, top and bottom y and z.
        let mut rows = [[0.0f64; 4]; 4];
        for (side, (&edge, horizontal)) in bbox.iter().zip([true, false, true, false]).enumerate() {
            let a = corner(side);
            rows[side] = if horizontal {
                let d = edge - camera.cx;
                [camera.fx, 0.0, -d, d * a[2] - camera.fx * a[0]]
            } else {
                let d = edge - camera.cy;
                [0.0, camera.fy, -d, d * a[2] - camera.fy * a[1]]
            };
        }
        let Some(location) = least_squares(&rows) else {
            continue;
        };
        let Some(error) = reprojection_error(bbox, &offsets, location, camera) else {
            continue;
        };
        if best.is_none_or(|(_, e)| error < e) {
            best = Some((location, error));
        }
    }
    best
}

/// The largest distance in pixels between the sides of the box's projection and `bbox`'s;
/// `None` when a corner is not in front of the camera.
fn reprojection_error(
    bbox: [f64; 4],
    offsets: &[[f64; 3]; 8],
    location: [f64; 3],
    camera: &Intrinsics,
) -> Option<f64> {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for a in offsets {
        let p = [a[0] + location[0], a[1] + location[1], a[2] + location[2]];
        if p[2] < 0.1 {
            return None;
        }
        let [u, v] = camera.project(p)?;
        lo = [lo[0].min(u), lo[1].min(v)];
        hi = [hi[0].max(u), hi[1].max(v)];
    }
    let sides = [lo[0], lo[1], hi[0], hi[1]];
    Some(
        sides
            .iter()
            .zip(bbox)
            .map(|(s, b)| (s - b).abs())
            .fold(0.0, f64::max),
    )
}

/// The least-squares solution of four equations `r[0..3] . T = r[3]` in three unknowns, by
/// the normal equations (3x3, Cramer's rule); `None` when they are singular.
fn least_squares(rows: &[[f64; 4]; 4]) -> Option<[f64; 3]> {
    let mut m = [[0.0f64; 3]; 3];
    let mut v = [0.0f64; 3];
    for r in rows {
        for i in 0..3 {
            v[i] += r[i] * r[3];
            for j in 0..3 {
                m[i][j] += r[i] * r[j];
            }
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let scale: f64 = m.iter().flatten().map(|x| x.abs()).fold(0.0, f64::max);
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) {
        return None;
    }
    Some(std::array::from_fn(|k| {
        let mut mk = m;
        for (row, &vi) in mk.iter_mut().zip(&v) {
            row[k] = vi;
        }
        det(&mk) / d
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::KITTI_INTRINSICS;
    use crate::rng::Rng;

    /// A car of KITTI-like size and yaw, at a random place in view, and its tight 2D box.
    fn random_car(rng: &mut Rng) -> (Dimensions, f64, [f64; 3], [f64; 4]) {
        let camera = KITTI_INTRINSICS;
        loop {
            let dims = Dimensions {
                height: rng.range(1.3, 1.8) as f32,
                width: rng.range(1.5, 1.9) as f32,
                length: rng.range(3.5, 4.8) as f32,
            };
            let z = rng.range(5.0, 60.0);
            let location = [rng.range(-0.3, 0.3) * z, rng.range(1.4, 1.9), z];
            let yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let corners = box_corners(&dims, location, yaw);
            let projected: Vec<[f64; 2]> =
                corners.iter().filter_map(|&p| camera.project(p)).collect();
            if projected.len() < 8 {
                continue;
            }
            let lo = projected
                .iter()
                .fold([f64::INFINITY; 2], |m, p| [m[0].min(p[0]), m[1].min(p[1])]);
            let hi = projected.iter().fold([f64::NEG_INFINITY; 2], |m, p| {
                [m[0].max(p[0]), m[1].max(p[1])]
            });
            if lo[0] < 0.0 || hi[0] > 1241.0 || lo[1] < 0.0 || hi[1] > 374.0 {
                continue;
            }
            return (dims, yaw, location, [lo[0], lo[1], hi[0], hi[1]]);
        }
    }

    #[test]
    fn exact_boxes_give_the_location_within_a_centimetre() {
        let mut rng = Rng::new(1);
        for _ in 0..200 {
            let (dims, yaw, truth, bbox) = random_car(&mut rng);
            let (found, error) = fit_location(bbox, &dims, yaw, &KITTI_INTRINSICS).unwrap();
            let miss = (0..3)
                .map(|k| (found[k] - truth[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(miss < 0.01, "{truth:?} -> {found:?} ({miss} m, {error} px)");
        }
    }

    /// Up to a pixel of noise on each side of the 2D box moves the distance by about a pixel's
    /// share of the box's size: the relative error stays under 6% for every car up to 60 m
    /// here, and its median under 1%.
    #[test]
    fn a_pixel_of_noise_degrades_the_distance_smoothly() {
        let mut rng = Rng::new(2);
        let mut relative = Vec::new();
        for _ in 0..200 {
            let (dims, yaw, truth, bbox) = random_car(&mut rng);
            let noisy: [f64; 4] = bbox.map(|b| b + rng.range(-1.0, 1.0));
            let (found, _) = fit_location(noisy, &dims, yaw, &KITTI_INTRINSICS).unwrap();
            let norm = |p: [f64; 3]| p.iter().map(|x| x * x).sum::<f64>().sqrt();
            let r = (norm(found) - norm(truth)).abs() / norm(truth);
            assert!(r < 0.06, "{truth:?} -> {found:?}: {r}");
            relative.push(r);
        }
        relative.sort_by(f64::total_cmp);
        let median = relative[relative.len() / 2];
        assert!(median < 0.01, "median relative error {median}");
    }
}
