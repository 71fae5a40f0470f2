//! Camera geometry in KITTI's conventions: 3D box corners, projection with `P2`, the 2D box of
//! a projected 3D box, rays through pixels, distance and depth of an object.
//!
//! Camera coordinates: x right, y down, z forward, metres. Pixel coordinates: `(u, v)` with
//! integer values at pixel centres, the convention of KITTI's projection matrices. Resizing an
//! image by `s` maps `u` to `(u + 0.5) * s - 0.5`, so that the image's outer edges (at -0.5 and
//! `width - 0.5`) map onto each other; [`Intrinsics::scaled`], [`scale_projection`] and
//! [`scale_coordinate`] all use this one mapping.

use crate::boxes::{BBox, Dimensions};

/// `P2` of KITTI frame 000000 (`training/calib/000000.txt`, verbatim), the projection of its
/// left colour camera into its 1242x375 image: the synthetic generator's camera.
pub const KITTI_P2: [f64; 12] = [
    7.070493e+02,
    0.0,
    6.040814e+02,
    4.575831e+01,
    0.0,
    7.070493e+02,
    1.805066e+02,
    -3.454157e-01,
    0.0,
    0.0,
    1.0,
    4.981016e-03,
];

/// The focal length per image height (`fy / height`) of [`KITTI_P2`]'s camera, 707.0493
/// pixels over 375 rows: the synthetic generator's camera and the
/// canonical camera of new models ([`crate::config::HeadConfig::distance_scale`]). Of the
/// object benchmark's 7481 frames, 770 have this focal length and 6057 one of 721.5377 (2%
/// longer), which the canonical scaling corrects for.
pub const KITTI_FOCAL_PER_HEIGHT: f64 = KITTI_P2[5] / 375.0;

/// The intrinsics of KITTI's most common camera, focal length 721.5377 pixels (6057 of the
/// object benchmark's 7481 frames, as [`KITTI_FOCAL_PER_HEIGHT`] says): a real camera for
/// the tests and fuzz targets that need one.
pub const KITTI_INTRINSICS: Intrinsics = Intrinsics {
    fx: 721.5377,
    fy: 721.5377,
    cx: 609.5593,
    cy: 172.854,
};

/// Where a camera is mounted: its height over a flat ground and its pitch. The ground-plane
/// geometry (the inverse-perspective baseline) needs it; the canonical distance scaling cannot
/// undo a different one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    /// Height of the camera's centre over the ground, metres.
    pub height: f64,
    /// Pitch about the camera's x axis, radians (positive: looking down).
    pub pitch: f64,
}

impl Mount {
    /// KITTI's: 1.65 m, level (the synthetic generator's default).
    pub const KITTI: Mount = Mount {
        height: 1.65,
        pitch: 0.0,
    };
}

/// Homogeneous depths below this are treated as behind the camera when clipping box edges, so
/// that a projection never divides by (nearly) zero.
pub const NEAR_PLANE: f64 = 0.01;

/// The 8 corners of a 3D box in camera coordinates.
///
/// `location` is the bottom centre (KITTI), `rotation_y` the yaw about the camera's y axis.
/// Before rotation the corners are at `x = ±l/2`, `z = ±w/2`, `y ∈ {0, -h}`; corners 0-3 are on
/// the bottom face and 4-7 above them in the same order, as in KITTI's devkit.
pub fn box_corners(dimensions: &Dimensions, location: [f64; 3], rotation_y: f64) -> [[f64; 3]; 8] {
    let (h, w, l) = (
        dimensions.height as f64,
        dimensions.width as f64,
        dimensions.length as f64,
    );
    let xs = [l / 2.0, l / 2.0, -l / 2.0, -l / 2.0];
    let zs = [w / 2.0, -w / 2.0, -w / 2.0, w / 2.0];
    let (s, c) = rotation_y.sin_cos();
    let mut out = [[0.0; 3]; 8];
    for (i, corner) in out.iter_mut().enumerate() {
        let (x, y, z) = (xs[i % 4], if i < 4 { 0.0 } else { -h }, zs[i % 4]);
        // Rotation about y: [c 0 s; 0 1 0; -s 0 c].
        *corner = [
            location[0] + c * x + s * z,
            location[1] + y,
            location[2] - s * x + c * z,
        ];
    }
    out
}

/// The 12 edges of a box from [`box_corners`], as corner index pairs.
pub const BOX_EDGES: [(usize, usize); 12] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// The homogeneous depth `w` of `point` under the 3x4 row-major projection `p`.
fn homogeneous_depth(p: &[f64; 12], point: [f64; 3]) -> f64 {
    p[8] * point[0] + p[9] * point[1] + p[10] * point[2] + p[11]
}

/// Projects a point in camera coordinates to pixels with a 3x4 row-major matrix (e.g. `P2`).
/// `None` at or behind the camera (homogeneous depth `<= 0`) or for a non-finite result.
pub fn project(p: &[f64; 12], point: [f64; 3]) -> Option<[f64; 2]> {
    let w = homogeneous_depth(p, point);
    if w.is_nan() || w <= 0.0 {
        return None;
    }
    let u = (p[0] * point[0] + p[1] * point[1] + p[2] * point[2] + p[3]) / w;
    let v = (p[4] * point[0] + p[5] * point[1] + p[6] * point[2] + p[7]) / w;
    (u.is_finite() && v.is_finite()).then_some([u, v])
}

/// The 2D box that encloses the projection of a 3D box's `corners`, optionally clipped to an
/// image of `image_size = (width, height)` pixels (to `[0, width - 1] x [0, height - 1]`, as
/// KITTI's labels are).
///
/// Parts of the box behind the camera are cut off at [`NEAR_PLANE`] edge by edge, so a box
/// that the camera is inside or beside gives the extent of its visible part rather than
/// garbage from a division by a negative depth. `None` when nothing is in front of the camera,
/// or when the clipped box lies wholly outside the image.
pub fn projected_bbox(
    p: &[f64; 12],
    corners: &[[f64; 3]; 8],
    image_size: Option<(u32, u32)>,
) -> Option<BBox> {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut add = |point: [f64; 3]| {
        if let Some(uv) = project(p, point) {
            for k in 0..2 {
                lo[k] = lo[k].min(uv[k]);
                hi[k] = hi[k].max(uv[k]);
            }
        }
    };
    for &(a, b) in &BOX_EDGES {
        let (pa, pb) = (corners[a], corners[b]);
        let (wa, wb) = (homogeneous_depth(p, pa), homogeneous_depth(p, pb));
        if wa >= NEAR_PLANE {
            add(pa);
        }
        if wb >= NEAR_PLANE {
            add(pb);
        }
        if (wa >= NEAR_PLANE) != (wb >= NEAR_PLANE) {
            // w is affine along the edge, so the crossing is exact.
            let t = (NEAR_PLANE - wa) / (wb - wa);
            add(std::array::from_fn(|k| pa[k] + t * (pb[k] - pa[k])));
        }
    }
    if lo[0] > hi[0] {
        return None;
    }
    if let Some((width, height)) = image_size {
        let max = [width as f64 - 1.0, height as f64 - 1.0];
        if hi[0] < 0.0 || hi[1] < 0.0 || lo[0] > max[0] || lo[1] > max[1] {
            return None;
        }
        for k in 0..2 {
            lo[k] = lo[k].clamp(0.0, max[k]);
            hi[k] = hi[k].clamp(0.0, max[k]);
        }
    }
    Some(BBox {
        left: lo[0] as f32,
        top: lo[1] as f32,
        right: hi[0] as f32,
        bottom: hi[1] as f32,
    })
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along u.
    pub fx: f64,
    /// Focal length along v.
    pub fy: f64,
    /// Principal point, u.
    pub cx: f64,
    /// Principal point, v.
    pub cy: f64,
}

/// The largest focal length, in pixels, a camera may declare. A real lens is far below it (a
/// 1000 mm lens on 4 um pixels is 250 000); above it the distances of a canonical-camera model
/// (scaled by the focal length, `HeadConfig::distance_scale`) stop being meaningful numbers.
pub const MAX_FOCAL_PIXELS: f64 = 1e6;

/// The largest distance, in pixels, of a principal point from the image's origin.
pub const MAX_PRINCIPAL_POINT_PIXELS: f64 = 1e6;

/// Why intrinsics cannot be a camera's.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    /// A focal length is not in (0, [`MAX_FOCAL_PIXELS`]]: 0 puts every point at infinity, a
    /// negative one mirrors the image.
    #[error("focal lengths fx = {fx:?}, fy = {fy:?} must be finite, positive and at most {MAX_FOCAL_PIXELS} pixels")]
    FocalLength {
        /// Focal length along u.
        fx: f64,
        /// Focal length along v.
        fy: f64,
    },
    /// A principal point coordinate is not finite or lies beyond
    /// [`MAX_PRINCIPAL_POINT_PIXELS`].
    #[error("principal point ({cx:?}, {cy:?}) must be finite and within {MAX_PRINCIPAL_POINT_PIXELS} pixels of the origin")]
    PrincipalPoint {
        /// Principal point, u.
        cx: f64,
        /// Principal point, v.
        cy: f64,
    },
}

impl Intrinsics {
    /// These intrinsics if they can be a camera's: focal lengths in (0,
    /// [`MAX_FOCAL_PIXELS`]], the principal point finite and within
    /// [`MAX_PRINCIPAL_POINT_PIXELS`].
    pub fn checked(self) -> Result<Intrinsics, IntrinsicsError> {
        let focal = |f: f64| f > 0.0 && f <= MAX_FOCAL_PIXELS;
        if !(focal(self.fx) && focal(self.fy)) {
            return Err(IntrinsicsError::FocalLength {
                fx: self.fx,
                fy: self.fy,
            });
        }
        let coordinate = |c: f64| c.abs() <= MAX_PRINCIPAL_POINT_PIXELS;
        if !(coordinate(self.cx) && coordinate(self.cy)) {
            return Err(IntrinsicsError::PrincipalPoint {
                cx: self.cx,
                cy: self.cy,
            });
        }
        Ok(self)
    }

    /// The intrinsics of a 3x4 projection such as `P2`. Its fourth column (P2's small stereo
    /// baseline offset, a few centimetres) is not part of them; rays from these intrinsics
    /// start at the rectified reference camera's origin, as KITTI's labels do.
    pub fn from_projection(p: &[f64; 12]) -> Intrinsics {
        Intrinsics {
            fx: p[0],
            fy: p[5],
            cx: p[2],
            cy: p[6],
        }
    }

    /// The intrinsics of the same camera after resizing its image by `sx` horizontally and
    /// `sy` vertically (new size / old size).
    pub fn scaled(&self, sx: f64, sy: f64) -> Intrinsics {
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: scale_coordinate(self.cx, sx),
            cy: scale_coordinate(self.cy, sy),
        }
    }

    /// Projects a camera-coordinate point to pixels; `None` at or behind the camera.
    pub fn project(&self, point: [f64; 3]) -> Option<[f64; 2]> {
        (point[2] > 0.0).then(|| {
            [
                self.fx * point[0] / point[2] + self.cx,
                self.fy * point[1] / point[2] + self.cy,
            ]
        })
    }
}

/// A pixel coordinate after resizing the image by `scale` (new size / old size).
pub fn scale_coordinate(u: f64, scale: f64) -> f64 {
    (u + 0.5) * scale - 0.5
}

/// A 3x4 projection for the image resized by `sx`, `sy`: rows 0 and 1 are mapped with
/// [`scale_coordinate`], so that `project(scale_projection(p), X)` is the scaled `project(p, X)`.
pub fn scale_projection(p: &[f64; 12], sx: f64, sy: f64) -> [f64; 12] {
    affine_projection(p, [sx, 0.5 * (sx - 1.0)], [sy, 0.5 * (sy - 1.0)])
}

/// A 3x4 projection for the image whose pixel `(u, v)` moves to `(a u + b, c v + d)`, given
/// `x = [a, b]` and `y = [c, d]`: row 0 becomes `a row0 + b row2`, row 1 alike.
pub fn affine_projection(p: &[f64; 12], x: [f64; 2], y: [f64; 2]) -> [f64; 12] {
    let mut q = *p;
    for j in 0..4 {
        q[j] = x[0] * p[j] + x[1] * p[8 + j];
        q[4 + j] = y[0] * p[4 + j] + y[1] * p[8 + j];
    }
    q
}

/// A pixel column after mirroring an image `width` pixels wide left to right: `width - 1 - u`,
/// so that the outer edges (-0.5 and `width - 0.5`) swap.
pub fn mirror_coordinate(u: f64, width: f64) -> f64 {
    width - 1.0 - u
}

/// A 2D box after mirroring its image (`width` pixels wide) left to right.
pub fn mirror_bbox(b: &BBox, width: f64) -> BBox {
    BBox {
        left: mirror_coordinate(b.right.into(), width) as f32,
        top: b.top,
        right: mirror_coordinate(b.left.into(), width) as f32,
        bottom: b.bottom,
    }
}

/// A point of the mirrored scene: the camera's x axis reversed.
pub fn mirror_point(point: [f64; 3]) -> [f64; 3] {
    [-point[0], point[1], point[2]]
}

/// A yaw or observation angle (KITTI's `rotation_y`, `alpha`) in the mirrored scene:
/// `pi - angle`, wrapped to `(-pi, pi]`.
pub fn mirror_angle(angle: f64) -> f64 {
    use std::f64::consts::PI;
    let a = PI - angle;
    if a > PI {
        a - 2.0 * PI
    } else {
        a
    }
}

/// The projection of the mirrored image, for points of the mirrored scene: `F p M` with `M`
/// reversing the camera's x axis ([`mirror_point`]) and `F` mapping `u` to
/// [`mirror_coordinate`]. So `project(mirror_projection(p, w), mirror_point(X))` is the mirrored
/// `project(p, X)`; the principal point moves to `width - 1 - cx`, and the stereo offset in the
/// fourth column changes sign, as for the camera on the other side.
pub fn mirror_projection(p: &[f64; 12], width: f64) -> [f64; 12] {
    let mut q = [0.0; 12];
    for j in 0..4 {
        // M negates column 0; F replaces row 0 by (width - 1) * row 2 - row 0.
        let sign = if j == 0 { -1.0 } else { 1.0 };
        q[j] = sign * ((width - 1.0) * p[8 + j] - p[j]);
        q[4 + j] = sign * p[4 + j];
        q[8 + j] = sign * p[8 + j];
    }
    q
}

/// The unit vector from the camera origin through pixel `(u, v)`: `normalize(K^-1 [u, v, 1])`.
pub fn ray_through_pixel(intrinsics: &Intrinsics, u: f64, v: f64) -> [f64; 3] {
    let d = [
        (u - intrinsics.cx) / intrinsics.fx,
        (v - intrinsics.cy) / intrinsics.fy,
        1.0,
    ];
    let n = norm(d);
    d.map(|x| x / n)
}

fn norm(p: [f64; 3]) -> f64 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

/// Which point of an object its distance is measured to (docs/method.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DistanceTo {
    /// The bottom centre, KITTI's `location`: the published definition.
    #[default]
    BottomCentre,
    /// The 3D box centre, `location - (0, h/2, 0)`.
    Centre,
}

/// Euclidean distance from the camera origin to the bottom centre `location`: the published
/// definition of an object's distance.
pub fn distance(location: [f64; 3]) -> f64 {
    norm(location)
}

/// An object's distance in metres, measured to the point that `to` names; `height` is the 3D
/// box height.
pub fn object_distance(location: [f64; 3], height: f64, to: DistanceTo) -> f64 {
    match to {
        DistanceTo::BottomCentre => distance(location),
        DistanceTo::Centre => distance(centre(location, height)),
    }
}

/// The 3D box centre of an object whose bottom centre is `location` (camera y points down).
pub fn centre(location: [f64; 3], height: f64) -> [f64; 3] {
    [location[0], location[1] - height / 2.0, location[2]]
}

/// Camera depth (z) of an object; the same for its bottom and its 3D centre.
pub fn depth(location: [f64; 3]) -> f64 {
    location[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims(h: f32, w: f32, l: f32) -> Dimensions {
        Dimensions {
            height: h,
            width: w,
            length: l,
        }
    }

    #[test]
    fn intrinsics_are_checked_against_what_a_camera_can_be() {
        let kitti = Intrinsics::from_projection(&KITTI_P2);
        assert_eq!(kitti.checked(), Ok(kitti));
        let at_limits = Intrinsics {
            fx: MAX_FOCAL_PIXELS,
            fy: f64::MIN_POSITIVE,
            cx: -MAX_PRINCIPAL_POINT_PIXELS,
            cy: MAX_PRINCIPAL_POINT_PIXELS,
        };
        assert_eq!(at_limits.checked(), Ok(at_limits));
        for bad in [
            0.0,
            -1.0,
            1e308,
            f64::NAN,
            f64::INFINITY,
            MAX_FOCAL_PIXELS * 1.0001,
        ] {
            for k in [
                Intrinsics { fx: bad, ..kitti },
                Intrinsics { fy: bad, ..kitti },
            ] {
                assert!(
                    matches!(k.checked(), Err(IntrinsicsError::FocalLength { .. })),
                    "{k:?}"
                );
            }
        }
        for bad in [f64::NAN, f64::NEG_INFINITY, 2e6, -2e6] {
            for k in [
                Intrinsics { cx: bad, ..kitti },
                Intrinsics { cy: bad, ..kitti },
            ] {
                assert!(
                    matches!(k.checked(), Err(IntrinsicsError::PrincipalPoint { .. })),
                    "{k:?}"
                );
            }
        }
        assert_eq!(
            Intrinsics { fx: 1e308, ..kitti }.checked().unwrap_err().to_string(),
            "focal lengths fx = 1e308, fy = 707.0493 must be finite, positive and at most 1000000 pixels"
        );
    }

    #[test]
    fn corners_follow_kitti_convention() {
        let c = box_corners(&dims(1.5, 2.0, 4.0), [1.0, 2.0, 10.0], 0.0);
        assert_eq!(c[0], [3.0, 2.0, 11.0]);
        assert_eq!(c[2], [-1.0, 2.0, 9.0]);
        assert_eq!(c[4], [3.0, 0.5, 11.0]);
        // A quarter turn maps the length onto -z: the corner at +l/2 along x goes to -z.
        let r = box_corners(
            &dims(1.5, 2.0, 4.0),
            [0.0, 0.0, 10.0],
            std::f64::consts::FRAC_PI_2,
        );
        assert!(
            (r[0][0] - 1.0).abs() < 1e-12 && (r[0][2] - 8.0).abs() < 1e-12,
            "{:?}",
            r[0]
        );
    }

    #[test]
    fn projection_inverts_the_ray() {
        let k = Intrinsics::from_projection(&KITTI_P2);
        let p = [2.0, 1.0, 20.0];
        let uv = k.project(p).unwrap();
        let r = ray_through_pixel(&k, uv[0], uv[1]);
        let n = distance(p);
        for i in 0..3 {
            assert!((r[i] * n - p[i]).abs() < 1e-9);
        }
        assert_eq!(project(&KITTI_P2, [0.0, 0.0, -1.0]), None);
        assert_eq!(project(&KITTI_P2, [0.0, 0.0, -0.004981016]), None);
    }

    #[test]
    fn scaled_projection_agrees_with_scaled_coordinates() {
        let (sx, sy) = (416.0 / 1242.0, 128.0 / 375.0);
        let q = scale_projection(&KITTI_P2, sx, sy);
        let x = [3.0, 1.2, 17.0];
        let a = project(&KITTI_P2, x).unwrap();
        let b = project(&q, x).unwrap();
        assert!((scale_coordinate(a[0], sx) - b[0]).abs() < 1e-9);
        assert!((scale_coordinate(a[1], sy) - b[1]).abs() < 1e-9);
        let k = Intrinsics::from_projection(&KITTI_P2).scaled(sx, sy);
        assert_eq!(k, Intrinsics::from_projection(&q));
        // The image's outer edge maps onto the outer edge.
        assert!((scale_coordinate(1241.5, sx) - 415.5).abs() < 1e-9);
    }

    #[test]
    fn box_partly_behind_camera_is_clipped_not_garbage() {
        // A car beside the camera, half behind it: its visible part reaches the left border.
        let c = box_corners(&dims(1.5, 1.8, 4.0), [-2.5, 1.6, 0.5], 0.0);
        let b = projected_bbox(&KITTI_P2, &c, Some((1242, 375))).unwrap();
        assert_eq!(b.left, 0.0);
        assert!(b.right < 604.0 && b.right > 0.0, "{b:?}");
        let behind = box_corners(&dims(1.5, 1.8, 4.0), [0.0, 1.6, -10.0], 0.0);
        assert_eq!(projected_bbox(&KITTI_P2, &behind, None), None);
        let outside = box_corners(&dims(1.5, 1.8, 4.0), [-80.0, 1.6, 10.0], 0.0);
        assert_eq!(projected_bbox(&KITTI_P2, &outside, Some((1242, 375))), None);
    }

    #[test]
    fn mirrored_scene_projects_to_the_mirrored_box() {
        let width = 1242.0;
        let q = mirror_projection(&KITTI_P2, width);
        let k = Intrinsics::from_projection(&q);
        assert!((k.cx - (width - 1.0 - KITTI_P2[2])).abs() < 1e-12 && k.fx == KITTI_P2[0]);
        for (loc, yaw) in [
            ([3.0, 1.6, 12.0], 0.4),
            ([-6.0, 1.7, 25.0], -2.9),
            ([0.5, 1.5, 7.0], 3.1),
        ] {
            let d = dims(1.5, 1.7, 4.2);
            let b = projected_bbox(&KITTI_P2, &box_corners(&d, loc, yaw), None).unwrap();
            let mirrored = box_corners(&d, mirror_point(loc), mirror_angle(yaw));
            let m = projected_bbox(&q, &mirrored, None).unwrap();
            let expected = mirror_bbox(&b, width);
            for (x, y) in [
                (m.left, expected.left),
                (m.right, expected.right),
                (m.top, b.top),
                (m.bottom, b.bottom),
            ] {
                assert!((x - y).abs() < 1e-3, "{m:?} {expected:?}");
            }
            assert!((distance(mirror_point(loc)) - distance(loc)).abs() < 1e-12);
        }
        assert!((mirror_angle(mirror_angle(0.7)) - 0.7).abs() < 1e-12);
        assert!(
            (mirror_angle(-3.0) - (std::f64::consts::PI + 3.0 - 2.0 * std::f64::consts::PI)).abs()
                < 1e-12
        );
    }

    #[test]
    fn distance_options() {
        let loc = [3.0, 1.6, 4.0];
        assert!((object_distance(loc, 1.5, DistanceTo::BottomCentre) - 5.2498).abs() < 1e-4);
        let c = object_distance(loc, 3.2, DistanceTo::Centre);
        assert!((c - 5.0).abs() < 1e-12);
        assert_eq!(depth(loc), 4.0);
    }
}
