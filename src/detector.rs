//! The library API for robots: load a model, hand it an RGB image and the camera, get
//! detections with distances and 3D positions back.
//!
//! ```
//! use anchordist::config::ModelConfig;
//! use anchordist::data::geometry::Intrinsics;
//! use anchordist::detector::Detector;
//! use anchordist::model::Model;
//!
//! // A robot loads a trained model with `Detector::from_file(path, threads)` or, baked into
//! // its binary, `Detector::from_bytes(include_bytes!("car.adw"), threads)`. Here: an
//! // untrained model of a shipped configuration.
//! let config = ModelConfig::from_cfg(include_str!("../configs/anchordist-mult0.125-416x128.cfg"))?;
//! let mut detector = Detector::new(Model::new(config, 0)?, 1)?;
//! let image = image::RgbImage::from_pixel(1242, 375, image::Rgb([90, 90, 90]));
//! let camera = Intrinsics { fx: 721.5, fy: 721.5, cx: 609.6, cy: 172.9 };
//! for d in detector.detect(&image, &camera)? {
//!     println!("{} {:.2}: {:.1} m at {:?}", d.class, d.score, d.distance, d.position);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::Path;

use crate::data::augment::{resize_into, InputSize};
use crate::data::geometry::Intrinsics;
use crate::data::kitti::{BBox, ObjectClass};
use crate::head::decode::decode_image;
use crate::head::position::centre_from_ray;
use crate::head::HeadConfig;
use crate::layers::Mode;
use crate::model::{Model, ModelError};
use crate::tensor::{ShapeError, Tensor};
use crate::Threads;

/// One detected object.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Detection {
    /// Class name (from the model's configuration).
    pub class: String,
    /// Objectness times class probability, in [0, 1].
    pub score: f64,
    /// 2D box in pixels of the image given to [`Detector::detect`].
    pub bbox: [f64; 4],
    /// Distance in metres, measured as the model's configuration says (`distance_to`).
    pub distance: f64,
    /// 3D centre in camera coordinates (x right, y down, z forward), metres.
    pub position: [f64; 3],
}

impl Detection {
    /// The box as KITTI's left, top, right, bottom.
    pub fn kitti_bbox(&self) -> BBox {
        BBox {
            left: self.bbox[0] as f32,
            top: self.bbox[1] as f32,
            right: self.bbox[2] as f32,
            bottom: self.bbox[3] as f32,
        }
    }
}

/// Why a detection failed.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The model is not a detector (it has no `[anchor_distance]` head).
    #[error("the model has no [anchor_distance] head: it is not a detector")]
    NotADetector,
    /// An empty image.
    #[error("the image is empty ({width}x{height})")]
    EmptyImage {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// Shapes disagree inside the network.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The model could not be loaded.
    #[error(transparent)]
    Model(#[from] Box<ModelError>),
}

/// A loaded detector with its buffers, reused from call to call.
#[derive(Debug)]
pub struct Detector {
    model: Model,
    threads: Threads,
    input: Tensor,
    /// Detections below this score are dropped.
    pub score_threshold: f64,
    /// Same-class boxes overlapping more than this are suppressed.
    pub nms_iou: f64,
}

impl Detector {
    /// A detector over a loaded model, running on `threads` threads (1: only the caller's).
    pub fn new(model: Model, threads: usize) -> Result<Self, DetectError> {
        if model.config.head.is_none() {
            return Err(DetectError::NotADetector);
        }
        let input = Tensor::zeros([
            1,
            model.config.channels,
            model.config.height,
            model.config.width,
        ]);
        Ok(Self {
            model,
            threads: Threads::new(Some(threads)),
            input,
            score_threshold: 0.5,
            nms_iou: 0.45,
        })
    }

    /// Loads a model file.
    pub fn from_file(path: &Path, threads: usize) -> Result<Self, DetectError> {
        Self::new(Model::load(path).map_err(Box::new)?, threads)
    }

    /// Loads a model from bytes (e.g. `include_bytes!`).
    pub fn from_bytes(bytes: &[u8], threads: usize) -> Result<Self, DetectError> {
        Self::new(Model::from_bytes(bytes).map_err(Box::new)?, threads)
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    fn head(&self) -> &HeadConfig {
        self.model
            .config
            .head
            .as_ref()
            .expect("checked at construction")
    }

    /// Detects objects in an RGB image taken with intrinsics `camera` (in the image's own
    /// pixels; the model's input size may differ: boxes come back in the image's pixels).
    pub fn detect(
        &mut self,
        image: &image::RgbImage,
        camera: &Intrinsics,
    ) -> Result<Vec<Detection>, DetectError> {
        let (width, height) = image.dimensions();
        if width == 0 || height == 0 {
            return Err(DetectError::EmptyImage { width, height });
        }
        let size = InputSize::new(
            self.model.config.width as u32,
            self.model.config.height as u32,
        )
        .expect("a detector's input is a multiple of 32");
        resize_into(image, size, self.input.data_mut());
        let y = self
            .model
            .network
            .forward(&self.threads, &self.input, Mode::Inference)?;
        let head = self
            .model
            .config
            .head
            .as_ref()
            .expect("checked at construction");
        let predictions = decode_image(y, head, 0, self.score_threshold, self.nms_iou);
        let (w, h) = (width as f64, height as f64);
        let head = self.head();
        Ok(predictions
            .iter()
            .map(|p| {
                let name = head.classes.get(p.class).cloned().unwrap_or_default();
                let class_height = ObjectClass::parse(&name)
                    .unwrap_or(ObjectClass::Car)
                    .mean_height();
                // Relative coordinates put 0 and 1 at the image's outer edges; pixel centres are
                // at (u + 0.5) / width.
                let (u, v) = (p.bbox.x * w - 0.5, p.bbox.y * h - 0.5);
                let bbox = [
                    (p.bbox.x - p.bbox.w / 2.0) * w - 0.5,
                    (p.bbox.y - p.bbox.h / 2.0) * h - 0.5,
                    (p.bbox.x + p.bbox.w / 2.0) * w - 0.5,
                    (p.bbox.y + p.bbox.h / 2.0) * h - 0.5,
                ];
                Detection {
                    class: name,
                    score: p.score,
                    bbox,
                    distance: p.distance,
                    position: centre_from_ray(
                        camera,
                        u,
                        v,
                        p.distance,
                        head.distance_to,
                        class_height,
                    ),
                }
            })
            .collect())
    }
}
