//! KITTI 3D object labels and calibration (METHOD.md §8).

/// One line of a KITTI `label_2` file: 15 fields, plus a 16th (score) in result files.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Field 1, `type`: `Car`, `Van`, `Truck`, `Pedestrian`, `Person_sitting`, `Cyclist`,
    /// `Tram`, `Misc` or `DontCare`.
    pub class: String,
    /// Field 2: fraction of the object outside the image, 0..1 (-1 for DontCare).
    pub truncated: f32,
    /// Field 3: 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (-1 for DontCare).
    pub occluded: i32,
    /// Field 4: observation angle in radians, -pi..pi.
    pub alpha: f32,
    /// Fields 5-8: 2D box in pixels of the left colour image.
    pub bbox: BBox,
    /// Fields 9-11: height, width, length in metres.
    pub dimensions: Dimensions,
    /// Fields 12-14: bottom centre of the 3D box in rectified camera coordinates, metres.
    pub location: [f32; 3],
    /// Field 15: rotation around the camera's y axis, -pi..pi.
    pub rotation_y: f32,
    /// Field 16, only in result files: detection confidence.
    pub score: Option<f32>,
}

/// A 2D box in pixels, `left <= right`, `top <= bottom`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BBox {
    pub left: f32,
    pub top: f32,
    pub right: f32,
    pub bottom: f32,
}

/// 3D box size in metres, in KITTI's field order (height, width, length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dimensions {
    pub height: f32,
    pub width: f32,
    pub length: f32,
}

/// A KITTI `calib/NNNNNN.txt` file. Matrices are row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// `P0`..`P3`: 3x4 projection matrices of the four cameras after rectification; `P2` is the
    /// left colour camera of `image_2`.
    pub p: [[f64; 12]; 4],
    /// `R0_rect`: 3x3 rectifying rotation of the reference camera.
    pub r0_rect: [f64; 9],
    /// `Tr_velo_to_cam`: 3x4 rigid transform from the Velodyne to the reference camera.
    pub tr_velo_to_cam: [f64; 12],
    /// `Tr_imu_to_velo`: 3x4 rigid transform from the IMU to the Velodyne.
    pub tr_imu_to_velo: [f64; 12],
}
