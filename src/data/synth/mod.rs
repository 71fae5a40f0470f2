//! A synthetic KITTI-like scene generator: frames whose monocular distance cues are KITTI's,
//! with labels measured on the render rather than approximated.
//!
//! The camera is a real KITTI camera (the calibration of frame 000000, rescaled to the output
//! size, optionally of another focal length) 1.65 m over a flat road (or mounted at another
//! height and pitch, [`camera::MountRange`]), with small pitch, roll and heading jitter. A frame shows a
//! sky gradient, a road with lane markings, parking strips and pavements, ground texture, and
//! unlabelled clutter (buildings, lamp posts, trees), under sunny to overcast light. Cars are
//! shaded meshes (body, cabin, windows, wheels, lamps) whose sizes, yaws and distances follow
//! the statistics of KITTI's `Car` labels ([`kitti_stats`]), driving in lanes or parked.
//! Occlusion is resolved by a depth buffer; each label's 2D box, truncation and occlusion
//! level are measured on the rendered object-id buffer (thresholds:
//! [`MIN_BOX_HEIGHT`], [`MIN_VISIBLE_FRACTION`], [`OCCLUSION_LEVELS`]).
//!
//! Every frame is a function of `(seed, index, width, height)` alone, so a dataset is the same
//! whatever the number of threads that wrote it.

mod background;
pub mod camera;
pub mod car;
mod clutter;
mod detail;
pub mod kitti_stats;
pub mod mesh;
pub mod raster;
mod render;
pub mod scene;
pub mod shading;
mod shadow;

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::data::kitti::{write_calib, write_labels, Calib, DataError};
use crate::data::sensor::{self, SensorEffects};
use crate::rng::Rng;
use crate::Threads;

pub use camera::FrameCamera;
pub use detail::SceneDetail;
pub use render::{Render, MIN_BOX_HEIGHT, MIN_VISIBLE_FRACTION, OCCLUSION_LEVELS};
pub use scene::Layout;

/// Smallest frame side accepted, pixels: below it a car is a handful of pixels at any
/// distance.
pub const MIN_SIDE: u32 = 32;

/// Largest frame side accepted, pixels (4x KITTI's width).
pub const MAX_SIDE: u32 = 4968;

/// What went wrong while writing a synthetic dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    /// The requested dataset cannot be generated.
    #[error("invalid synthetic dataset: {0}")]
    Invalid(String),
    /// A directory or list file could not be written.
    #[error("{path}: {error}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        error: std::io::Error,
    },
    /// An image could not be encoded or written.
    #[error("{path}: {error}")]
    Image {
        /// The PNG file.
        path: PathBuf,
        /// The cause.
        error: image::ImageError,
    },
    /// A label or calib file could not be written.
    #[error(transparent)]
    Data(#[from] DataError),
}

/// One generated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The frame's calibration (the same for every frame of a size).
    pub calib: Calib,
    /// The sampled scene: camera pose, road and cars.
    pub layout: Layout,
    /// The image, id buffer and labels.
    pub render: Render,
}

impl SynthFrame {
    /// The image as an `image` crate buffer.
    pub fn image(&self) -> image::RgbImage {
        image::RgbImage::from_raw(self.width, self.height, self.render.rgb.clone())
            .expect("the renderer writes width * height * 3 bytes")
    }
}

/// The independent random streams of frame `index`: `[layout, appearance, sensor, detail,
/// mount]`. The layout stream (with the mount's) alone decides the cars, so that
/// [`sample_layout`] needs no rendering; the sensor's, the scene details' and the mount's
/// come after, so that the first two are those of datasets written without them.
fn frame_streams(seed: u64, index: u64) -> [Rng; 5] {
    // Mixed twice: SplitMix64 seeds that differ by its increment would give shifted copies
    // of one stream.
    let mut r = Rng::new(Rng::new(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64());
    [r.fork(), r.fork(), r.fork(), r.fork(), r.fork()]
}

/// The focal scales a frame may be taken with: a field of view from a quarter of KITTI's
/// (a telephoto lens) to four times its tangent (a wide angle).
pub const FOCAL_SCALES: std::ops::RangeInclusive<f64> = 0.25..=4.0;

/// Checks that a frame size and camera can be rendered.
fn check_camera(camera: &FrameCamera) -> Result<(), SynthError> {
    let (width, height) = (camera.width, camera.height);
    let ok = |s: u32| (MIN_SIDE..=MAX_SIDE).contains(&s);
    if !(ok(width) && ok(height)) {
        return Err(SynthError::Invalid(format!(
            "frame size {width}x{height}: each side must be {MIN_SIDE}..={MAX_SIDE} pixels"
        )));
    }
    if let Some(problem) = camera.mount.problem() {
        return Err(SynthError::Invalid(problem));
    }
    if !FOCAL_SCALES.contains(&camera.focal_scale) {
        return Err(SynthError::Invalid(format!(
            "focal scale {}: must be in {}..={}",
            camera.focal_scale,
            FOCAL_SCALES.start(),
            FOCAL_SCALES.end()
        )));
    }
    Ok(())
}

/// The layout of frame `index` of the dataset of `seed` taken with `camera`, without rendering
/// it: the same cars that [`generate_frame`] renders (some of which the render may turn into
/// `DontCare` regions or leave out when wholly hidden).
pub fn sample_layout(seed: u64, index: u64, camera: &FrameCamera) -> Result<Layout, SynthError> {
    check_camera(camera)?;
    let [mut layout_rng, _, _, _, mut mount_rng] = frame_streams(seed, index);
    let calib = camera.calib();
    Ok(scene::sample_layout(
        &mut layout_rng,
        calib.p2(),
        camera.width,
        camera.height,
        camera.mount.sample(&mut mount_rng),
    ))
}

/// Generates frame `index` of the dataset of `seed` taken with `camera`, with the scene
/// details `detail` (none: the frame of a dataset written without them).
pub fn generate_frame(
    seed: u64,
    index: u64,
    camera: &FrameCamera,
    detail: &SceneDetail,
) -> Result<SynthFrame, SynthError> {
    check_camera(camera)?;
    let (width, height) = (camera.width, camera.height);
    let [mut layout_rng, mut look, _, mut detail_rng, mut mount_rng] = frame_streams(seed, index);
    let calib = camera.calib();
    let cam = camera::Camera::new(&calib, width, height);
    let mount = camera.mount.sample(&mut mount_rng);
    let layout = scene::sample_layout(&mut layout_rng, &cam.p2, width, height, mount);
    let up = layout.pose.rotate([0.0, -1.0, 0.0]);
    let lighting = shading::Lighting::sample(&mut look.fork(), up);
    let ground = background::Ground::sample(&mut look.fork(), &layout.road);
    let footprints: Vec<_> = layout.cars.iter().map(scene::footprint).collect();
    let mut clutter = clutter::sample(&mut look.fork(), &layout.road, &layout.pose, &footprints);
    if detail.boundaries {
        let (road, pose) = (&layout.road, &layout.pose);
        clutter.extend(clutter::sample_boundaries(
            &mut detail_rng.fork(),
            road,
            pose,
            &footprints,
        ));
    }
    let shadows = if detail.shadows {
        let cars: Vec<mesh::Mesh> = layout.cars.iter().map(car::Car::mesh).collect();
        let casting: Vec<&mesh::Mesh> = clutter.iter().chain(&cars).collect();
        shadow::Shadows::new(&casting, &layout.cars, &layout.pose, &lighting)
    } else {
        shadow::Shadows::default()
    };
    let bg = background::paint(
        &cam,
        &layout.pose,
        &layout.road,
        &ground,
        &lighting,
        &shadows,
    );
    let texture = detail
        .textures
        .then(|| raster::Texture::new(&cam.p2, detail_rng.next_u64()));
    let render = render::render(
        &cam,
        &lighting,
        bg,
        texture,
        &clutter,
        &layout.cars,
        &mut look.fork(),
    );
    Ok(SynthFrame {
        width,
        height,
        calib,
        layout,
        render,
    })
}

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// Number of frames, named `000000`, `000001`, ...
    pub frames: usize,
    /// Seed of the whole dataset.
    pub seed: u64,
    /// Frame width, pixels (KITTI: 1242).
    pub width: u32,
    /// Frame height, pixels (KITTI: 375).
    pub height: u32,
    /// Focal lengths relative to KITTI's camera at this size ([`FrameCamera::focal_scale`]).
    pub focal_scale: f64,
    /// Where each frame's camera is mounted ([`FrameCamera::mount`]).
    pub mount: camera::MountRange,
    /// Share of frames listed in `ImageSets/val.txt`; the others are in `train.txt`.
    pub val_fraction: f64,
    /// The camera effects applied to each rendered frame, drawn per frame (none: the clean
    /// render).
    pub sensor: SensorEffects,
    /// The scene details drawn (none: the scenes of datasets written without them).
    pub detail: SceneDetail,
}

impl DatasetSpec {
    /// `frames` clean frames of `width` x `height` at KITTI's focal length, half of them in
    /// the validation split, seed 0: no camera effects, no scene details.
    pub fn clean(frames: usize, width: u32, height: u32) -> Self {
        DatasetSpec {
            frames,
            seed: 0,
            width,
            height,
            focal_scale: 1.0,
            mount: camera::MountRange::KITTI,
            val_fraction: 0.5,
            sensor: SensorEffects::none(),
            detail: SceneDetail::default(),
        }
    }
}

/// What a written dataset holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DatasetSummary {
    /// Frames written.
    pub frames: usize,
    /// Frames in `ImageSets/train.txt`.
    pub train: usize,
    /// Frames in `ImageSets/val.txt`.
    pub val: usize,
    /// `Car` label lines.
    pub cars: usize,
    /// `DontCare` label lines.
    pub dont_care: usize,
}

/// The train/val split of `frames` frames: `round(val_fraction * frames)` frames drawn
/// without replacement for validation, both lists sorted.
pub fn split(frames: usize, val_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..frames).collect();
    let mut rng = Rng::new(seed ^ 0x5EED_5B11_7000_0F0F);
    for i in (1..frames).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let n_val = ((val_fraction * frames as f64).round() as usize).min(frames);
    let mut val = order[..n_val].to_vec();
    let mut train = order[n_val..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    (train, val)
}

/// Writes a KITTI-layout dataset under `out`: `training/{image_2,label_2,calib}/NNNNNN.*` and
/// `ImageSets/{train,val}.txt`. Frames are generated in parallel on `threads`;
/// `progress` is called once per frame written, from any thread.
pub fn write_dataset(
    out: &Path,
    spec: &DatasetSpec,
    threads: &Threads,
    progress: &(dyn Fn() + Sync),
) -> Result<DatasetSummary, SynthError> {
    let camera = FrameCamera {
        width: spec.width,
        height: spec.height,
        focal_scale: spec.focal_scale,
        mount: spec.mount,
    };
    check_camera(&camera)?;
    if !(0.0..=1.0).contains(&spec.val_fraction) {
        return Err(SynthError::Invalid(format!(
            "val fraction {} is not in 0..=1",
            spec.val_fraction
        )));
    }
    let training = out.join("training");
    let dirs = ["image_2", "label_2", "calib"].map(|d| training.join(d));
    for dir in dirs.iter().chain([&out.join("ImageSets")]) {
        std::fs::create_dir_all(dir).map_err(|source| SynthError::Io {
            path: dir.clone(),
            error: source,
        })?;
    }
    let one = |i: usize| -> Result<(usize, usize), SynthError> {
        let frame = generate_frame(spec.seed, i as u64, &camera, &spec.detail)?;
        let name = format!("{i:06}");
        let png = dirs[0].join(format!("{name}.png"));
        if spec.sensor.any() {
            let mut image = frame.image();
            let [_, _, mut sensor_rng, _, _] = frame_streams(spec.seed, i as u64);
            sensor::apply(&mut image, &spec.sensor, &mut sensor_rng);
            write_png(&png, image.as_raw(), spec.width, spec.height)?;
        } else {
            write_png(&png, &frame.render.rgb, spec.width, spec.height)?;
        }
        write_labels(dirs[1].join(format!("{name}.txt")), &frame.render.objects)?;
        // KITTI's frames say nothing of the mount; those of other mounts say it per frame.
        let mut calib = frame.calib.clone();
        if !spec.mount.is_kitti() {
            let pose = &frame.layout.pose;
            calib.mount = Some(crate::camera::Mount {
                height: pose.height,
                pitch: pose.pitch,
            });
        }
        write_calib(dirs[2].join(format!("{name}.txt")), &calib)?;
        progress();
        let cars = frame
            .render
            .objects
            .iter()
            .filter(|o| !o.is_dont_care())
            .count();
        Ok((cars, frame.render.objects.len() - cars))
    };
    let counts: Vec<(usize, usize)> = if threads.count() == 1 {
        (0..spec.frames).map(one).collect::<Result<_, _>>()?
    } else {
        threads.install(|| {
            (0..spec.frames)
                .into_par_iter()
                .map(one)
                .collect::<Result<_, _>>()
        })?
    };
    let (train, val) = split(spec.frames, spec.val_fraction, spec.seed);
    for (list, name) in [(&train, "train.txt"), (&val, "val.txt")] {
        let path = out.join("ImageSets").join(name);
        let text: String = list.iter().map(|i| format!("{i:06}\n")).collect();
        std::fs::write(&path, text).map_err(|source| SynthError::Io {
            path,
            error: source,
        })?;
    }
    Ok(DatasetSummary {
        frames: spec.frames,
        train: train.len(),
        val: val.len(),
        cars: counts.iter().map(|c| c.0).sum(),
        dont_care: counts.iter().map(|c| c.1).sum(),
    })
}

/// Writes an RGB8 image as a PNG with fast compression (the generator's bottleneck otherwise).
pub fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), SynthError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder as _;
    let err = |source| SynthError::Image {
        path: path.to_path_buf(),
        error: source,
    };
    let file = std::fs::File::create(path).map_err(|source| SynthError::Io {
        path: path.to_path_buf(),
        error: source,
    })?;
    let encoder = PngEncoder::new_with_quality(
        std::io::BufWriter::new(file),
        CompressionType::Fast,
        FilterType::Adaptive,
    );
    encoder
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(err)
}

#[cfg(test)]
mod tests;
