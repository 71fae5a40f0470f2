//! Triangle meshes in camera coordinates, built from convex solids whose faces point outwards.

/// How a surface reflects light (see `shading.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Diffuse only: walls, bark, leaves, tyres.
    Matte,
    /// Car paint: diffuse plus a sun highlight.
    Paint,
    /// Windows: dark, reflecting the sky.
    Glass,
    /// Lamps: their own colour whatever the light.
    Lamp,
}

/// A surface's texture: its colour scaled by value noise over its points in space, two octaves
/// (drawn only when the frame's [`crate::data::synth::SceneDetail`] asks for textures).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grain {
    /// Contrast: the colour is scaled by a factor in `1 - amplitude ..= 1 + amplitude`.
    pub amplitude: f32,
    /// Size of the coarser octave's noise cells, metres (the finer one's is a quarter).
    pub cell: f64,
}

impl Grain {
    /// No texture.
    pub const NONE: Grain = Grain {
        amplitude: 0.0,
        cell: 1.0,
    };
}

/// A surface's colour (linear RGB albedo, 0..1), reflection model and texture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Linear RGB reflectance.
    pub albedo: [f32; 3],
    /// Reflection model.
    pub surface: Surface,
    /// Texture.
    pub grain: Grain,
}

impl Material {
    /// A diffuse material without texture.
    pub const fn matte(albedo: [f32; 3]) -> Material {
        Material {
            albedo,
            surface: Surface::Matte,
            grain: Grain::NONE,
        }
    }

    /// This material with texture `grain`.
    pub const fn with_grain(self, amplitude: f32, cell: f64) -> Material {
        Material {
            grain: Grain { amplitude, cell },
            ..self
        }
    }
}

/// One triangle in camera coordinates. Seen from outside, its vertices run so that
/// `(b - a) x (c - a)` is its outward normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    /// Vertices in camera coordinates, metres.
    pub v: [[f64; 3]; 3],
    /// What the triangle is made of.
    pub material: Material,
}

impl Triangle {
    /// The unit outward normal.
    pub fn normal(&self) -> [f64; 3] {
        normalize(cross(sub(self.v[1], self.v[0]), sub(self.v[2], self.v[0])))
    }
}

/// A set of triangles drawn as one object.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// The triangles.
    pub triangles: Vec<Triangle>,
}

impl Mesh {
    /// Adds a planar convex polygon as a fan, oriented so that its normal points away from
    /// `inside` (a point of the solid it bounds).
    pub fn polygon(&mut self, points: &[[f64; 3]], inside: [f64; 3], material: Material) {
        let n = points.len();
        debug_assert!(n >= 3);
        let centre = scale(
            points.iter().fold([0.0; 3], |s, &p| add(s, p)),
            1.0 / n as f64,
        );
        let normal = cross(sub(points[1], points[0]), sub(points[2], points[0]));
        let flip = dot(normal, sub(centre, inside)) < 0.0;
        for i in 1..n - 1 {
            let (b, c) = if flip {
                (points[i + 1], points[i])
            } else {
                (points[i], points[i + 1])
            };
            self.triangles.push(Triangle {
                v: [points[0], b, c],
                material,
            });
        }
    }

    /// Adds a convex hexahedron from its 8 corners: 0-3 one face in order around it, 4-7 the
    /// opposite face with `i + 4` joined to `i`. `materials` are for the faces
    /// `[0123, 4567, 0154, 1265, 2376, 3047]`.
    pub fn hexahedron(&mut self, c: &[[f64; 3]; 8], materials: [Material; 6]) {
        let inside = scale(c.iter().fold([0.0; 3], |s, &p| add(s, p)), 0.125);
        let faces = [
            [0, 1, 2, 3],
            [4, 5, 6, 7],
            [0, 1, 5, 4],
            [1, 2, 6, 5],
            [2, 3, 7, 6],
            [3, 0, 4, 7],
        ];
        for (f, m) in faces.iter().zip(materials) {
            self.polygon(&f.map(|i| c[i]), inside, m);
        }
    }

    /// Adds a prism of one material over a regular `sides`-gon: caps of radius `radius` centred
    /// on `a` and `b`, with `up` (perpendicular to `b - a`) fixing the polygon's first corner.
    pub fn cylinder(
        &mut self,
        a: [f64; 3],
        b: [f64; 3],
        up: [f64; 3],
        radius: f64,
        sides: usize,
        material: Material,
    ) {
        let axis = sub(b, a);
        let ra = regular_polygon(a, axis, up, radius, sides);
        let rb = regular_polygon(b, axis, up, radius, sides);
        let inside = scale(add(a, b), 0.5);
        for k in 0..sides {
            let k1 = (k + 1) % sides;
            self.polygon(&[ra[k], ra[k1], rb[k1], rb[k]], inside, material);
        }
        self.polygon(&ra, inside, material);
        self.polygon(&rb, inside, material);
    }

    /// Adds a pyramid over a regular `sides`-gon of radius `radius` centred on `base`, with its
    /// apex at `apex`; `up` (perpendicular to the axis) fixes the polygon's first corner.
    pub fn cone(
        &mut self,
        base: [f64; 3],
        apex: [f64; 3],
        up: [f64; 3],
        radius: f64,
        sides: usize,
        material: Material,
    ) {
        let ring = regular_polygon(base, sub(apex, base), up, radius, sides);
        let inside = scale(add(scale(base, 3.0), apex), 0.25);
        for k in 0..sides {
            self.polygon(&[ring[k], ring[(k + 1) % sides], apex], inside, material);
        }
        self.polygon(&ring, inside, material);
    }
}

/// The corners of a regular `sides`-gon of radius `radius` centred on `centre` in the plane
/// perpendicular to `axis`: the first in the direction of `up` (perpendicular to `axis`), the
/// next ones turning towards `axis x up`. The caps of [`Mesh::cylinder`] and the base of
/// [`Mesh::cone`].
fn regular_polygon(
    centre: [f64; 3],
    axis: [f64; 3],
    up: [f64; 3],
    radius: f64,
    sides: usize,
) -> Vec<[f64; 3]> {
    let u = normalize(up);
    let w = cross(normalize(axis), u);
    (0..sides)
        .map(|k| {
            let t = std::f64::consts::TAU * k as f64 / sides as f64;
            add(
                centre,
                add(scale(u, radius * t.cos()), scale(w, radius * t.sin())),
            )
        })
        .collect()
}

pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GREY: Material = Material::matte([0.5; 3]);

    fn centroid(m: &Mesh) -> [f64; 3] {
        let n = (m.triangles.len() * 3) as f64;
        let s = m.triangles.iter().flat_map(|t| t.v).fold([0.0; 3], add);
        scale(s, 1.0 / n)
    }

    /// Every face of a convex solid points away from its centroid, whatever order the builder
    /// was given its points in.
    fn assert_outward(m: &Mesh) {
        let c = centroid(m);
        for t in &m.triangles {
            let mid = scale(add(add(t.v[0], t.v[1]), t.v[2]), 1.0 / 3.0);
            assert!(dot(t.normal(), sub(mid, c)) > 0.0, "{t:?}");
        }
    }

    #[test]
    fn solids_face_outwards() {
        let mut m = Mesh::default();
        let c = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 1.0],
            [0.0, 0.0, 1.0],
            [0.0, -1.0, 0.0],
            [1.0, -1.0, 0.0],
            [1.0, -1.0, 1.0],
            [0.0, -1.0, 1.0],
        ];
        m.hexahedron(&c, [GREY; 6]);
        assert_eq!(m.triangles.len(), 12);
        assert_outward(&m);
        let mut m = Mesh::default();
        m.cylinder([0.0; 3], [0.0, 0.0, 0.3], [0.0, 1.0, 0.0], 0.3, 10, GREY);
        assert_eq!(m.triangles.len(), 10 * 2 + 2 * 8);
        assert_outward(&m);
        let mut m = Mesh::default();
        m.cone([0.0; 3], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0], 1.0, 6, GREY);
        assert_eq!(m.triangles.len(), 6 + 4);
        assert_outward(&m);
    }

    #[test]
    fn a_regular_polygon_starts_along_up_and_lies_around_its_axis() {
        let centre = [1.0, 2.0, 3.0];
        let axis = [0.0, 0.0, 5.0];
        let corners = regular_polygon(centre, axis, [0.0, 2.0, 0.0], 0.5, 4);
        assert_eq!(corners.len(), 4);
        assert_eq!(corners[0], [1.0, 2.5, 3.0]);
        // Turning from up (y) towards z x y = -x.
        assert!(sub(corners[1], [0.5, 2.0, 3.0])
            .iter()
            .all(|d| d.abs() < 1e-12));
        for c in &corners {
            let r = sub(*c, centre);
            assert!(dot(r, axis).abs() < 1e-12);
            assert!((dot(r, r).sqrt() - 0.5).abs() < 1e-12);
        }
    }
}
