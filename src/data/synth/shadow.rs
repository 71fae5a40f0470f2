//! Shadows on the ground: the sun's shadow that every object casts (its vertices projected
//! along the sun onto the road plane, as a convex hull, so exact for convex solids and a
//! slight overestimate for a tree's trunk and crown together), and the contact shadow under each
//! car, where the body hides most of the sky. Shadows fall on the ground only.

use super::car::Car;
use super::mesh::Mesh;
use super::scene::Pose;
use super::shading::Lighting;

/// Width of a cast shadow's soft edge (penumbra), metres.
const PENUMBRA: f64 = 0.15;

/// Share of the sky's light that reaches the ground under a car's body.
const UNDER_CAR_SKY: f32 = 0.3;

/// How far beyond a car's footprint its contact shadow fades out, metres.
const CONTACT_FADE: f64 = 0.5;

/// A convex polygon on the road plane (road-frame x and z), counter-clockwise seen from above,
/// with its bounding rectangle.
#[derive(Debug, Clone, PartialEq)]
struct Polygon {
    /// Vertices.
    points: Vec<[f64; 2]>,
    /// Bounding rectangle, `[x_min, z_min]` and `[x_max, z_max]`.
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Polygon {
    /// The convex hull of `points` (Andrew's monotone chain); `None` when they span no area.
    fn hull(mut points: Vec<[f64; 2]>) -> Option<Polygon> {
        points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        points.dedup();
        if points.len() < 3 {
            return None;
        }
        let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        // The lower chain left to right, then the upper chain right to left.
        let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
        let reversed: Vec<[f64; 2]> = points.iter().rev().copied().collect();
        for ordered in [&points, &reversed] {
            let start = hull.len();
            for &p in ordered {
                while hull.len() >= start + 2
                    && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
                {
                    hull.pop();
                }
                hull.push(p);
            }
            hull.pop();
        }
        if hull.len() < 3 {
            return None;
        }
        let lo = hull
            .iter()
            .fold([f64::INFINITY; 2], |m, p| [m[0].min(p[0]), m[1].min(p[1])]);
        let hi = hull.iter().fold([f64::NEG_INFINITY; 2], |m, p| {
            [m[0].max(p[0]), m[1].max(p[1])]
        });
        Some(Polygon {
            points: hull,
            lo,
            hi,
        })
    }

    /// Signed distance of `(x, z)` from the polygon, metres: negative inside. Beyond a corner it
    /// underestimates (the largest distance from an edge's line), which only rounds the
    /// shadows' outer corners.
    fn signed_distance(&self, x: f64, z: f64) -> f64 {
        let n = self.points.len();
        (0..n)
            .map(|i| {
                let (a, b) = (self.points[i], self.points[(i + 1) % n]);
                let (ex, ez) = (b[0] - a[0], b[1] - a[1]);
                // Outward normal of a counter-clockwise edge.
                let len = (ex * ex + ez * ez).sqrt().max(1e-12);
                (ez * (x - a[0]) - ex * (z - a[1])) / len
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Whether `(x, z)` is within `margin` of the bounding rectangle.
    fn near(&self, x: f64, z: f64, margin: f64) -> bool {
        x > self.lo[0] - margin
            && x < self.hi[0] + margin
            && z > self.lo[1] - margin
            && z < self.hi[1] + margin
    }
}

/// The shadows of one frame on the road plane.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Shadows {
    /// The sun's shadow of each object.
    cast: Vec<Polygon>,
    /// Each car's footprint, for its contact shadow.
    contact: Vec<Polygon>,
}

impl Shadows {
    /// The shadows of `meshes` (camera coordinates, clutter and cars alike) and the contact
    /// shadows of `cars`, under `lighting`'s sun.
    pub fn new(meshes: &[&Mesh], cars: &[Car], pose: &Pose, lighting: &Lighting) -> Shadows {
        let to_road = |p: [f64; 3]| {
            let q = pose.rotate_back(p);
            [q[0], q[1] - pose.height, q[2]]
        };
        let sun = pose.rotate_back(lighting.sun_direction);
        // The road frame's y points down: a sun above the road has sun[1] < 0.
        let cast = if sun[1] < -1e-3 {
            meshes
                .iter()
                .filter_map(|m| {
                    let points = m
                        .triangles
                        .iter()
                        .flat_map(|t| t.v)
                        .map(|p| {
                            let q = to_road(p);
                            // Along the sunlight to the ground (y = 0); points below it stay.
                            let t = q[1].min(0.0) / sun[1];
                            [q[0] - t * sun[0], q[2] - t * sun[2]]
                        })
                        .collect();
                    Polygon::hull(points)
                })
                .collect()
        } else {
            Vec::new()
        };
        let contact = cars
            .iter()
            .filter_map(|car| {
                let corners = car.corners();
                Polygon::hull(
                    corners[..4]
                        .iter()
                        .map(|&c| {
                            let q = to_road(c);
                            [q[0], q[2]]
                        })
                        .collect(),
                )
            })
            .collect();
        Shadows { cast, contact }
    }

    /// How much of the sky's and of the sun's light reaches the ground at road-frame `(x, z)`:
    /// `[sky, sun]`, each 0..=1.
    pub fn light_at(&self, x: f64, z: f64) -> [f32; 2] {
        let mut sun = 1.0f64;
        for p in self.cast.iter().filter(|p| p.near(x, z, PENUMBRA)) {
            let d = p.signed_distance(x, z);
            sun = sun.min(smoothstep((d + PENUMBRA / 2.0) / PENUMBRA));
        }
        let mut sky = 1.0f32;
        for p in self.contact.iter().filter(|p| p.near(x, z, CONTACT_FADE)) {
            let d = p.signed_distance(x, z).max(0.0);
            let open = smoothstep(d / CONTACT_FADE) as f32;
            sky = sky.min(UNDER_CAR_SKY + (1.0 - UNDER_CAR_SKY) * open);
            // Under the body the sun is hidden as well, whatever its direction.
            sun = sun.min(open as f64);
        }
        [sky, sun as f32]
    }
}

/// `3t^2 - 2t^3` of `t` clamped to 0..=1.
fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::super::mesh::Material;
    use super::*;

    #[test]
    fn hull_of_a_square_and_inner_points_is_the_square() {
        let pts = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.2, 0.7],
        ];
        let p = Polygon::hull(pts).unwrap();
        assert_eq!(p.points.len(), 4);
        assert!((p.signed_distance(0.5, 0.5) + 0.5).abs() < 1e-12);
        assert!((p.signed_distance(1.5, 0.5) - 0.5).abs() < 1e-12);
        assert!((p.signed_distance(0.5, -0.25) - 0.25).abs() < 1e-12);
        assert!(Polygon::hull(vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_none());
    }

    /// A 2 m high block, 1 m square, at road-frame (0, 10) under a sun 45 degrees high in the
    /// +x direction casts a shadow from its far side to 2 m beyond its near side towards -x,
    /// with soft edges, and nothing on the other side.
    #[test]
    fn a_block_casts_its_height_away_from_a_45_degree_sun() {
        let pose = Pose::from_angles(crate::camera::Mount::KITTI.height, 0.0, 0.0, 0.0);
        let up = pose.rotate([0.0, -1.0, 0.0]);
        let mut lighting = Lighting::sample(&mut crate::rng::Rng::new(3), up);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        lighting.sun_direction = pose.rotate([s, -s, 0.0]);
        let corners: [[f64; 3]; 8] = std::array::from_fn(|i| {
            let x = if i % 4 == 1 || i % 4 == 2 { 0.5 } else { -0.5 };
            let z = if i % 4 >= 2 { 10.5 } else { 9.5 };
            pose.to_camera([x, if i < 4 { 0.0 } else { -2.0 }, z])
        });
        let mut m = Mesh::default();
        m.hexahedron(&corners, [Material::matte([0.5; 3]); 6]);
        let shadows = Shadows::new(&[&m], &[], &pose, &lighting);
        let sun = |x: f64, z: f64| shadows.light_at(x, z)[1];
        for (x, z) in [(0.0, 10.0), (-1.5, 10.0), (-2.3, 10.2), (-1.0, 9.6)] {
            assert_eq!(sun(x, z), 0.0, "({x}, {z})");
        }
        for (x, z) in [(-2.7, 10.0), (1.0, 10.0), (-1.5, 10.8), (-1.0, 9.1)] {
            assert_eq!(sun(x, z), 1.0, "({x}, {z})");
        }
        let edge = sun(-2.5, 10.0);
        assert!((edge - 0.5).abs() < 0.05, "half light on the edge: {edge}");
        assert_eq!(
            shadows.light_at(-1.5, 10.0)[0],
            1.0,
            "the sky is not hidden"
        );
    }

    /// Under a car the sky is mostly hidden and the sun wholly, fading out beyond its
    /// footprint.
    #[test]
    fn cars_darken_the_ground_under_them() {
        let pose = Pose::from_angles(crate::camera::Mount::KITTI.height, 0.0, 0.0, 0.0);
        let up = pose.rotate([0.0, -1.0, 0.0]);
        let lighting = Lighting::sample(&mut crate::rng::Rng::new(3), up);
        let mut rng = crate::rng::Rng::new(4);
        let dimensions = [1.5, 1.8, 4.2];
        let car = Car {
            dimensions,
            location: pose.to_camera([0.0, 0.0, 12.0]),
            rotation_y: -std::f64::consts::FRAC_PI_2,
            paint: [0.5; 3],
            shape: super::super::car::Shape::sample(&mut rng, dimensions),
        };
        let shadows = Shadows::new(&[], &[car], &pose, &lighting);
        assert_eq!(shadows.light_at(0.0, 12.0), [UNDER_CAR_SKY, 0.0]);
        let beside = shadows.light_at(1.0, 12.0);
        assert!(beside[0] > UNDER_CAR_SKY && beside[0] < 1.0, "{beside:?}");
        assert_eq!(shadows.light_at(2.0, 12.0), [1.0, 1.0]);
    }
}
