//! The synthetic camera: the calibration of a real KITTI frame, scaled to the output size.

use crate::camera::Mount;
use crate::camera::{scale_projection, KITTI_P2};
use crate::data::kitti::Calib;
use crate::rng::Rng;

/// Width of the KITTI frames whose calibration is embedded.
pub const KITTI_WIDTH: u32 = 1242;
/// Height of the KITTI frames whose calibration is embedded.
pub const KITTI_HEIGHT: u32 = 375;

/// A projection matrix of KITTI frame 000000's rectified cameras: the intrinsics they share
/// (fx = fy, cx, cy) with `t` as the last column (the camera's offset from the reference
/// camera, through the intrinsics).
const fn kitti_rectified_projection(t: [f64; 3]) -> [f64; 12] {
    const F: f64 = 7.070493e+02;
    const CX: f64 = 6.040814e+02;
    const CY: f64 = 1.805066e+02;
    [F, 0.0, CX, t[0], 0.0, F, CY, t[1], 0.0, 0.0, 1.0, t[2]]
}

/// `training/calib/000000.txt` of KITTI, verbatim: the synthetic camera is that camera.
const KITTI_CALIB: Calib = Calib {
    p: [
        kitti_rectified_projection([0.0, 0.0, 0.0]),
        kitti_rectified_projection([-3.797842e+02, 0.0, 0.0]),
        KITTI_P2,
        kitti_rectified_projection([-3.341081e+02, 2.330660e+00, 3.201153e-03]),
    ],
    r0_rect: [
        9.999128e-01,
        1.009263e-02,
        -8.511932e-03,
        -1.012729e-02,
        9.999406e-01,
        -4.037671e-03,
        8.470675e-03,
        4.123522e-03,
        9.999556e-01,
    ],
    tr_velo_to_cam: [
        6.927964e-03,
        -9.999722e-01,
        -2.757829e-03,
        -2.457729e-02,
        -1.162982e-03,
        2.749836e-03,
        -9.999955e-01,
        -6.127237e-02,
        9.999753e-01,
        6.931141e-03,
        -1.143899e-03,
        -3.321029e-01,
    ],
    tr_imu_to_velo: [
        9.999976e-01,
        7.553071e-04,
        -2.035826e-03,
        -8.086759e-01,
        -7.854027e-04,
        9.998898e-01,
        -1.482298e-02,
        3.195559e-01,
        2.024406e-03,
        1.482454e-02,
        9.998881e-01,
        -7.997231e-01,
    ],
    mount: None,
};

/// The calibration of a synthetic frame of `width x height` pixels: KITTI frame 000000's,
/// with every projection rescaled from 1242x375 (the field of view is kept, as when a KITTI
/// image is resized).
pub fn calib(width: u32, height: u32) -> Calib {
    FrameCamera::kitti(width, height).calib()
}

/// The camera a synthetic frame is taken with: KITTI's, rescaled to the frame's size, with its
/// focal lengths scaled by `focal_scale` about the same principal point (a longer or shorter
/// lens on the same sensor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameCamera {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Focal lengths relative to KITTI's at this frame size.
    pub focal_scale: f64,
    /// Where each frame's camera is mounted.
    pub mount: MountRange,
}

impl FrameCamera {
    /// KITTI's camera at `width x height`.
    pub fn kitti(width: u32, height: u32) -> FrameCamera {
        FrameCamera {
            width,
            height,
            focal_scale: 1.0,
            mount: MountRange::KITTI,
        }
    }

    /// The calibration: every projection rescaled from 1242x375, then its focal lengths (and
    /// the baseline terms they multiply) scaled by `focal_scale`.
    pub fn calib(&self) -> Calib {
        let sx = self.width as f64 / KITTI_WIDTH as f64;
        let sy = self.height as f64 / KITTI_HEIGHT as f64;
        let mut c = KITTI_CALIB;
        for p in &mut c.p {
            *p = scale_projection(p, sx, sy);
            if self.focal_scale != 1.0 {
                *p = scale_focal(p, self.focal_scale);
            }
        }
        c
    }
}

/// The ranges each frame's camera mount is drawn from, uniformly; a range of one value draws
/// nothing, so that frames of KITTI's mount are those of datasets written before mounts could
/// change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MountRange {
    /// Heights over the road, metres, lowest first.
    pub height: [f64; 2],
    /// Pitches beyond each frame's jitter, radians, lowest first (positive: looking down).
    pub pitch: [f64; 2],
}

/// The heights a camera may be mounted at, metres: from a small robot's to a lorry's cab.
pub const MOUNT_HEIGHTS: std::ops::RangeInclusive<f64> = 0.3..=4.0;

/// The largest pitch a camera may be mounted at, radians each way (10 degrees).
pub const MAX_MOUNT_PITCH: f64 = 10.0 * std::f64::consts::PI / 180.0;

impl MountRange {
    /// KITTI's mount, 1.65 m and level, for every frame.
    pub const KITTI: MountRange = MountRange {
        height: [Mount::KITTI.height; 2],
        pitch: [Mount::KITTI.pitch; 2],
    };

    /// Whether every frame gets KITTI's mount.
    pub fn is_kitti(&self) -> bool {
        *self == MountRange::KITTI
    }

    /// One frame's mount.
    pub fn sample(&self, rng: &mut Rng) -> Mount {
        let draw =
            |[lo, hi]: [f64; 2], rng: &mut Rng| if lo == hi { lo } else { rng.range(lo, hi) };
        Mount {
            height: draw(self.height, rng),
            pitch: draw(self.pitch, rng),
        }
    }

    /// Why the ranges cannot be rendered, if they cannot.
    pub fn problem(&self) -> Option<String> {
        let ordered = |[lo, hi]: [f64; 2]| lo.is_finite() && hi.is_finite() && lo <= hi;
        if !ordered(self.height)
            || !MOUNT_HEIGHTS.contains(&self.height[0])
            || !MOUNT_HEIGHTS.contains(&self.height[1])
        {
            return Some(format!(
                "camera heights {:?} m: expected MIN <= MAX, each in {}..={} m",
                self.height,
                MOUNT_HEIGHTS.start(),
                MOUNT_HEIGHTS.end()
            ));
        }
        if !ordered(self.pitch) || self.pitch.iter().any(|p| p.abs() > MAX_MOUNT_PITCH) {
            return Some(format!(
                "camera pitches {:?} degrees: expected MIN <= MAX, each within +-{:.0} degrees",
                self.pitch.map(f64::to_degrees),
                MAX_MOUNT_PITCH.to_degrees()
            ));
        }
        None
    }
}

/// Projection `p` with its focal lengths scaled by `s` about its principal point: rows u and
/// v become `s * row + (1 - s) * c * row_w`, which scales `fx`, `fy` and their baseline terms
/// and keeps `cx`, `cy`.
fn scale_focal(p: &[f64; 12], s: f64) -> [f64; 12] {
    let (cx, cy) = (p[2] / p[10].max(1e-12), p[6] / p[10].max(1e-12));
    let mut q = *p;
    for k in 0..4 {
        q[k] = s * p[k] + (1.0 - s) * cx * p[8 + k];
        q[4 + k] = s * p[4 + k] + (1.0 - s) * cy * p[8 + k];
    }
    q
}

/// The camera that renders `image_2`: projection `P2` from the rectified reference frame (the
/// frame of the labels) and its inverse for casting rays.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// `P2`, 3x4 row-major.
    pub p2: [f64; 12],
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Inverse of P2's left 3x3 block, row-major.
    m_inv: [f64; 9],
    /// Optical centre of camera 2 in the reference frame: P2's fourth column is a baseline of
    /// about 6 cm, which rays must start from for the background to match the projection.
    centre: [f64; 3],
}

impl Camera {
    /// The camera of `calib`'s `P2` for an image of `width x height`.
    pub fn new(calib: &Calib, width: u32, height: u32) -> Camera {
        let p = calib.p2();
        let m = [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]];
        let m_inv = invert3(&m);
        let t = [p[3], p[7], p[11]];
        let centre = std::array::from_fn(|i| -(0..3).map(|j| m_inv[3 * i + j] * t[j]).sum::<f64>());
        Camera {
            p2: *p,
            width,
            height,
            m_inv,
            centre,
        }
    }

    /// The optical centre, where every ray starts.
    pub fn centre(&self) -> [f64; 3] {
        self.centre
    }

    /// The direction (not normalised, z component 1 for P2's form) of the ray through pixel
    /// coordinates `(u, v)`: every point `centre + s * ray(u, v)` with `s > 0` projects there.
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        let m = &self.m_inv;
        std::array::from_fn(|i| m[3 * i] * u + m[3 * i + 1] * v + m[3 * i + 2])
    }
}

/// The inverse of a row-major 3x3 matrix by its adjugate; `m` must be invertible (a
/// projection's left block is).
fn invert3(m: &[f64; 9]) -> [f64; 9] {
    let c = |r: usize, k: usize| m[3 * r + k];
    let cof = [
        c(1, 1) * c(2, 2) - c(1, 2) * c(2, 1),
        c(1, 2) * c(2, 0) - c(1, 0) * c(2, 2),
        c(1, 0) * c(2, 1) - c(1, 1) * c(2, 0),
        c(0, 2) * c(2, 1) - c(0, 1) * c(2, 2),
        c(0, 0) * c(2, 2) - c(0, 2) * c(2, 0),
        c(0, 1) * c(2, 0) - c(0, 0) * c(2, 1),
        c(0, 1) * c(1, 2) - c(0, 2) * c(1, 1),
        c(0, 2) * c(1, 0) - c(0, 0) * c(1, 2),
        c(0, 0) * c(1, 1) - c(0, 1) * c(1, 0),
    ];
    let det = c(0, 0) * cof[0] + c(0, 1) * cof[1] + c(0, 2) * cof[2];
    // The adjugate is the transposed cofactor matrix.
    std::array::from_fn(|i| cof[3 * (i % 3) + i / 3] / det)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::project;

    #[test]
    fn rays_project_back_onto_their_pixel() {
        for (w, h) in [(1242, 375), (621, 188), (416, 128)] {
            let cam = Camera::new(&calib(w, h), w, h);
            for (u, v) in [
                (0.0, 0.0),
                (300.5, 120.25),
                (w as f64 - 1.0, h as f64 - 1.0),
            ] {
                let r = cam.ray(u, v);
                for s in [2.0, 40.0] {
                    let c = cam.centre();
                    let x = [c[0] + s * r[0], c[1] + s * r[1], c[2] + s * r[2]];
                    let uv = project(&cam.p2, x).unwrap();
                    assert!(
                        (uv[0] - u).abs() < 1e-9 && (uv[1] - v).abs() < 1e-9,
                        "{uv:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn full_size_calib_is_kittis_and_centre_is_the_stereo_offset() {
        assert_eq!(calib(1242, 375), KITTI_CALIB);
        let cam = Camera::new(&calib(1242, 375), 1242, 375);
        // Camera 2 sits about 6 cm left of the reference camera (P2[3] / fx).
        assert!(
            (cam.centre()[0] + 0.0605).abs() < 1e-3,
            "{:?}",
            cam.centre()
        );
        let p2 = KITTI_CALIB.p2();
        assert_eq!(p2[5] / 375.0, crate::camera::KITTI_FOCAL_PER_HEIGHT);
        // The other cameras' projections share camera 2's intrinsics.
        assert_eq!(kitti_rectified_projection([p2[3], p2[7], p2[11]]), KITTI_P2);
    }

    /// A longer lens on the same sensor: a point's offset from the principal point grows by
    /// the focal scale, and the principal point stays.
    #[test]
    fn focal_scale_magnifies_about_the_principal_point() {
        let plain = Camera::new(&calib(640, 192), 640, 192);
        let camera = FrameCamera {
            width: 640,
            height: 192,
            focal_scale: 2.0,
            mount: MountRange::KITTI,
        };
        let long = Camera::new(&camera.calib(), 640, 192);
        let project = |p: &[f64; 12], x: [f64; 3]| {
            let w = p[8] * x[0] + p[9] * x[1] + p[10] * x[2] + p[11];
            [
                (p[0] * x[0] + p[1] * x[1] + p[2] * x[2] + p[3]) / w,
                (p[4] * x[0] + p[5] * x[1] + p[6] * x[2] + p[7]) / w,
            ]
        };
        // The principal point: where the optical axis' far points project.
        let centre = [plain.p2[2] / plain.p2[10], plain.p2[6] / plain.p2[10]];
        for x in [[2.0, 1.0, 15.0], [-5.0, 1.6, 40.0], [0.3, -0.5, 7.0]] {
            let (a, b) = (project(&plain.p2, x), project(&long.p2, x));
            for k in 0..2 {
                let grown = 2.0 * (a[k] - centre[k]) + centre[k];
                assert!(
                    (b[k] - grown).abs() < 1e-6 * (1.0 + grown.abs()),
                    "{x:?}: {a:?} {b:?}"
                );
            }
        }
        assert_eq!(FrameCamera::kitti(640, 192).calib(), calib(640, 192));
    }
}
