//! A synthetic KITTI-like scene generator: frames whose monocular distance cues are KITTI's,
//! with labels measured on the render rather than approximated.

pub mod camera;
pub mod car;
pub mod kitti_stats;
pub mod mesh;
pub mod raster;
pub mod shading;
