//! The layout of one synthetic frame, sampled without rendering: the camera's pose over a flat
//! road, the road's lanes, and the cars with their KITTI boxes.
//!
//! Two frames are used. The *road frame* has its origin on the road below the reference camera,
//! x to the right across the road, y down along the road's normal, z forward along the road.
//! The *camera frame* is KITTI's rectified reference camera, in which labels are given; it is
//! the road frame lifted by the mount's height (KITTI's: [`Mount::KITTI`]) and turned by a
//! small yaw, pitch and roll.

use super::car::{sample_paint, Car, Shape};
use super::kitti_stats::{sample_car_count, sample_dimensions, sample_distance, sample_yaw};
use crate::boxes::BBox;
use crate::camera::{projected_bbox, Mount};
use crate::rng::Rng;

/// Clearance kept between any two car footprints, metres.
const CAR_GAP: f64 = 0.3;

/// Placements tried per car before it is left out. Each try keeps the car's distance and
/// redraws its yaw and lateral position, so that a crowded road changes where cars stand
/// rather than how far away they are.
const PLACEMENT_TRIES: usize = 40;

/// The rigid motion from the road frame to the camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Rotation, row-major: `camera = rotation * (road + (0, height, 0))`.
    pub rotation: [f64; 9],
    /// The camera's height over the road, metres.
    pub height: f64,
    /// Its pitch about its x axis, radians (positive: looking down).
    pub pitch: f64,
}

impl Pose {
    /// A pose on `mount` with KITTI-like jitter: pitch and roll of a few tenths of a degree
    /// (suspension, road camber) and a heading within a few degrees of the road's.
    pub fn sample(rng: &mut Rng, mount: Mount) -> Pose {
        let deg = std::f64::consts::PI / 180.0;
        let pitch = (0.6 * rng.normal()).clamp(-1.5, 1.5) * deg;
        let roll = (0.4 * rng.normal()).clamp(-1.0, 1.0) * deg;
        let yaw = (2.0 * rng.normal()).clamp(-5.0, 5.0) * deg;
        Pose::from_angles(mount.height, mount.pitch + pitch, roll, yaw)
    }

    /// The pose `height` metres over the road, turned by `yaw` about the road's normal, then
    /// `pitch` about the camera's x axis and `roll` about its z axis, radians.
    pub fn from_angles(height: f64, pitch: f64, roll: f64, yaw: f64) -> Pose {
        let (sp, cp) = pitch.sin_cos();
        let (sr, cr) = roll.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        let rz = [cr, -sr, 0.0, sr, cr, 0.0, 0.0, 0.0, 1.0];
        let rx = [1.0, 0.0, 0.0, 0.0, cp, -sp, 0.0, sp, cp];
        let ry = [cy, 0.0, sy, 0.0, 1.0, 0.0, -sy, 0.0, cy];
        Pose {
            rotation: mul3(&rz, &mul3(&rx, &ry)),
            height,
            pitch,
        }
    }

    /// A road-frame point in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        self.rotate([p[0], p[1] + self.height, p[2]])
    }

    /// A road-frame direction in camera coordinates.
    pub fn rotate(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| r[3 * i] * d[0] + r[3 * i + 1] * d[1] + r[3 * i + 2] * d[2])
    }

    /// A camera-frame direction in road coordinates (the transpose rotation).
    pub fn rotate_back(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| r[i] * d[0] + r[3 + i] * d[1] + r[6 + i] * d[2])
    }

    /// The `rotation_y` of a car heading forward along the road, in camera coordinates: about
    /// -pi/2, KITTI's yaw of the car ahead.
    pub fn road_yaw(&self) -> f64 {
        let f = self.rotate([0.0, 0.0, 1.0]);
        (-f[2]).atan2(f[0])
    }
}

fn mul3(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    std::array::from_fn(|k| {
        let (i, j) = (k / 3, k % 3);
        (0..3).map(|m| a[3 * i + m] * b[3 * m + j]).sum()
    })
}

/// A straight road: oncoming lanes on the left, lanes in the camera's direction on the right
/// (right-hand traffic, as in KITTI's Karlsruhe), a parking strip and a pavement each side.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// Lane width, metres.
    pub lane_width: f64,
    /// Number of oncoming lanes (0 on a one-way street).
    pub oncoming_lanes: usize,
    /// Number of lanes in the camera's direction, the camera's own among them.
    pub same_lanes: usize,
    /// Road-frame x of the carriageway's left edge; the lanes follow it rightwards.
    pub left_edge: f64,
    /// Width of the parking strip beside each edge, metres.
    pub parking: f64,
    /// Width of the pavement beyond each parking strip, metres.
    pub pavement: f64,
    /// Whether buildings line the road (a town) rather than trees and fields.
    pub urban: bool,
    /// Length of the dashes between lanes of one direction, and of a dash plus its gap, metres.
    pub dash: [f64; 2],
}

impl Road {
    /// A town street or a country road with one to five lanes, the camera near the centre of
    /// one of its own direction's lanes.
    pub fn sample(rng: &mut Rng) -> Road {
        let urban = rng.uniform() < 0.7;
        let lane_width = rng.range(3.0, 3.75);
        let oncoming_lanes = [0, 1, 1, 1, 2][rng.below(5)];
        let same_lanes = [1, 1, 1, 2, 2, 3][rng.below(6)];
        let ego = rng.below(same_lanes);
        let offset = rng.range(-0.3, 0.3);
        let ego_index = oncoming_lanes + ego;
        Road {
            lane_width,
            oncoming_lanes,
            same_lanes,
            left_edge: -(ego_index as f64 + 0.5) * lane_width + offset,
            parking: if urban {
                rng.range(2.0, 2.6)
            } else {
                rng.range(0.5, 1.5)
            },
            pavement: if urban {
                rng.range(2.0, 4.5)
            } else {
                rng.range(1.0, 3.0)
            },
            urban,
            dash: if urban { [3.0, 9.0] } else { [6.0, 18.0] },
        }
    }

    /// Road-frame x of the carriageway's right edge.
    pub fn right_edge(&self) -> f64 {
        self.left_edge + (self.oncoming_lanes + self.same_lanes) as f64 * self.lane_width
    }

    /// Centre of lane `i`, counted from the left edge.
    pub fn lane_centre(&self, i: usize) -> f64 {
        self.left_edge + (i as f64 + 0.5) * self.lane_width
    }

    /// Road-frame x of the building or field line on each side `[left, right]`: the far edges
    /// of the pavements, which no car crosses.
    pub fn outer_lines(&self) -> [f64; 2] {
        let margin = self.parking + self.pavement;
        [self.left_edge - margin, self.right_edge() + margin]
    }
}

/// The camera-independent content of a frame that decides its labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Camera pose over the road.
    pub pose: Pose,
    /// The road.
    pub road: Road,
    /// The cars, in no particular order.
    pub cars: Vec<Car>,
}

/// Samples a frame's layout for a camera projecting with `p2` onto `width x height` pixels.
///
/// The number of cars follows KITTI's cars-per-frame histogram; each car's distance (the norm
/// of its bottom centre), yaw and size are drawn from KITTI's `Car` statistics. Cars heading
/// along the road drive in a lane of their direction or are parked beside it; the others are
/// parked at an angle or turning on the carriageway. A car is placed where its footprint keeps
/// clear of the others and of the camera's own car, and where some of its 3D box is in view.
///
/// KITTI's distances are those of cars an annotator could see, so cars are placed nearest
/// first, and a farther car prefers a place where the boxes of nearer ones cover at most
/// [`MAX_COVER`] of its own: otherwise far cars would vanish behind near ones more often than
/// KITTI's, and the labelled distances would come out short.
pub fn sample_layout(
    rng: &mut Rng,
    p2: &[f64; 12],
    width: u32,
    height: u32,
    mount: Mount,
) -> Layout {
    let pose = Pose::sample(rng, mount);
    let road = Road::sample(rng);
    let count = sample_car_count(rng);
    let mut order: Vec<(f64, Rng)> = (0..count)
        .map(|_| {
            let mut car_rng = rng.fork();
            (sample_distance(&mut car_rng), car_rng)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let view = View { p2, width, height };
    // The camera's own car, in the camera's xz plane: the camera sits above its windscreen.
    let ego = [[-1.0, -3.2], [1.0, -3.2], [1.0, 1.9], [-1.0, 1.9]];
    let mut placed = Placed {
        footprints: vec![ego],
        boxes: Vec::with_capacity(count),
    };
    let mut cars = Vec::with_capacity(count);
    for (distance, mut car_rng) in order {
        if let Some((car, bbox)) = place_car(&mut car_rng, distance, &pose, &road, &placed, &view) {
            placed.footprints.push(footprint(&car));
            placed.boxes.push(bbox);
            cars.push(car);
        }
    }
    Layout { pose, road, cars }
}

/// Share of a car's projected 3D box that nearer cars' boxes may cover where a less covered
/// place can be found.
pub const MAX_COVER: f64 = 0.5;

/// The camera a layout is sampled for.
struct View<'a> {
    p2: &'a [f64; 12],
    width: u32,
    height: u32,
}

/// What the cars placed so far occupy.
struct Placed {
    /// Footprints in the camera's xz plane, the camera's own car first.
    footprints: Vec<[[f64; 2]; 4]>,
    /// Projected 3D boxes, clipped to the image.
    boxes: Vec<BBox>,
}

/// The share of `b`'s area that `others` cover, counting overlaps among them twice (an upper
/// bound), at most 1.
fn cover(b: &BBox, others: &[BBox]) -> f64 {
    let area = (b.width() * b.height()).max(1e-6) as f64;
    let overlap: f64 = others
        .iter()
        .map(|o| {
            let w = (b.right.min(o.right) - b.left.max(o.left)).max(0.0);
            let h = (b.bottom.min(o.bottom) - b.top.max(o.top)).max(0.0);
            (w * h) as f64
        })
        .sum();
    (overlap / area).min(1.0)
}

/// Rounds to the nearest f32, so that a car is rendered from exactly the numbers its label
/// holds.
fn f32_exact(x: f64) -> f64 {
    x as f32 as f64
}

/// Places a car at `distance`; `None` when no try finds room. Returns the car and its
/// projected 3D box.
fn place_car(
    rng: &mut Rng,
    distance: f64,
    pose: &Pose,
    road: &Road,
    placed: &Placed,
    view: &View,
) -> Option<(Car, BBox)> {
    let dimensions = sample_dimensions(rng).map(f32_exact);
    let paint = sample_paint(rng);
    let shape = Shape::sample(rng, dimensions);
    let forward = pose.road_yaw();
    let [outer_left, outer_right] = road.outer_lines();
    let mut best = None;
    for _ in 0..PLACEMENT_TRIES {
        let rotation_y = f32_exact(sample_yaw(rng));
        let heading = wrap(rotation_y - forward);
        let along = heading.abs() < 0.2;
        let against = wrap(heading - std::f64::consts::PI).abs() < 0.2;
        let parked_right = road.right_edge() + road.parking / 2.0;
        let parked_left = road.left_edge - road.parking / 2.0;
        let x = if along || against {
            let lanes = if along {
                road.oncoming_lanes..road.oncoming_lanes + road.same_lanes
            } else {
                0..road.oncoming_lanes
            };
            if !lanes.is_empty() && rng.uniform() < 0.7 {
                let lane = lanes.start + rng.below(lanes.len());
                road.lane_centre(lane) + 0.2 * rng.normal()
            } else {
                let right = (rng.uniform() < 0.75) == along;
                let side = if right { parked_right } else { parked_left };
                side + 0.15 * rng.normal()
            }
        } else if rng.uniform() < 0.6 {
            // Angled or perpendicular parking: the car reaches into the pavement.
            let reach = rng.range(0.5, 1.5);
            if rng.uniform() < 0.5 {
                parked_right + reach
            } else {
                parked_left - reach
            }
        } else {
            rng.range(road.left_edge + 1.0, road.right_edge() - 1.0)
        };
        let z2 = distance * distance - x * x - pose.height * pose.height;
        if z2 <= 0.0 {
            continue;
        }
        let location = pose.to_camera([x, 0.0, z2.sqrt()]).map(f32_exact);
        let car = Car {
            dimensions,
            location,
            rotation_y,
            paint,
            shape,
        };
        let fp = footprint(&car);
        let road_x = |p: [f64; 2]| pose.rotate_back([p[0], 0.0, p[1]])[0];
        let inside_lines = fp
            .iter()
            .all(|&p| (outer_left + 0.3..outer_right - 0.3).contains(&road_x(p)));
        if !inside_lines || placed.footprints.iter().any(|o| overlap(o, &fp, CAR_GAP)) {
            continue;
        }
        let size = Some((view.width, view.height));
        let Some(bbox) = projected_bbox(view.p2, &car.corners(), size) else {
            continue;
        };
        let c = cover(&bbox, &placed.boxes);
        if c <= MAX_COVER {
            return Some((car, bbox));
        }
        if best.as_ref().is_none_or(|b: &(f64, Car, BBox)| c < b.0) {
            best = Some((c, car, bbox));
        }
    }
    best.map(|(_, car, bbox)| (car, bbox))
}

/// An angle in `(-pi, pi]`.
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -std::f64::consts::PI {
        w + t
    } else {
        w
    }
}

/// The car's bottom face in the camera's xz plane (the road's, up to the pose's tilt).
pub fn footprint(car: &Car) -> [[f64; 2]; 4] {
    let c = car.corners();
    std::array::from_fn(|i| [c[i][0], c[i][2]])
}

/// Whether two convex quadrilaterals come closer than `gap`, by separating axes.
pub fn overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4], gap: f64) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let (p, q) = (poly[i], poly[(i + 1) % 4]);
            let n = [q[1] - p[1], p[0] - q[0]];
            let len = (n[0] * n[0] + n[1] * n[1]).sqrt();
            if len == 0.0 {
                continue;
            }
            let proj = |s: &[[f64; 2]; 4]| {
                s.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        let d = (v[0] * n[0] + v[1] * n[1]) / len;
                        (lo.min(d), hi.max(d))
                    })
            };
            let ((alo, ahi), (blo, bhi)) = (proj(a), proj(b));
            if alo > bhi + gap || blo > ahi + gap {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::camera::calib;

    #[test]
    fn pose_keeps_the_camera_at_its_height_and_inverts() {
        let pose = Pose::sample(&mut Rng::new(4), Mount::KITTI);
        let below = pose.to_camera([0.0; 3]);
        let norm = below.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - Mount::KITTI.height).abs() < 1e-12);
        let d = [0.3, -0.2, 0.9];
        let back = pose.rotate_back(pose.rotate(d));
        assert!(d.iter().zip(back).all(|(a, b)| (a - b).abs() < 1e-12));
        let straight = Pose::from_angles(Mount::KITTI.height, 0.0, 0.0, 0.0);
        assert!((straight.road_yaw() + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn cars_stand_on_the_road_at_their_distance_without_overlapping() {
        let c = calib(1242, 375);
        let low_and_down = Mount {
            height: 0.8,
            pitch: 6f64.to_radians(),
        };
        for mount in [Mount::KITTI, low_and_down] {
            let mut rng = Rng::new(11);
            for _ in 0..50 {
                let layout = sample_layout(&mut rng, c.p2(), 1242, 375, mount);
                assert_eq!(layout.pose.height, mount.height);
                // The jitter is a few tenths of a degree about the mount's pitch.
                assert!((layout.pose.pitch - mount.pitch).abs() <= 1.5f64.to_radians());
                let down = layout.pose.rotate([0.0, 1.0, 0.0]);
                for (i, car) in layout.cars.iter().enumerate() {
                    // On the road plane: the mount's height below the camera along the
                    // road's normal, at the distance drawn.
                    let h: f64 = (0..3).map(|k| down[k] * car.location[k]).sum();
                    assert!((h - mount.height).abs() < 1e-5, "{h}");
                    for other in &layout.cars[i + 1..] {
                        assert!(!overlap(&footprint(car), &footprint(other), 0.0));
                    }
                }
            }
        }
    }

    #[test]
    fn overlap_respects_the_gap() {
        let a = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let b = a.map(|p| [p[0] + 1.2, p[1]]);
        assert!(!overlap(&a, &b, 0.1));
        assert!(overlap(&a, &b, 0.3));
        assert!((wrap(3.5 * std::f64::consts::PI) - -0.5 * std::f64::consts::PI).abs() < 1e-12);
    }
}
