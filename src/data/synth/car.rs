//! Cars as shaded 3D shapes: a body, a cabin with windows, wheels, lamps, and a dark sill at
//! road level.
//!
//! The mesh lies inside the labelled 3D box and touches it where the box's 2D projection is
//! decided. The box's left, right and bottom image edges are projections of its bottom
//! corners, so a thin sill fills the whole footprint at road level, as the dark shadowed
//! underbody of a real car does. The top edge is a projection of a top corner, which the roof
//! reaches in height but not in length or width; from a camera near roof height that costs a
//! fraction of a pixel beyond 10 m.

use super::mesh::{add, cross, scale, sub, Grain, Material, Mesh, Surface};
use crate::rng::Rng;

/// Height of the sill that fills the footprint, metres.
const SILL: f64 = 0.06;

/// One car: its KITTI box, paint and proportions.
#[derive(Debug, Clone, PartialEq)]
pub struct Car {
    /// Height, width, length (KITTI's order), metres.
    pub dimensions: [f64; 3],
    /// Bottom centre in camera coordinates, metres.
    pub location: [f64; 3],
    /// Yaw about the camera's y axis; the car's front points along `(cos, 0, -sin)`.
    pub rotation_y: f64,
    /// Linear RGB albedo of the paint.
    pub paint: [f32; 3],
    /// Proportions of the cabin and wheels.
    pub shape: Shape,
}

/// Proportions of a car, as fractions of its length (x, from the rear at -0.5 to the front at
/// 0.5) and height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Cabin base: rear and front ends.
    pub cabin_base: [f64; 2],
    /// Roof: rear and front ends.
    pub roof: [f64; 2],
    /// Height of the belt line (top of the body) over the total height.
    pub belt: f64,
    /// Wheel radius, metres.
    pub wheel_radius: f64,
}

impl Shape {
    /// Saloon, hatchback or estate proportions, taller cars getting longer roofs.
    pub fn sample(rng: &mut Rng, dimensions: [f64; 3]) -> Shape {
        let [h, _, l] = dimensions;
        let hatch = l < 3.7 || rng.uniform() < 0.35;
        let rear = if hatch {
            rng.range(-0.47, -0.42)
        } else {
            rng.range(-0.34, -0.28)
        };
        let base_front = rng.range(0.12, 0.2);
        Shape {
            cabin_base: [rear - 0.02, base_front],
            roof: [
                rear + if hatch { 0.04 } else { 0.1 },
                base_front - rng.range(0.18, 0.24),
            ],
            belt: if h > 1.7 {
                rng.range(0.5, 0.56)
            } else {
                rng.range(0.53, 0.6)
            },
            wheel_radius: (0.205 * h).clamp(0.28, 0.4),
        }
    }
}

/// Paint colours in the proportions of a European street: mostly grey, black, white and
/// silver, some blue and red.
const PAINTS: [([f32; 3], u32); 9] = [
    ([0.75, 0.75, 0.74], 20),  // white
    ([0.03, 0.03, 0.035], 18), // black
    ([0.25, 0.26, 0.27], 16),  // grey
    ([0.5, 0.51, 0.52], 16),   // silver
    ([0.05, 0.1, 0.3], 10),    // blue
    ([0.45, 0.04, 0.03], 8),   // red
    ([0.08, 0.2, 0.1], 4),     // green
    ([0.35, 0.28, 0.18], 4),   // beige
    ([0.6, 0.45, 0.05], 4),    // yellow
];

/// A paint colour drawn from the street palette (`PAINTS`), slightly varied.
pub fn sample_paint(rng: &mut Rng) -> [f32; 3] {
    let total: u32 = PAINTS.iter().map(|p| p.1).sum();
    let mut r = rng.below(total as usize) as u32;
    let mut colour = PAINTS[0].0;
    for (c, w) in PAINTS {
        if r < w {
            colour = c;
            break;
        }
        r -= w;
    }
    let shade = rng.range(0.85, 1.15) as f32;
    colour.map(|c| (c * shade).min(0.9))
}

const TYRE: Material = Material::matte([0.025, 0.025, 0.025]);
const HUB: Material = Material::matte([0.3, 0.3, 0.31]);
const SILL_MATERIAL: Material = Material::matte([0.02, 0.02, 0.02]);
const TRIM: Material = Material::matte([0.06, 0.06, 0.065]);
const GLASS: Material = Material {
    albedo: [0.04, 0.05, 0.06],
    surface: Surface::Glass,
    grain: Grain::NONE,
};
const HEADLAMP: Material = Material {
    albedo: [0.85, 0.85, 0.8],
    surface: Surface::Lamp,
    grain: Grain::NONE,
};
const TAIL_LAMP: Material = Material {
    albedo: [0.55, 0.03, 0.02],
    surface: Surface::Lamp,
    grain: Grain::NONE,
};

impl Car {
    /// The 3D box corners (KITTI's order and convention) of this car.
    pub fn corners(&self) -> [[f64; 3]; 8] {
        let [h, w, l] = self.dimensions;
        crate::camera::box_corners(
            &crate::boxes::Dimensions {
                height: h as f32,
                width: w as f32,
                length: l as f32,
            },
            self.location,
            self.rotation_y,
        )
    }

    /// A point given in the car's frame (`x` forward, `up` above the road, `z` to its
    /// right-hand side as KITTI's box width axis) in camera coordinates.
    fn point(&self, x: f64, up: f64, z: f64) -> [f64; 3] {
        let (s, c) = self.rotation_y.sin_cos();
        let o = self.location;
        [o[0] + c * x + s * z, o[1] - up, o[2] - s * x + c * z]
    }

    /// An axis-aligned box of the car's frame, `x0..x1`, `up0..up1`, `z0..z1`.
    fn block(&self, x: [f64; 2], up: [f64; 2], z: [f64; 2]) -> [[f64; 3]; 8] {
        std::array::from_fn(|i| {
            let xi = if i % 4 == 1 || i % 4 == 2 { x[1] } else { x[0] };
            let zi = if i % 4 >= 2 { z[1] } else { z[0] };
            self.point(xi, if i < 4 { up[0] } else { up[1] }, zi)
        })
    }

    /// The triangle mesh of the car in camera coordinates.
    pub fn mesh(&self) -> Mesh {
        let [h, w, l] = self.dimensions;
        let s = &self.shape;
        let paint = Material {
            albedo: self.paint,
            surface: Surface::Paint,
            grain: Grain::NONE,
        };
        let mut m = Mesh::default();
        let (hl, hw) = (l / 2.0, w / 2.0);
        m.hexahedron(
            &self.block([-hl, hl], [0.0, SILL], [-hw, hw]),
            [SILL_MATERIAL; 6],
        );
        let r = s.wheel_radius;
        let clearance = 0.7 * r;
        let belt = s.belt * h;
        let body_x = [-hl + 0.01, hl - 0.01];
        let body_z = hw - 0.015;
        m.hexahedron(
            &self.block(body_x, [clearance, belt], [-body_z, body_z]),
            [paint; 6],
        );
        // Bumpers, lamps: decals a few millimetres in front of the body's end faces.
        for (end, lamp) in [(1.0, HEADLAMP), (-1.0, TAIL_LAMP)] {
            let x = end * (hl - 0.005);
            let quad = |up: [f64; 2], z: [f64; 2]| {
                [
                    self.point(x, up[0], z[0]),
                    self.point(x, up[0], z[1]),
                    self.point(x, up[1], z[1]),
                    self.point(x, up[1], z[0]),
                ]
            };
            let inside = self.point(0.0, belt / 2.0, 0.0);
            m.polygon(
                &quad(
                    [clearance, clearance + 0.14],
                    [-body_z + 0.02, body_z - 0.02],
                ),
                inside,
                TRIM,
            );
            let lamp_up = [belt - 0.17, belt - 0.05];
            for side in [-1.0, 1.0] {
                let z = [side * (body_z - 0.06), side * (body_z - 0.06 - 0.28 * w)];
                m.polygon(&quad(lamp_up, z), inside, lamp);
            }
        }
        // Cabin: narrower at the roof (tumblehome), windscreens sloped.
        let cabin: [[f64; 3]; 8] = {
            let (zb, zt) = (hw - 0.06, hw - 0.17);
            let base = [s.cabin_base[0] * l, s.cabin_base[1] * l];
            let roof = [s.roof[0] * l, s.roof[1] * l];
            [
                self.point(base[0], belt, -zb),
                self.point(base[1], belt, -zb),
                self.point(base[1], belt, zb),
                self.point(base[0], belt, zb),
                self.point(roof[0], h, -zt),
                self.point(roof[1], h, -zt),
                self.point(roof[1], h, zt),
                self.point(roof[0], h, zt),
            ]
        };
        m.hexahedron(&cabin, [paint; 6]);
        let centre = scale(cabin.iter().fold([0.0; 3], |a, &p| add(a, p)), 0.125);
        // Windows: the cabin's four sides, shrunk to leave pillars and lifted off the face.
        for (face, shrink, split) in [
            ([0, 1, 5, 4], 0.8, true),
            ([1, 2, 6, 5], 0.86, false),
            ([2, 3, 7, 6], 0.8, true),
            ([3, 0, 4, 7], 0.84, false),
        ] {
            let q = face.map(|i| cabin[i]);
            let mid = scale(q.iter().fold([0.0; 3], |a, &p| add(a, p)), 0.25);
            let lift = scale(sub(mid, centre), 0.01 / dist(mid, centre));
            let q = q.map(|p| add(add(mid, scale(sub(p, mid), shrink)), lift));
            if split {
                // Two side windows either side of a B-pillar.
                let lerp = |a: [f64; 3], b: [f64; 3], t: f64| add(a, scale(sub(b, a), t));
                let (a0, a1) = (lerp(q[0], q[1], 0.47), lerp(q[0], q[1], 0.53));
                let (b0, b1) = (lerp(q[3], q[2], 0.47), lerp(q[3], q[2], 0.53));
                m.polygon(&[q[0], a0, b0, q[3]], centre, GLASS);
                m.polygon(&[a1, q[1], q[2], b1], centre, GLASS);
            } else {
                m.polygon(&q, centre, GLASS);
            }
        }
        // Wheels: their outer faces 1 cm proud of the body sides, inside the box.
        let axle = hl - (0.2 * l).min(0.95);
        for x in [-axle, axle] {
            for side in [-1.0, 1.0] {
                let outer = self.point(x, r, side * (hw - 0.005));
                let inner = self.point(x, r, side * (hw - 0.22));
                let up = sub(self.point(x, r + 1.0, 0.0), self.point(x, r, 0.0));
                m.cylinder(inner, outer, up, r, 12, TYRE);
                let hub = self.point(x, r, side * (hw - 0.002));
                let axis = sub(outer, inner);
                let across = cross(axis, up);
                let ring: Vec<[f64; 3]> = (0..8)
                    .map(|k| {
                        let t = std::f64::consts::TAU * k as f64 / 8.0;
                        add(
                            hub,
                            add(
                                scale(up, 0.62 * r * t.cos()),
                                scale(across, 0.62 * r * t.sin() / norm(across)),
                            ),
                        )
                    })
                    .collect();
                m.polygon(&ring, inner, HUB);
            }
        }
        m
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    norm(sub(a, b))
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car(location: [f64; 3], rotation_y: f64) -> Car {
        let mut rng = Rng::new(3);
        // Exact in f32, as the generator's dimensions are, so that the box corners (from f32
        // label fields) and the mesh (from f64) meet exactly.
        let dimensions = [1.5, 1.625, 3.875];
        Car {
            dimensions,
            location,
            rotation_y,
            paint: sample_paint(&mut rng),
            shape: Shape::sample(&mut rng, dimensions),
        }
    }

    #[test]
    fn mesh_lies_inside_its_box_and_reaches_its_bottom_corners() {
        for ry in [0.0, 0.7, -1.9, 3.0] {
            let c = car([2.0, 1.65, 15.0], ry);
            let corners = c.corners();
            let (s, co) = ry.sin_cos();
            // Into the car's frame: x forward, z sideways, height up.
            let local = |p: [f64; 3]| {
                let d = sub(p, c.location);
                [co * d[0] - s * d[2], -d[1], s * d[0] + co * d[2]]
            };
            let mesh = c.mesh();
            for t in &mesh.triangles {
                for &p in &t.v {
                    let q = local(p);
                    assert!(q[0].abs() <= 1.9375 + 1e-9, "{q:?}");
                    assert!((-1e-9..=1.5 + 1e-9).contains(&q[1]), "{q:?}");
                    assert!(q[2].abs() <= 0.8125 + 1e-9, "{q:?}");
                }
            }
            for corner in &corners[..4] {
                let touches = mesh
                    .triangles
                    .iter()
                    .any(|t| t.v.iter().any(|&p| dist(p, *corner) < 1e-9));
                assert!(touches, "bottom corner {corner:?} is not on the mesh");
            }
            // The roof reaches the top of the box.
            let top = mesh
                .triangles
                .iter()
                .flat_map(|t| t.v)
                .map(|p| local(p)[1])
                .fold(0.0, f64::max);
            assert!((top - 1.5).abs() < 1e-9);
        }
    }
}
