//! A triangle rasteriser with a depth buffer and per-pixel object ids.
//!
//! Pixel `(i, j)` is sampled at its centre, which is at integer coordinates `(i, j)` in KITTI's
//! pixel convention. Edge functions are evaluated in 24.8 fixed point with the top-left fill
//! rule, so triangles that share an edge cover each pixel along it exactly once: a mesh has no
//! cracks and no double coverage, which the pixel counts of the labels rely on.

use super::background::value_noise3;
use super::mesh::{Grain, Mesh, Triangle};

/// Homogeneous depth (metres) at which geometry is clipped: the nearest a synthetic object
/// can come to the camera and still be drawn.
pub const NEAR: f64 = 0.1;

/// Sub-pixel precision of vertex positions.
const SUBPIXEL: f64 = 256.0;

/// Vertex coordinates beyond this many pixels cannot occur for scenes within a few hundred
/// metres clipped at [`NEAR`]; a triangle reaching past it is dropped rather than overflow the
/// fixed-point edge functions.
const MAX_COORDINATE: f64 = (1u64 << 23) as f64;

/// A triangle after projection: `(u, v, 1 / w)` per vertex, in pixel coordinates.
type Screen = [[f64; 3]; 3];

/// Projects a triangle with the 3x4 row-major `p`, clips it at [`NEAR`] and calls `emit` with
/// each resulting screen-space triangle (none, one or two).
pub fn project_clipped(p: &[f64; 12], t: &Triangle, mut emit: impl FnMut(Screen)) {
    let clip = t.v.map(|x| {
        let r = |k: usize| p[k] * x[0] + p[k + 1] * x[1] + p[k + 2] * x[2] + p[k + 3];
        [r(0), r(4), r(8)]
    });
    // Sutherland-Hodgman against w >= NEAR; homogeneous coordinates interpolate linearly.
    let mut poly = [[0.0; 3]; 4];
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (clip[i], clip[(i + 1) % 3]);
        let (ina, inb) = (a[2] >= NEAR, b[2] >= NEAR);
        if ina {
            poly[n] = a;
            n += 1;
        }
        if ina != inb {
            let s = (NEAR - a[2]) / (b[2] - a[2]);
            poly[n] = std::array::from_fn(|k| a[k] + s * (b[k] - a[k]));
            n += 1;
        }
    }
    if n < 3 {
        return;
    }
    let screen = |h: [f64; 3]| [h[0] / h[2], h[1] / h[2], 1.0 / h[2]];
    for k in 1..n - 1 {
        emit([screen(poly[0]), screen(poly[k]), screen(poly[k + 1])]);
    }
}

/// Rasterises one screen-space triangle into a `width x height` grid of samples at integer
/// coordinates, calling `fragment(index, inverse_depth)` for every covered sample
/// (`index = j * width + i`). Back faces (clockwise on screen, seen from the camera) are
/// skipped: every mesh here is closed, so its front faces cover its whole silhouette.
pub fn rasterise(s: &Screen, width: usize, height: usize, mut fragment: impl FnMut(usize, f32)) {
    if s.iter()
        .any(|v| v[0].abs() > MAX_COORDINATE || v[1].abs() > MAX_COORDINATE)
    {
        return;
    }
    let fx = s.map(|v| (v[0] * SUBPIXEL).round() as i64);
    let fy = s.map(|v| (v[1] * SUBPIXEL).round() as i64);
    // Twice the signed area; with y pointing down, front faces have a negative one.
    let area = (fx[1] - fx[0]) * (fy[2] - fy[0]) - (fy[1] - fy[0]) * (fx[2] - fx[0]);
    if area >= 0 {
        return;
    }
    // Swap b and c so that the area is positive and edge functions are positive inside.
    let order = [0, 2, 1];
    let (x, y, iw) = (
        order.map(|k| fx[k]),
        order.map(|k| fy[k]),
        order.map(|k| s[k][2]),
    );
    let area = -area;
    let lo_x = ((x.iter().min().unwrap() + 255) >> 8).max(0);
    let hi_x = (x.iter().max().unwrap() >> 8).min(width as i64 - 1);
    let lo_y = ((y.iter().min().unwrap() + 255) >> 8).max(0);
    let hi_y = (y.iter().max().unwrap() >> 8).min(height as i64 - 1);
    if lo_x > hi_x || lo_y > hi_y {
        return;
    }
    // Edge k runs from vertex k to vertex k + 1 and is opposite vertex k + 2.
    let mut dx = [0i64; 3];
    let mut dy = [0i64; 3];
    let mut bias = [0i64; 3];
    for k in 0..3 {
        let (a, b) = (k, (k + 1) % 3);
        dx[k] = x[b] - x[a];
        dy[k] = y[b] - y[a];
        // Top-left rule: samples exactly on an edge belong to the triangle only for top
        // edges (horizontal, interior below) and left edges (interior to the right).
        let top_left = dy[k] < 0 || (dy[k] == 0 && dx[k] > 0);
        bias[k] = if top_left { 0 } else { -1 };
    }
    let edge = |k: usize, px: i64, py: i64| dx[k] * (py - y[k]) - dy[k] * (px - x[k]);
    // Barycentric weight of vertex k is edge (k + 1) / area.
    let inv_area = 1.0 / area as f64;
    let w = [iw[0] * inv_area, iw[1] * inv_area, iw[2] * inv_area];
    let step = [-dy[0] * 256, -dy[1] * 256, -dy[2] * 256];
    let depth_step = (step[1] as f64 * w[0] + step[2] as f64 * w[1] + step[0] as f64 * w[2]) as f32;
    for py in lo_y..=hi_y {
        let (sx, sy) = (lo_x * 256, py * 256);
        let mut e = [edge(0, sx, sy), edge(1, sx, sy), edge(2, sx, sy)];
        let mut depth = (e[1] as f64 * w[0] + e[2] as f64 * w[1] + e[0] as f64 * w[2]) as f32;
        let row = py as usize * width;
        for px in lo_x..=hi_x {
            if (e[0] + bias[0]) | (e[1] + bias[1]) | (e[2] + bias[2]) >= 0 {
                fragment(row + px as usize, depth);
            }
            e[0] += step[0];
            e[1] += step[1];
            e[2] += step[2];
            depth += depth_step;
        }
    }
}

/// The depth, id and colour buffers of one frame.
pub struct Frame {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Inverse homogeneous depth of the nearest surface per pixel; 0 where nothing was drawn.
    pub inverse_depth: Vec<f32>,
    /// Object id of the nearest surface per pixel; 0 for the background and clutter.
    pub id: Vec<u16>,
    /// Linear RGB per pixel, when an image is wanted.
    pub colour: Option<Vec<[f32; 3]>>,
    /// How textured materials are drawn; `None` draws every surface flat.
    pub texture: Option<Texture>,
    /// Id of the last object that touched each pixel, so that an object's own overlapping
    /// triangles are counted once in its silhouette.
    stamp: Vec<u16>,
}

/// Textures in space: the camera's intrinsics, to lift a pixel and its depth back to the point
/// it shows, and the frame's noise seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Texture {
    /// Focal lengths and principal point, pixels, of the projection drawn with.
    pub intrinsics: [f64; 4],
    /// Seed of the noise.
    pub salt: u64,
}

impl Texture {
    /// A texture for projection `p` (row-major 3x4, KITTI's `P2` layout).
    pub fn new(p: &[f64; 12], salt: u64) -> Texture {
        Texture {
            intrinsics: [p[0], p[5], p[2], p[6]],
            salt,
        }
    }

    /// The factor that scales the colour of pixel `(u, v)` at inverse depth `inverse_depth`
    /// on a surface of texture `grain`.
    fn factor(&self, grain: &Grain, u: usize, v: usize, inverse_depth: f32) -> f32 {
        let [fx, fy, cx, cy] = self.intrinsics;
        let z = 1.0 / inverse_depth.max(1e-6) as f64;
        let p = [(u as f64 - cx) * z / fx, (v as f64 - cy) * z / fy, z].map(|c| c / grain.cell);
        let coarse = value_noise3(p, self.salt);
        let fine = value_noise3(p.map(|c| c * 4.0), self.salt ^ 0x5EED);
        1.0 + grain.amplitude * (2.0 * (0.65 * coarse + 0.35 * fine) - 1.0)
    }
}

/// What drawing one object's mesh found out about its projection.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Footprint {
    /// Samples inside the image covered by the object's own triangles, whether or not
    /// something nearer hides them.
    pub silhouette_pixels: u64,
    /// Exact extent `[u_min, v_min, u_max, v_max]` of the projected (clipped) mesh, in pixel
    /// coordinates, not limited to the image; `None` when nothing is in front of the camera.
    pub extent: Option<[f64; 4]>,
}

impl Frame {
    /// Empty buffers; `colour` holds the background already painted, if an image is wanted.
    pub fn new(width: usize, height: usize, colour: Option<Vec<[f32; 3]>>) -> Frame {
        let n = width * height;
        debug_assert!(colour.as_ref().is_none_or(|c| c.len() == n));
        Frame {
            width,
            height,
            inverse_depth: vec![0.0; n],
            id: vec![0; n],
            colour,
            texture: None,
            stamp: vec![0; n],
        }
    }

    /// Draws `mesh` with depth test as object `id` (0: clutter, not counted), projecting with
    /// `p`; `colours` holds one shaded colour per triangle when an image is wanted.
    pub fn draw(
        &mut self,
        p: &[f64; 12],
        mesh: &Mesh,
        id: u16,
        colours: Option<&[[f32; 3]]>,
    ) -> Footprint {
        let mut footprint = Footprint::default();
        let (width, height) = (self.width, self.height);
        let mut extent = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut count = 0u64;
        let texture = self.texture;
        for (k, t) in mesh.triangles.iter().enumerate() {
            let colour = colours.map(|c| c[k]);
            let grain = texture.filter(|_| t.material.grain.amplitude > 0.0);
            project_clipped(p, t, |s| {
                for v in &s {
                    extent = [
                        extent[0].min(v[0]),
                        extent[1].min(v[1]),
                        extent[2].max(v[0]),
                        extent[3].max(v[1]),
                    ];
                }
                let (depth, ids, stamp) = (&mut self.inverse_depth, &mut self.id, &mut self.stamp);
                let mut image = self.colour.as_deref_mut();
                rasterise(&s, width, height, |i, d| {
                    if id != 0 && stamp[i] != id {
                        stamp[i] = id;
                        count += 1;
                    }
                    if d > depth[i] {
                        depth[i] = d;
                        ids[i] = id;
                        if let (Some(img), Some(c)) = (image.as_deref_mut(), colour) {
                            img[i] = match grain {
                                Some(tex) => {
                                    let f = tex.factor(&t.material.grain, i % width, i / width, d);
                                    c.map(|x| x * f)
                                }
                                None => c,
                            };
                        }
                    }
                });
            });
        }
        footprint.silhouette_pixels = count;
        footprint.extent = (extent[0] <= extent[2]).then_some(extent);
        footprint
    }
}

/// The share of `mesh`'s projection that falls outside a `width x height` image, counted on a
/// grid of samples over the projection's whole extent. The grid has the image's pixel pitch
/// unless that would exceed `max_samples`, in which case it is coarsened uniformly (near-plane
/// clipped projections of close objects can be many times the image's size).
pub fn outside_fraction(
    p: &[f64; 12],
    mesh: &Mesh,
    extent: [f64; 4],
    width: usize,
    height: usize,
    max_samples: usize,
) -> f64 {
    let area = (extent[2] - extent[0] + 1.0) * (extent[3] - extent[1] + 1.0);
    let scale = (max_samples as f64 / area).sqrt().min(1.0);
    let (ox, oy) = ((extent[0] * scale).floor(), (extent[1] * scale).floor());
    let gw = ((extent[2] * scale).ceil() - ox) as usize + 1;
    let gh = ((extent[3] * scale).ceil() - oy) as usize + 1;
    let mut covered = vec![false; gw * gh];
    for t in &mesh.triangles {
        project_clipped(p, t, |s| {
            let local = s.map(|v| [v[0] * scale - ox, v[1] * scale - oy, v[2]]);
            rasterise(&local, gw, gh, |i, _| covered[i] = true);
        });
    }
    let (mut total, mut inside) = (0u64, 0u64);
    let (w, h) = (width as f64 - 0.5, height as f64 - 0.5);
    for j in 0..gh {
        let v = (oy + j as f64) / scale;
        for i in 0..gw {
            if covered[j * gw + i] {
                total += 1;
                let u = (ox + i as f64) / scale;
                if (-0.5..w).contains(&u) && (-0.5..h).contains(&v) {
                    inside += 1;
                }
            }
        }
    }
    if total == 0 {
        0.0
    } else {
        1.0 - inside as f64 / total as f64
    }
}

#[cfg(test)]
mod tests {
    use super::super::mesh::Material;
    use super::*;

    const P: [f64; 12] = [
        100.0, 0.0, 50.0, 0.0, 0.0, 100.0, 40.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    const M: Material = Material::matte([0.5; 3]);

    fn cube(centre: [f64; 3], half: f64) -> Mesh {
        let c = centre;
        let corner = |i: usize| {
            let sx = if i % 4 == 1 || i % 4 == 2 { 1.0 } else { -1.0 };
            let sz = if i % 4 >= 2 { 1.0 } else { -1.0 };
            let sy = if i >= 4 { -1.0 } else { 1.0 };
            [c[0] + sx * half, c[1] + sy * half, c[2] + sz * half]
        };
        let mut m = Mesh::default();
        m.hexahedron(&std::array::from_fn(corner), [M; 6]);
        m
    }

    #[test]
    fn square_covers_exactly_its_pixels_once() {
        // A cube face 2 units wide at depth 10 spans u in [40, 60), v in [30, 50) at f = 100:
        // with samples at integer coordinates, 20 x 20 pixels (top-left rule: 40..59).
        let mesh = cube([0.0, 0.0, 11.0], 1.0);
        let mut f = Frame::new(100, 80, None);
        let fp = f.draw(&P, &mesh, 1, None);
        let covered = f.id.iter().filter(|&&i| i == 1).count();
        // The far face is hidden; the near face (z = 10) spans 20 pixels a side.
        assert_eq!(covered, 400);
        assert_eq!(fp.silhouette_pixels, 400);
        let e = fp.extent.unwrap();
        assert!(
            (e[0] - 40.0).abs() < 1e-9 && (e[2] - 60.0).abs() < 1e-9,
            "{e:?}"
        );
        assert_eq!(f.id[30 * 100 + 40], 1);
        assert_eq!(f.id[30 * 100 + 60], 0);
        assert_eq!(f.id[50 * 100 + 40], 0);
    }

    #[test]
    fn nearer_object_wins_and_both_silhouettes_are_counted() {
        let mut f = Frame::new(100, 80, None);
        let far = f.draw(&P, &cube([0.0, 0.0, 21.0], 1.0), 1, None);
        let near = f.draw(&P, &cube([0.5, 0.0, 11.0], 1.0), 2, None);
        assert_eq!(far.silhouette_pixels, 100);
        assert_eq!(near.silhouette_pixels, 400);
        let visible_far = f.id.iter().filter(|&&i| i == 1).count();
        assert!(visible_far < 100, "{visible_far}");
    }

    #[test]
    fn clipping_at_the_near_plane_keeps_the_front_part() {
        // A cube beside the camera, straddling its plane: the part in front is cut at NEAR,
        // not lost, and its extent reaches far beyond the image.
        let mut f = Frame::new(100, 80, None);
        let fp = f.draw(&P, &cube([1.5, 0.0, 0.5], 1.0), 1, None);
        assert!(fp.silhouette_pixels > 0);
        let e = fp.extent.unwrap();
        assert!(e[2] > 500.0, "{e:?}");
    }

    #[test]
    fn outside_fraction_counts_the_share_beyond_the_border() {
        // The same 20 x 20 square shifted so that its left 10 columns lie left of the image.
        let mesh = cube([-0.5, 0.0, 11.0], 1.0); // u in [-5 + 40, ...) with cx = 50: [35, 55)
        let mut f = Frame::new(45, 80, None);
        let fp = f.draw(&P, &mesh, 1, None);
        let e = fp.extent.unwrap();
        let out = outside_fraction(&P, &mesh, e, 45, 80, 1 << 20);
        assert!((out - 0.5).abs() < 1e-9, "{out}"); // columns 35..44 in, 45..54 out
        let coarse = outside_fraction(&P, &mesh, e, 45, 80, 100);
        assert!((coarse - 0.5).abs() < 0.15, "{coarse}");
        assert_eq!(fp.silhouette_pixels, 200);
    }
}
