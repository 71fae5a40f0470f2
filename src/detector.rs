//! The library API for robots: load a model, hand it an RGB image and the camera, get
//! detections with distances and 3D positions back.
//!
//! ```
//! use anchordist::config::ModelConfig;
//! use anchordist::camera::Intrinsics;
//! use anchordist::data::resize::{ChannelOrder, PixelView};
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
//! let found = detector.detect(&image, &camera)?;
//! for d in &found {
//!     let class = found.class_name(d.class);
//!     println!("{class} {:.2}: {:.1} m at {:?}", d.score, d.distance, d.position);
//! }
//! // A camera driver's buffer (BGR rows with padding) goes in without a copy:
//! let stride = 1242 * 3 + 64;
//! let frame = vec![90u8; stride * 375];
//! let view = PixelView::new(&frame, 1242, 375, stride, ChannelOrder::Bgr)?;
//! let found = detector.detect_pixels(&view, &camera)?.len();
//! # let _ = found;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::Path;

pub mod results;

use crate::boxes::{BBox, ObjectClass};
use crate::camera::{Intrinsics, IntrinsicsError};
use crate::data::augment::InputSize;
use crate::data::kitti::Object;
use crate::data::resize::{PixelView, Resizer};
use crate::head::decode::{decode_image_into, Prediction};
use crate::head::projection::{box_in_pixels, place};
use crate::head::HeadConfig;
use crate::layers::Mode;
use crate::model::{Model, ModelError};
use crate::network::AllocationError;
use crate::tensor::{ShapeError, Tensor};
use crate::Threads;

/// One detected object.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Detection {
    /// Class index into [`Detector::classes`] (an index, not a name, so that detecting
    /// allocates nothing).
    pub class: usize,
    /// Objectness times class probability, in [0, 1].
    pub score: f64,
    /// 2D box in pixels of the image given to [`Detector::detect`].
    pub bbox: [f64; 4],
    /// Distance in metres, measured as the model's configuration says (`distance_to`); for a
    /// model whose head predicts 3D boxes (`box_3d=1`), fitted from them
    /// ([`crate::head::projection::place`]).
    pub distance: f64,
    /// The distance's standard deviation in metres, from a model whose head predicts it
    /// (`distance_uncertainty=1`); `None` otherwise.
    pub distance_sigma: Option<f64>,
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

    /// The detection as a line of a KITTI result file: the class `class_name` (Car when it is
    /// not a KITTI class), its class-mean dimensions, the location of its bottom centre, the
    /// observation angle of its position and no yaw.
    pub fn to_kitti_object(&self, class_name: &str) -> Object {
        let class = ObjectClass::parse(class_name).unwrap_or(ObjectClass::Car);
        let dims = class.mean_dimensions();
        let [x, y, z] = self.position;
        Object {
            class: class.name().to_string(),
            truncated: -1.0,
            occluded: -1,
            alpha: (-(x.atan2(z))) as f32,
            bbox: self.kitti_bbox(),
            dimensions: dims,
            location: [x as f32, (y + dims.height as f64 / 2.0) as f32, z as f32],
            rotation_y: 0.0,
            score: Some(self.score as f32),
        }
    }
}

/// Why a detection failed. Later versions may add reasons: match with a `_` arm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DetectError {
    /// The model is not a detector (it has no `[anchor_distance]` head).
    #[error("{origin}: the model has no [anchor_distance] head: it is not a detector")]
    NotADetector {
        /// The model's file (or `model` when it was given loaded).
        origin: String,
    },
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
    /// The model's input size cannot be a detector's.
    #[error("the model's input size: {0}")]
    InputSize(String),
    /// The worker threads could not be made.
    #[error(transparent)]
    Threads(#[from] crate::threads::ThreadsError),
    /// The buffers of an inference could not be allocated.
    #[error(transparent)]
    Memory(#[from] AllocationError),
    /// The camera's intrinsics cannot be a camera's ([`Intrinsics::checked`]).
    #[error("camera: {0}")]
    Camera(#[from] IntrinsicsError),
}

impl From<crate::network::ForwardError> for DetectError {
    fn from(e: crate::network::ForwardError) -> Self {
        match e {
            crate::network::ForwardError::Shape(e) => Self::Shape(e),
            crate::network::ForwardError::Memory(e) => Self::Memory(e),
        }
    }
}

/// A loaded detector with its buffers, reused from call to call: once it has seen a frame of a
/// size, detecting another of that size allocates nothing.
#[derive(Debug)]
pub struct Detector {
    model: Model,
    threads: Threads,
    input: Tensor,
    resizer: Resizer,
    predictions: Vec<Prediction>,
    detections: Vec<Detection>,
    /// Detections below this score are dropped.
    pub score_threshold: f64,
    /// Same-class boxes overlapping more than this are suppressed.
    pub nms_iou: f64,
}

impl Detector {
    /// A detector over a loaded model, running on `threads` threads (0 or 1: only the
    /// caller's). The buffers of an inference at the model's input size are allocated here,
    /// fallibly: not enough memory is an error, not an abort in the first detection.
    pub fn new(model: Model, threads: usize) -> Result<Self, DetectError> {
        Self::with_origin(model, threads, "model")
    }

    /// [`Detector::new`], errors naming the model by `origin`.
    fn with_origin(mut model: Model, threads: usize, origin: &str) -> Result<Self, DetectError> {
        if model.config.head.is_none() {
            return Err(DetectError::NotADetector {
                origin: origin.into(),
            });
        }
        InputSize::new(model.config.width as u32, model.config.height as u32)
            .map_err(|e| DetectError::InputSize(e.to_string()))?;
        let shape = model.config.input_shape();
        let excess = model
            .config
            .network
            .inference_memory(shape)
            .ok()
            .and_then(|m| m.excess());
        if let Some(excess) = excess {
            let (w, h) = (model.config.width, model.config.height);
            return Err(DetectError::InputSize(format!("{w}x{h}: {excess}")));
        }
        let mut input = Tensor::default();
        input.try_reserve(shape).map_err(|_| AllocationError {
            what: "the network's input".into(),
            bytes: 4 * shape.iter().product::<usize>() as u64,
        })?;
        input.resize(shape);
        model.network.reserve_inference(shape)?;
        Ok(Self {
            model,
            threads: Threads::new(Some(threads))?,
            input,
            resizer: Resizer::new(),
            predictions: Vec::new(),
            detections: Vec::new(),
            score_threshold: 0.5,
            nms_iou: 0.45,
        })
    }

    /// Loads a model file.
    pub fn from_file(path: &Path, threads: usize) -> Result<Self, DetectError> {
        let origin = path.display().to_string();
        Self::with_origin(Model::load(path).map_err(Box::new)?, threads, &origin)
    }

    /// Loads a model from bytes (e.g. `include_bytes!`).
    pub fn from_bytes(bytes: &[u8], threads: usize) -> Result<Self, DetectError> {
        Self::with_origin(
            Model::from_bytes(bytes).map_err(Box::new)?,
            threads,
            "model bytes",
        )
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Runs on `threads` threads from now on (0 or 1: only the caller's); the old pool's
    /// threads end. On an error the detector keeps its threads.
    pub fn set_threads(&mut self, threads: usize) -> Result<(), crate::threads::ThreadsError> {
        self.threads = Threads::new(Some(threads))?;
        Ok(())
    }

    /// Stores the streamed Winograd weights of the layers over at least `min_channels` input
    /// channels in half precision (`None`: none, the default): faster on the deep layers of a
    /// small input, the output moved by up to about 1e-3 of its largest value (see
    /// [`crate::network::Network::use_half_weights`]). The weight copies are made anew here,
    /// fallibly, as at construction.
    pub fn use_half_weights(&mut self, min_channels: Option<usize>) -> Result<(), DetectError> {
        self.model.network.use_half_weights(min_channels);
        let shape = self.model.config.input_shape();
        self.model.network.reserve_inference(shape)?;
        Ok(())
    }

    /// The threads it runs on.
    pub fn threads(&self) -> usize {
        self.threads.count()
    }

    /// The class names, in the order of [`Detection::class`].
    pub fn classes(&self) -> &[String] {
        &self.head().classes
    }

    /// The name of class `class` (empty past the last class).
    pub fn class_name(&self, class: usize) -> &str {
        self.classes().get(class).map_or("", String::as_str)
    }

    /// Whether the model predicts a standard deviation for every distance
    /// ([`Detection::distance_sigma`]).
    pub fn predicts_distance_sigma(&self) -> bool {
        self.head().distance_uncertainty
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
    /// The detections borrow the detector until the next call.
    pub fn detect(
        &mut self,
        image: &image::RgbImage,
        camera: &Intrinsics,
    ) -> Result<Detections<'_>, DetectError> {
        self.detect_pixels(&PixelView::rgb(image), camera)
    }

    /// Resizes `image` into the network's input and runs the network.
    fn run(&mut self, image: &PixelView) -> Result<(), DetectError> {
        let (width, height) = (image.width(), image.height());
        if width == 0 || height == 0 {
            return Err(DetectError::EmptyImage {
                width: width as u32,
                height: height as u32,
            });
        }
        let config = &self.model.config;
        let size = InputSize::new(config.width as u32, config.height as u32)
            .expect("checked at construction");
        self.resizer.resize(image, size, self.input.data_mut());
        self.model
            .network
            .forward(&self.threads, &self.input, Mode::Inference)?;
        Ok(())
    }

    /// The network's input and raw output for `image`, before decoding: what another engine
    /// running the model's ONNX graph ([`crate::onnx`]) must reproduce. Valid until the next
    /// call.
    pub fn forward_raw(&mut self, image: &PixelView) -> Result<RawOutput<'_>, DetectError> {
        self.run(image)?;
        Ok(RawOutput {
            input: &self.input,
            pred: self.model.network.output(),
        })
    }

    /// [`Detector::detect`] on a borrowed 8-bit RGB or BGR buffer with any row stride.
    pub fn detect_pixels(
        &mut self,
        image: &PixelView,
        camera: &Intrinsics,
    ) -> Result<Detections<'_>, DetectError> {
        let camera = &camera.checked()?;
        self.run(image)?;
        let (width, height) = (image.width(), image.height());
        let head = self
            .model
            .config
            .head
            .as_ref()
            .expect("checked at construction");
        let y = self.model.network.output();
        decode_image_into(
            y,
            head,
            0,
            self.score_threshold,
            self.nms_iou,
            &mut self.predictions,
        );
        let size = (width as f64, height as f64);
        self.detections.clear();
        for p in &self.predictions {
            // A 3D-box head's detection that no placement fits is dropped (see `place`).
            let Some(placed) = place(p, head, camera, size) else {
                continue;
            };
            self.detections.push(Detection {
                class: p.class,
                score: p.score,
                bbox: box_in_pixels(p, size),
                distance: placed.distance,
                distance_sigma: placed.distance_sigma,
                position: placed.centre,
            });
        }
        Ok(Detections {
            detections: &self.detections,
            classes: &head.classes,
        })
    }
}

/// The detections of one image ([`Detector::detect`]), a slice of [`Detection`] (it derefs to
/// one) that also names their classes, so that a caller reads both without copying.
#[derive(Debug, Clone, Copy)]
pub struct Detections<'a> {
    detections: &'a [Detection],
    classes: &'a [String],
}

impl<'a> Detections<'a> {
    /// The name of class `class` (empty past the last class), as [`Detector::class_name`].
    pub fn class_name(&self, class: usize) -> &'a str {
        self.classes.get(class).map_or("", String::as_str)
    }

    /// The detections as a slice, for as long as the detector is not used again.
    pub fn as_slice(&self) -> &'a [Detection] {
        self.detections
    }
}

impl std::ops::Deref for Detections<'_> {
    type Target = [Detection];

    fn deref(&self) -> &[Detection] {
        self.detections
    }
}

impl<'a> IntoIterator for Detections<'a> {
    type Item = &'a Detection;
    type IntoIter = std::slice::Iter<'a, Detection>;

    fn into_iter(self) -> Self::IntoIter {
        self.detections.iter()
    }
}

impl<'a> IntoIterator for &Detections<'a> {
    type Item = &'a Detection;
    type IntoIter = std::slice::Iter<'a, Detection>;

    fn into_iter(self) -> Self::IntoIter {
        self.detections.iter()
    }
}

/// The network's input and raw output of one image ([`Detector::forward_raw`]).
#[derive(Debug, Clone, Copy)]
pub struct RawOutput<'a> {
    /// `[1, 3, height, width]`: the image resized, planar RGB in [0, 1].
    pub input: &'a Tensor,
    /// The network's last layer, `[1, k (6 + C) (+ k log-variances) (+ 5 k 3D-box values),
    /// height / 32, width / 32]` for a detector ([`crate::onnx`] has the layout).
    pub pred: &'a Tensor,
}

impl RawOutput<'_> {
    /// Writes both as a safetensors file (F32 tensors `input` and `pred`), atomically.
    pub fn save_safetensors(
        &self,
        path: &Path,
    ) -> Result<(), anchordist_weights::SafetensorsError> {
        let tensor = |name: &str, t: &Tensor| {
            anchordist_weights::Tensor::from_f32(name, t.shape().to_vec(), t.data())
                .expect("a tensor's values fill its shape")
        };
        let tensors = [
            tensor(crate::onnx::INPUT, self.input),
            tensor(crate::onnx::OUTPUT, self.pred),
        ];
        let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
        anchordist_weights::safetensors::save(path, &views, &Default::default())
    }
}
