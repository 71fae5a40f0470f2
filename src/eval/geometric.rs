//! The geometric baselines of docs/method.md §6, from a ground-truth 2D box and no learning:
//! inverse perspective mapping of the box's bottom edge onto a flat ground, and pinhole
//! projection of the class's mean 3D height.

use crate::boxes::BBox;
use crate::camera::{Intrinsics, Mount};

/// The geometric baselines, by the names evaluation reports use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum GeometricBaseline {
    /// Inverse perspective mapping: the bottom edge on a flat ground, from the camera's mount.
    InversePerspective,
    /// Pinhole projection of the class's mean height: `z = f_y H / h_px`.
    Pinhole,
}

impl GeometricBaseline {
    /// Both baselines.
    pub const ALL: [GeometricBaseline; 2] = [
        GeometricBaseline::InversePerspective,
        GeometricBaseline::Pinhole,
    ];

    /// The key in reports (`ipm`, `pinhole`).
    pub fn key(self) -> &'static str {
        match self {
            GeometricBaseline::InversePerspective => "ipm",
            GeometricBaseline::Pinhole => "pinhole",
        }
    }

    /// The row label of tables.
    pub fn label(self) -> &'static str {
        match self {
            GeometricBaseline::InversePerspective => "IPM (true box)",
            GeometricBaseline::Pinhole => "pinhole (true box)",
        }
    }

    /// The estimated 3D centre (camera coordinates, y down) of an object of mean 3D height
    /// `class_height` whose box, in the pixel coordinates of `camera`, is `bbox`, for a camera
    /// on `mount` over a flat ground (IPM; the pinhole baseline needs no mount). `None` where
    /// the geometry has no answer: a bottom edge at or above the horizon (IPM) or a box without
    /// height (pinhole).
    pub fn centre(
        self,
        camera: &Intrinsics,
        bbox: &BBox,
        mount: &Mount,
        class_height: f64,
    ) -> Option<[f64; 3]> {
        let u = (bbox.left as f64 + bbox.right as f64) / 2.0;
        match self {
            GeometricBaseline::InversePerspective => {
                // The ray through the bottom centre, in a level frame (y down, z ahead): the
                // camera looks down by the pitch.
                let ray = [
                    (u - camera.cx) / camera.fx,
                    (bbox.bottom as f64 - camera.cy) / camera.fy,
                    1.0,
                ];
                let (sin, cos) = mount.pitch.sin_cos();
                let level = [ray[0], ray[1] * cos + sin, cos - ray[1] * sin];
                (level[1] > 0.0).then_some(())?;
                // Where it meets the ground, and the centre half the class height above it,
                // turned back into the camera's frame.
                let t = mount.height / level[1];
                let centre = [
                    t * level[0],
                    mount.height - class_height / 2.0,
                    t * level[2],
                ];
                Some([
                    centre[0],
                    centre[1] * cos - centre[2] * sin,
                    centre[1] * sin + centre[2] * cos,
                ])
            }
            GeometricBaseline::Pinhole => {
                let height_px = (bbox.bottom - bbox.top) as f64;
                let depth = (height_px > 0.0).then(|| camera.fy * class_height / height_px)?;
                let v = (bbox.top as f64 + bbox.bottom as f64) / 2.0;
                Some([
                    (u - camera.cx) * depth / camera.fx,
                    (v - camera.cy) * depth / camera.fy,
                    depth,
                ])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Intrinsics {
        Intrinsics {
            fx: 700.0,
            fy: 710.0,
            cx: 600.0,
            cy: 180.0,
        }
    }

    /// The box of a 1.5 m tall, 1.6 m wide car whose bottom centre stands on the ground
    /// 1.65 m below the camera, `x` across and `z` ahead.
    fn box_of(x: f64, z: f64) -> BBox {
        let k = camera();
        let u = |x: f64| (k.fx * x / z + k.cx) as f32;
        let v = |y: f64| (k.fy * y / z + k.cy) as f32;
        BBox {
            left: u(x - 0.8),
            right: u(x + 0.8),
            top: v(1.65 - 1.5),
            bottom: v(1.65),
        }
    }

    #[test]
    fn both_recover_a_car_on_flat_ground() {
        for (x, z) in [(-3.0, 8.0), (2.0, 25.0), (5.0, 60.0)] {
            for baseline in GeometricBaseline::ALL {
                let c = baseline
                    .centre(&camera(), &box_of(x, z), &Mount::KITTI, 1.5)
                    .unwrap();
                let want = [x, 1.65 - 0.75, z];
                for i in 0..3 {
                    assert!(
                        (c[i] - want[i]).abs() < 1e-3 * z,
                        "{baseline:?} {c:?} {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn pinhole_scales_with_the_assumed_height_and_ipm_with_the_camera_height() {
        let b = box_of(0.0, 20.0);
        let k = camera();
        let p = GeometricBaseline::Pinhole
            .centre(&k, &b, &Mount::KITTI, 3.0)
            .unwrap();
        assert!((p[2] - 40.0).abs() < 0.05, "{p:?}");
        let i = GeometricBaseline::InversePerspective
            .centre(
                &k,
                &b,
                &Mount {
                    height: 3.3,
                    pitch: 0.0,
                },
                1.5,
            )
            .unwrap();
        assert!((i[2] - 40.0).abs() < 0.05, "{i:?}");
    }

    #[test]
    fn ipm_recovers_a_car_seen_by_a_pitched_camera() {
        // A level-frame car on the ground 2.2 m below a camera looking down 4 degrees: its
        // points in the camera's frame, and the box of its bottom centre's row.
        let mount = Mount {
            height: 2.2,
            pitch: 4f64.to_radians(),
        };
        let (sin, cos) = mount.pitch.sin_cos();
        let to_camera = |p: [f64; 3]| [p[0], p[1] * cos - p[2] * sin, p[1] * sin + p[2] * cos];
        let k = camera();
        for (x, z) in [(-3.0, 8.0), (2.0, 25.0), (5.0, 60.0)] {
            let bottom = to_camera([x, mount.height, z]);
            let pixel = k.project(bottom).unwrap();
            let b = BBox {
                left: pixel[0] as f32 - 10.0,
                right: pixel[0] as f32 + 10.0,
                top: pixel[1] as f32 - 20.0,
                bottom: pixel[1] as f32,
            };
            let c = GeometricBaseline::InversePerspective
                .centre(&k, &b, &mount, 1.5)
                .unwrap();
            let want = to_camera([x, mount.height - 0.75, z]);
            for i in 0..3 {
                assert!((c[i] - want[i]).abs() < 1e-3 * z, "{c:?} {want:?}");
            }
            // Assuming the camera level puts it elsewhere.
            let level = GeometricBaseline::InversePerspective.centre(
                &k,
                &b,
                &Mount {
                    pitch: 0.0,
                    ..mount
                },
                1.5,
            );
            assert!(
                level.is_none_or(|l| (l[2] - want[2]).abs() > 0.05 * z),
                "{level:?}"
            );
        }
    }

    #[test]
    fn no_answer_above_the_horizon_or_without_height() {
        let k = camera();
        let mut b = box_of(0.0, 20.0);
        b.bottom = k.cy as f32 - 1.0;
        assert_eq!(
            GeometricBaseline::InversePerspective.centre(&k, &b, &Mount::KITTI, 1.5),
            None
        );
        b.top = b.bottom;
        assert_eq!(
            GeometricBaseline::Pinhole.centre(&k, &b, &Mount::KITTI, 1.5),
            None
        );
    }
}
