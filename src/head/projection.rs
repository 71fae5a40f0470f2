//! The head of the "3D projection" baseline (Mousavian et al., 2017): each predictor also
//! predicts its object's 3D dimensions and orientation, and the distance follows from the
//! camera by fitting the projected 3D box to the 2D box ([`crate::eval::box_fit`]) instead of
//! being read from `td`.
//!
//! Predictor p's [`BOX_3D_CHANNELS`] channels, from [`HeadConfig::box_3d_channel`], hold
//! `ln(h / h̄), ln(w / w̄), ln(l / l̄), sin(alpha), cos(alpha)`: the dimensions (height, width,
//! length, KITTI's order) as log offsets from the class's mean ([`Box3d::mean_dimensions`]),
//! so that decoded dimensions are always positive and their errors relative, as the distance
//! loss's are; and the observation angle as a sine and a cosine, continuous and
//! differentiable where an angle wraps.
//!
//! The observation angle is the yaw seen along the ray through the 2D box's centre:
//! `rotation_y = alpha + atan2(u - cx, fx)`, `u` the box centre's column. KITTI's `alpha`
//! takes the ray through the 3D location instead, which decoding does not know; training
//! targets take the box centre's ray too ([`observation_angle`]), so that decoding inverts
//! them exactly.

use super::decode::Prediction;
use super::position::centre_from_ray;
use super::{Box3d, HeadConfig};
use crate::boxes::{Dimensions, ObjectClass};
use crate::camera::{centre, object_distance, Intrinsics};
use crate::eval::box_fit::fit_location;
pub use crate::network::spec::BOX_3D_CHANNELS;

/// Decoded log offsets are clamped to +-this: dimensions from e^-5 to e^5 times the mean.
pub const LOG_OFFSET_LIMIT: f64 = 5.0;

/// An object's 3D dimensions and observation angle: a training target or a decoded
/// prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Box3dValues {
    /// Height, width, length in metres (KITTI's order).
    pub dimensions: [f64; 3],
    /// The observation angle, radians ([`observation_angle`]).
    pub alpha: f64,
}

impl Box3dValues {
    /// The raw outputs that decode to these values for a class of `mean` dimensions.
    pub fn encode(&self, mean: &[f64; 3]) -> [f64; BOX_3D_CHANNELS] {
        let [h, w, l] = std::array::from_fn(|m| (self.dimensions[m] / mean[m]).ln());
        [h, w, l, self.alpha.sin(), self.alpha.cos()]
    }

    /// The values raw outputs `t` stand for, for a class of `mean` dimensions.
    pub fn decode(t: &[f64; BOX_3D_CHANNELS], mean: &[f64; 3]) -> Self {
        Self {
            dimensions: std::array::from_fn(|m| {
                mean[m] * t[m].clamp(-LOG_OFFSET_LIMIT, LOG_OFFSET_LIMIT).exp()
            }),
            alpha: t[3].atan2(t[4]),
        }
    }

    /// The dimensions as KITTI's.
    pub fn kitti_dimensions(&self) -> Dimensions {
        let [height, width, length] = self.dimensions.map(|d| d as f32);
        Dimensions {
            height,
            width,
            length,
        }
    }
}

/// The angle in (-pi, pi] equal to `a` modulo 2 pi.
fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w - 2.0 * PI
    } else {
        w
    }
}

/// The angle of the ray through column `u` from the optical axis, about the camera's y axis.
fn ray_angle(u: f64, camera: &Intrinsics) -> f64 {
    (u - camera.cx).atan2(camera.fx)
}

/// The observation angle of an object of yaw `rotation_y` whose 2D box is centred on column
/// `u` (pixels of `camera`).
pub fn observation_angle(rotation_y: f64, u: f64, camera: &Intrinsics) -> f64 {
    wrap(rotation_y - ray_angle(u, camera))
}

/// The yaw of an object of observation angle `alpha` whose 2D box is centred on column `u`.
pub fn rotation_y(alpha: f64, u: f64, camera: &Intrinsics) -> f64 {
    wrap(alpha + ray_angle(u, camera))
}

/// A class of [`HeadConfig::classes`] that no training object belongs to: it has no mean
/// dimensions.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no object of class {0:?} to take its mean dimensions from")]
pub struct NoObjectsOf(pub String);

/// The mean dimensions of each of `classes` over `objects` (`(class name, dimensions)`), for
/// [`Box3d::mean_dimensions`]; objects of other classes are left out.
pub fn mean_dimensions<'a>(
    objects: impl IntoIterator<Item = (&'a str, Dimensions)>,
    classes: &[String],
) -> Result<Box3d, NoObjectsOf> {
    let mut sums = vec![([0.0f64; 3], 0usize); classes.len()];
    for (name, d) in objects {
        if let Some(c) = classes.iter().position(|c| c == name) {
            let (sum, n) = &mut sums[c];
            for (s, v) in sum.iter_mut().zip([d.height, d.width, d.length]) {
                *s += f64::from(v);
            }
            *n += 1;
        }
    }
    let mean_dimensions = sums
        .iter()
        .zip(classes)
        .map(|((sum, n), name)| match n {
            0 => Err(NoObjectsOf(name.clone())),
            &n => Ok(sum.map(|s| s / n as f64)),
        })
        .collect::<Result<_, _>>()?;
    Ok(Box3d { mean_dimensions })
}

/// Where a detection is: its 3D centre (camera coordinates, metres), its distance (measured
/// as the head's `distance_to` says) and that distance's standard deviation if the head
/// predicts one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The 3D box centre.
    pub centre: [f64; 3],
    /// Metres.
    pub distance: f64,
    /// Metres.
    pub distance_sigma: Option<f64>,
}

/// The 2D box `[left, top, right, bottom]` in pixels of an image `size = (width, height)` of
/// a box relative to the image (0 and 1 at the outer edges, pixel centres at
/// `(u + 0.5) / width`).
pub fn box_in_pixels(pred: &Prediction, (w, h): (f64, f64)) -> [f64; 4] {
    let b = &pred.bbox;
    [
        (b.x - b.w / 2.0) * w - 0.5,
        (b.y - b.h / 2.0) * h - 0.5,
        (b.x + b.w / 2.0) * w - 0.5,
        (b.y + b.h / 2.0) * h - 0.5,
    ]
}

/// Where decoded prediction `pred` of `head` is, seen by `camera` in an image of `size =
/// (width, height)` pixels. A distance-predicting head's distance is `td`'s, turned into
/// metres for this camera ([`HeadConfig::distance_scale`]), along the ray through the box
/// centre ([`centre_from_ray`]). A head with 3D boxes fits its dimensions, turned by its
/// observation angle, to its 2D box ([`fit_location`]): `None` when no placement in front of
/// the camera fits. Callers drop such a detection rather than keep it without a distance: a
/// detection's distance is what every consumer reads, and a made-up one would be counted in
/// the depth metrics as if predicted.
pub fn place(
    pred: &Prediction,
    head: &HeadConfig,
    camera: &Intrinsics,
    (w, h): (f64, f64),
) -> Option<Placement> {
    let Some(values) = &pred.box_3d else {
        let class_height = head
            .classes
            .get(pred.class)
            .and_then(|name| ObjectClass::parse(name))
            .unwrap_or(ObjectClass::Car)
            .mean_height();
        let scale = head.distance_scale(camera.fy / h);
        let distance = pred.distance / scale;
        let (u, v) = (pred.bbox.x * w - 0.5, pred.bbox.y * h - 0.5);
        return Some(Placement {
            centre: centre_from_ray(camera, u, v, distance, head.distance_to, class_height),
            distance,
            distance_sigma: pred.distance_sigma.map(|sigma| sigma / scale),
        });
    };
    let bbox = box_in_pixels(pred, (w, h));
    let (location, _) = fit_box(bbox, values, camera)?;
    let height = values.dimensions[0];
    Some(Placement {
        centre: centre(location, height),
        distance: object_distance(location, height, head.distance_to),
        distance_sigma: None,
    })
}

/// The bottom centre of an object of `values` whose 2D box is `bbox` (pixels of `camera`),
/// and the fit's largest side error in pixels ([`fit_location`] with the yaw of the
/// observation angle along the ray through the box centre).
pub fn fit_box(
    bbox: [f64; 4],
    values: &Box3dValues,
    camera: &Intrinsics,
) -> Option<([f64; 3], f64)> {
    let yaw = rotation_y(values.alpha, (bbox[0] + bbox[2]) / 2.0, camera);
    fit_location(bbox, &values.kitti_dimensions(), yaw, camera)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::DistanceFormat;
    use crate::camera::{box_corners, DistanceTo, KITTI_INTRINSICS};
    use crate::head::decode::{decode_one, predictor_base};
    use crate::head::{Assignment, DistancePrior};
    use crate::tensor::Tensor;

    const MEAN: [f64; 3] = [1.5, 1.6, 3.9];

    fn head(classes: usize) -> HeadConfig {
        HeadConfig {
            format: DistanceFormat::Normal,
            anchor_distances: vec![10.0, 40.0],
            prior_boxes: vec![[0.2, 0.3], [0.05, 0.1]],
            classes: (0..classes).map(|c| format!("class{c}")).collect(),
            assignment: Assignment::BoxIou,
            distance_prior: DistancePrior::NoPrior,
            distance_to: DistanceTo::BottomCentre,
            reference_focal: None,
            distance_uncertainty: false,
            box_3d: Some(Box3d {
                mean_dimensions: (0..classes)
                    .map(|c| [MEAN[0] + c as f64, MEAN[1], MEAN[2]])
                    .collect(),
            }),
        }
    }

    #[test]
    fn values_and_angles_round_trip() {
        let values = Box3dValues {
            dimensions: [1.4, 1.7, 4.2],
            alpha: -2.5,
        };
        let back = Box3dValues::decode(&values.encode(&MEAN), &MEAN);
        for m in 0..3 {
            assert!((back.dimensions[m] - values.dimensions[m]).abs() < 1e-12);
        }
        assert!((back.alpha - values.alpha).abs() < 1e-12);
        // Sine and cosine need not be normalised; huge offsets are clamped.
        let odd = Box3dValues::decode(&[100.0, -100.0, 0.0, 2.0, 2.0], &MEAN);
        assert!((odd.alpha - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((odd.dimensions[0] / MEAN[0] - LOG_OFFSET_LIMIT.exp()).abs() < 1e-9);
        let camera = KITTI_INTRINSICS;
        for (yaw, u) in [(3.1, 1200.0), (-3.1, 10.0), (0.3, 609.5593)] {
            let alpha = observation_angle(yaw, u, &camera);
            assert!(alpha.abs() <= std::f64::consts::PI);
            assert!(
                (rotation_y(alpha, u, &camera) - yaw).abs() < 1e-12,
                "{yaw} at {u}"
            );
        }
        // On the optical axis alpha is the yaw; to the right it is less by the ray's angle.
        assert!((observation_angle(0.5, 609.5593, &camera) - 0.5).abs() < 1e-12);
        assert!(observation_angle(0.5, 1000.0, &camera) < 0.5);
    }

    #[test]
    fn mean_dimensions_are_per_class_and_a_class_without_objects_is_an_error() {
        let d = |h: f32| Dimensions {
            height: h,
            width: 1.0,
            length: 4.0,
        };
        let classes = vec!["Car".to_string(), "Van".to_string()];
        let objects = [
            ("Car", d(1.0)),
            ("Van", d(2.0)),
            ("Car", d(2.0)),
            ("Tram", d(9.0)),
        ];
        let means = mean_dimensions(objects, &classes).unwrap();
        assert_eq!(
            means.mean_dimensions,
            vec![[1.5, 1.0, 4.0], [2.0, 1.0, 4.0]]
        );
        let err = mean_dimensions([("Car", d(1.0))], &classes).unwrap_err();
        assert_eq!(err, NoObjectsOf("Van".into()));
        assert_eq!(
            err.to_string(),
            "no object of class \"Van\" to take its mean dimensions from"
        );
    }

    fn logit(p: f64) -> f32 {
        (p / (1.0 - p)).ln() as f32
    }

    /// A car of known size, yaw and place is encoded into a head's raw outputs as training
    /// would encode it; decoding and fitting give back its distance and centre.
    #[test]
    fn an_encoded_object_decodes_and_fits_to_its_distance() {
        let camera = KITTI_INTRINSICS;
        let (width, height) = (1242.0, 375.0);
        let head = head(2);
        let grid = (3usize, 8usize);
        for (location, yaw, class) in [
            ([-4.0, 1.7, 12.0], 0.4, 0),
            ([3.0, 1.6, 35.0], -2.0, 1),
            ([0.5, 1.65, 58.0], 1.5, 1),
        ] {
            let dims = [1.45, 1.7, 4.1];
            let values = Box3dValues {
                dimensions: dims,
                alpha: 0.0,
            };
            let corners = box_corners(&values.kitti_dimensions(), location, yaw);
            let px: Vec<[f64; 2]> = corners
                .iter()
                .map(|&c| camera.project(c).unwrap())
                .collect();
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &px {
                lo = [lo[0].min(p[0]), lo[1].min(p[1])];
                hi = [hi[0].max(p[0]), hi[1].max(p[1])];
            }
            let bbox = [lo[0], lo[1], hi[0], hi[1]];
            let alpha = observation_angle(yaw, (bbox[0] + bbox[2]) / 2.0, &camera);
            let values = Box3dValues { alpha, ..values };
            // The raw outputs of predictor 1 of the cell holding the box centre.
            let rel = [
                ((bbox[0] + bbox[2]) / 2.0 + 0.5) / width,
                ((bbox[1] + bbox[3]) / 2.0 + 0.5) / height,
                (bbox[2] - bbox[0]) / width,
                (bbox[3] - bbox[1]) / height,
            ];
            let (i, j) = (
                (rel[1] * grid.0 as f64) as usize,
                (rel[0] * grid.1 as f64) as usize,
            );
            let mut y = Tensor::zeros([1, head.output_channels(), grid.0, grid.1]);
            let plane = grid.0 * grid.1;
            let base = predictor_base(&y, 0, 1, i, j, head.values_per_predictor());
            let mut raw = vec![
                logit(rel[0] * grid.1 as f64 - j as f64),
                logit(rel[1] * grid.0 as f64 - i as f64),
                (rel[2] / head.prior_boxes[1][0]).ln() as f32,
                (rel[3] / head.prior_boxes[1][1]).ln() as f32,
                0.0,
                5.0,
            ];
            raw.extend([0.0f32; 2]);
            raw[6 + class] = 5.0;
            for (t, v) in raw.into_iter().enumerate() {
                y.data_mut()[base + t * plane] = v;
            }
            let first = head.box_3d_channel(1).unwrap();
            for (m, v) in values
                .encode(&head.box_3d.as_ref().unwrap().mean_dimensions[class])
                .into_iter()
                .enumerate()
            {
                y.data_mut()[(first + m) * plane + i * grid.1 + j] = v as f32;
            }
            let pred = decode_one(&y, &head, 0, i, j, 1);
            assert_eq!(pred.class, class);
            let decoded = pred.box_3d.unwrap();
            for (got, want) in decoded.dimensions.iter().zip(dims) {
                assert!((got - want).abs() < 1e-5);
            }
            let placed = place(&pred, &head, &camera, (width, height)).unwrap();
            let truth = object_distance(location, dims[0], DistanceTo::BottomCentre);
            assert!(
                (placed.distance - truth).abs() < 0.01,
                "{location:?}: {} vs {truth}",
                placed.distance
            );
            let want = centre(location, dims[0]);
            for k in 0..3 {
                assert!(
                    (placed.centre[k] - want[k]).abs() < 0.01,
                    "{:?} vs {want:?}",
                    placed.centre
                );
            }
            assert_eq!(placed.distance_sigma, None);
            // Measured to the 3D centre, the same fit gives the centre's distance.
            let to_centre = HeadConfig {
                distance_to: DistanceTo::Centre,
                ..head.clone()
            };
            let placed = place(&pred, &to_centre, &camera, (width, height)).unwrap();
            let norm = want.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!((placed.distance - norm).abs() < 0.01);
        }
    }
}
