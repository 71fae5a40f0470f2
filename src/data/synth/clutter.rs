//! Unlabelled clutter beside the road: buildings with windows in towns, trees in the country,
//! lamp posts in both, and (as a scene detail) hedges, fences and low walls. It occludes cars like anything else but carries no label.

use super::mesh::{Grain, Material, Mesh, Surface};
use super::scene::{overlap, Pose, Road};
use crate::rng::Rng;

/// How far along the road clutter is placed, metres: beyond it, buildings are a few pixels
/// tall and lost in the haze.
const REACH: f64 = 160.0;

/// Facade colours: plaster, render, brick, concrete.
const FACADES: [[f32; 3]; 7] = [
    [0.55, 0.5, 0.42],
    [0.6, 0.58, 0.55],
    [0.45, 0.38, 0.3],
    [0.35, 0.16, 0.1],
    [0.3, 0.3, 0.3],
    [0.5, 0.42, 0.3],
    [0.4, 0.45, 0.45],
];

const WINDOW: Material = Material {
    albedo: [0.03, 0.035, 0.04],
    surface: Surface::Glass,
    grain: Grain::NONE,
};
const POLE: Material = Material::matte([0.2, 0.21, 0.22]).with_grain(0.08, 0.4);
const BARK: Material = Material::matte([0.12, 0.08, 0.05]).with_grain(0.35, 0.1);

/// The clutter of one frame in camera coordinates. `cars` are the cars' footprints (camera xz
/// plane): a piece of clutter that would stand on one is left out.
pub fn sample(rng: &mut Rng, road: &Road, pose: &Pose, cars: &[[[f64; 2]; 4]]) -> Vec<Mesh> {
    let mut meshes = Vec::new();
    let [outer_left, outer_right] = road.outer_lines();
    for side in [-1.0, 1.0] {
        let line = if side < 0.0 { outer_left } else { outer_right };
        if road.urban {
            buildings(rng, side, line, &mut meshes);
        } else {
            trees(rng, side, line, 0.5, 12.0, &mut meshes);
        }
        // Lamp posts on the pavement, near the kerb.
        let kerb = if side < 0.0 {
            road.left_edge - road.parking
        } else {
            road.right_edge() + road.parking
        };
        let x = kerb + side * 0.5;
        let spacing = rng.range(18.0, 35.0);
        let mut z = rng.range(0.0, spacing);
        while z < REACH {
            let mut m = Mesh::default();
            let top = [x, -rng.range(5.0, 8.0), z];
            m.cylinder([x, 0.0, z], top, [1.0, 0.0, 0.0], 0.08, 6, POLE);
            meshes.push(m);
            z += spacing;
        }
    }
    if road.urban {
        // Street trees between the lamp posts, in some streets.
        for side in [-1.0, 1.0] {
            if rng.uniform() < 0.4 {
                let line = if side < 0.0 { outer_left } else { outer_right };
                trees(rng, side, line - side * 1.2, 0.0, 15.0, &mut meshes);
            }
        }
    }
    place(meshes, pose, cars)
}

/// Hedges, fences and low walls along both pavements' outer edges, in stretches with gaps:
/// long, repetitive structures at car height that a detector must learn are not cars. Drawn
/// from their own stream so that the other clutter is the same with or without them.
pub fn sample_boundaries(
    rng: &mut Rng,
    road: &Road,
    pose: &Pose,
    cars: &[[[f64; 2]; 4]],
) -> Vec<Mesh> {
    let mut meshes = Vec::new();
    for (side, line) in [-1.0, 1.0].into_iter().zip(road.outer_lines()) {
        // On the pavement, just inside its outer edge.
        let x = line - side * 0.2;
        let mut z = rng.range(-10.0, 10.0);
        while z < REACH {
            let length = rng.range(4.0, 30.0);
            if rng.uniform() < 0.7 {
                let kind = rng.below(3);
                let mut m = Mesh::default();
                match kind {
                    0 => hedge(rng, side, x, [z, z + length], &mut m),
                    1 => fence(rng, side, x, [z, z + length], &mut m),
                    _ => wall(rng, side, x, [z, z + length], &mut m),
                }
                meshes.push(m);
            }
            z += length + rng.range(1.0, 8.0);
        }
    }
    place(meshes, pose, cars)
}

/// The road-frame corners (KITTI's hexahedron order) of a box from `x` outwards by `depth`
/// on `side`, spanning `z` along the road and `height` up from the ground.
fn slab(side: f64, x: f64, depth: f64, z: [f64; 2], height: [f64; 2]) -> [[f64; 3]; 8] {
    std::array::from_fn(|i| {
        let xi = if i % 4 == 1 || i % 4 == 2 {
            x + side * depth
        } else {
            x
        };
        let zi = if i % 4 >= 2 { z[1] } else { z[0] };
        [xi, -(if i < 4 { height[0] } else { height[1] }), zi]
    })
}

/// A clipped hedge: a dense box of leaves.
fn hedge(rng: &mut Rng, side: f64, x: f64, z: [f64; 2], m: &mut Mesh) {
    let green = [0.05, 0.11, 0.035].map(|c| c * rng.range(0.6, 1.4) as f32);
    let leaves = Material::matte(green).with_grain(0.65, 0.35);
    let (height, depth) = (rng.range(0.8, 2.2), rng.range(0.6, 1.2));
    m.hexahedron(&slab(side, x, depth, z, [0.0, height]), [leaves; 6]);
}

/// A paling fence: posts, two rails and upright boards with gaps between them.
fn fence(rng: &mut Rng, side: f64, x: f64, z: [f64; 2], m: &mut Mesh) {
    let shade = rng.range(0.15, 0.6) as f32;
    let tint = [1.0, 0.9, 0.75].map(|c| c * shade);
    let wood = Material::matte(tint).with_grain(0.25, 0.2);
    let height = rng.range(0.9, 1.8);
    let pitch = rng.range(0.1, 0.25);
    let board = pitch * rng.range(0.4, 0.8);
    for rail in [0.25, 0.8] {
        let h = rail * height;
        m.hexahedron(&slab(side, x, 0.05, z, [h - 0.04, h + 0.04]), [wood; 6]);
    }
    let mut at = z[0];
    while at + board < z[1] {
        let top = height * rng.range(0.97, 1.03);
        m.hexahedron(
            &slab(side, x - side * 0.03, 0.02, [at, at + board], [0.05, top]),
            [wood; 6],
        );
        at += pitch;
    }
}

/// A low wall of concrete, stone or brick.
fn wall(rng: &mut Rng, side: f64, x: f64, z: [f64; 2], m: &mut Mesh) {
    let facade = FACADES[rng.below(FACADES.len())];
    let stone =
        Material::matte(facade.map(|c| c * rng.range(0.7, 1.1) as f32)).with_grain(0.2, 0.3);
    let height = rng.range(0.4, 1.3);
    m.hexahedron(
        &slab(side, x, rng.range(0.2, 0.4), z, [0.0, height]),
        [stone; 6],
    );
}

/// The pieces of `meshes` (road frame) that keep clear of every car, in camera coordinates.
fn place(meshes: Vec<Mesh>, pose: &Pose, cars: &[[[f64; 2]; 4]]) -> Vec<Mesh> {
    meshes
        .into_iter()
        .filter(|m| clear_mesh(pose, m, cars))
        .map(|m| to_camera(m, pose))
        .collect()
}

/// A row of buildings whose facades stand on `line` (road-frame x) or a little behind it.
fn buildings(rng: &mut Rng, side: f64, line: f64, meshes: &mut Vec<Mesh>) {
    let mut z = rng.range(-15.0, 0.0);
    while z < REACH {
        let length = rng.range(6.0, 22.0);
        let height = rng.range(5.0, 18.0);
        let front = line + side * rng.range(0.0, 1.5);
        let back = front + side * rng.range(8.0, 15.0);
        let facade = FACADES[rng.below(FACADES.len())];
        let tint = rng.range(0.85, 1.15) as f32;
        let wall = Material::matte(facade.map(|c| c * tint)).with_grain(0.15, 1.2);
        let (z0, z1) = (z, z + length);
        let corner = |i: usize| {
            let x = if i % 4 == 1 || i % 4 == 2 {
                back
            } else {
                front
            };
            let zz = if i % 4 >= 2 { z1 } else { z0 };
            [x, if i < 4 { 0.0 } else { -height }, zz]
        };
        let mut m = Mesh::default();
        m.hexahedron(&std::array::from_fn(corner), [wall; 6]);
        // Windows on the facade facing the road, a few centimetres proud of it.
        let x = front - side * 0.03;
        let inside = [front + side, -height / 2.0, (z0 + z1) / 2.0];
        let floors = ((height - 1.0) / 3.0) as usize;
        let columns = ((length - 1.0) / 2.4) as usize;
        let pitch = (length - 1.0) / columns.max(1) as f64;
        for f in 0..floors {
            let (y0, y1) = (-(f as f64 * 3.0 + 1.0), -(f as f64 * 3.0 + 2.4));
            for c in 0..columns {
                let za = z0 + 0.5 + c as f64 * pitch + 0.3 * pitch;
                let zb = za + 0.45 * pitch;
                m.polygon(
                    &[[x, y0, za], [x, y0, zb], [x, y1, zb], [x, y1, za]],
                    inside,
                    WINDOW,
                );
            }
        }
        meshes.push(m);
        z += length
            + if rng.uniform() < 0.3 {
                rng.range(2.0, 12.0)
            } else {
                0.0
            };
    }
}

/// A row of trees from `line` (road-frame x) outwards by up to `depth` metres, one every
/// `spacing` metres on average.
fn trees(rng: &mut Rng, side: f64, line: f64, depth: f64, spacing: f64, meshes: &mut Vec<Mesh>) {
    let mut z = rng.range(-10.0, spacing);
    while z < REACH {
        let x = line + side * rng.range(0.5, 0.5 + depth.max(0.1));
        let trunk = rng.range(2.0, 3.5);
        let crown = rng.range(2.5, 6.0);
        let radius = rng.range(1.5, 3.0);
        let leaves = Material::matte([0.06, 0.12, 0.04].map(|c| c * rng.range(0.7, 1.3) as f32))
            .with_grain(0.75, 0.5);
        let mut m = Mesh::default();
        m.cylinder(
            [x, 0.0, z],
            [x, -trunk - 0.5, z],
            [1.0, 0.0, 0.0],
            0.15,
            6,
            BARK,
        );
        // The crown: a squat prism with pointed ends, a cheap irregular blob.
        let mid = [x, -trunk - crown * 0.45, z];
        let turn = [rng.range(-1.0, 1.0), 0.0, 1.0];
        m.cylinder(
            [x, -trunk - crown * 0.25, z],
            [x, -trunk - crown * 0.65, z],
            turn,
            radius,
            7,
            leaves,
        );
        m.cone(
            [x, -trunk - crown * 0.25, z],
            [x, -trunk + 0.1, z],
            turn,
            radius,
            7,
            leaves,
        );
        m.cone(mid, [x, -trunk - crown, z], turn, radius * 0.9, 7, leaves);
        meshes.push(m);
        z += spacing * rng.range(0.5, 1.5);
    }
}

/// Whether the ground footprint of `mesh` (road frame, its bounding rectangle) keeps clear of
/// every car.
fn clear_mesh(pose: &Pose, mesh: &Mesh, cars: &[[[f64; 2]; 4]]) -> bool {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in mesh.triangles.iter().flat_map(|t| t.v) {
        lo = [lo[0].min(p[0]), lo[1].min(p[2])];
        hi = [hi[0].max(p[0]), hi[1].max(p[2])];
    }
    let rect = [
        [lo[0], lo[1]],
        [hi[0], lo[1]],
        [hi[0], hi[1]],
        [lo[0], hi[1]],
    ]
    .map(|q| {
        let p = pose.to_camera([q[0], 0.0, q[1]]);
        [p[0], p[2]]
    });
    cars.iter().all(|c| !overlap(c, &rect, 0.1))
}

/// `mesh` moved from the road frame into camera coordinates (a rigid motion keeps every
/// face's orientation).
fn to_camera(mut mesh: Mesh, pose: &Pose) -> Mesh {
    for t in &mut mesh.triangles {
        t.v = t.v.map(|p| pose.to_camera(p));
    }
    mesh
}
