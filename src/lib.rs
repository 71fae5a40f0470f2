//! anchordist: a pure-Rust CNN engine for monocular multi-object distance estimation.
//!
//! A YOLOv2-style single-shot detector on a darknet19 backbone in which each grid cell has k
//! predictors, each specialised to a distance range by an *anchor distance*. See
//! `docs/method.md` for the method and `README.md` for the commands.
//!
//! # Start here
//!
//! A robot needs [`Detector`]: load a model, give it an RGB image and the camera's
//! [`Intrinsics`], get each [`Detection`] with its class, score, box, distance and 3D position.
//! Errors are [`DetectError`]s; [`Model`] is the network when it is built or trained in code.
//!
//! ```no_run
//! use anchordist::{Detector, Intrinsics};
//!
//! let mut detector = Detector::from_file("runs/car/model.adw".as_ref(), 2)?; // or Detector::from_bytes(include_bytes!(..), 2)
//! let image = image::open("frame.png")?.to_rgb8();
//! let camera = Intrinsics { fx: 721.5, fy: 721.5, cx: 609.6, cy: 172.9 };
//! let found = detector.detect(&image, &camera)?;
//! for d in &found {
//!     let class = found.class_name(d.class);
//!     println!("{class} {:.2}: {:.1} m at {:?}", d.score, d.distance, d.position);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`detector`] has an example that runs, with a camera driver's padded BGR buffer.
//!
//! # The modules, by what they are for
//!
//! | for | modules |
//! |---|---|
//! | running a model on a robot | [`detector`], [`model`], [`threads`], [`camera`] (intrinsics, rays, distances), [`boxes`] (boxes, classes) |
//! | the whole method in one call | [`demo`] (synthesise, cluster, train, evaluate, draw) |
//! | training and evaluating in code | [`train`] (`train::setup`, `train::trainer`), [`eval`] (`eval::run`, `eval::report`), [`data`] (KITTI layout, the synthetic generator, augmentation), [`anchors`] |
//! | the network and its parts | [`config`] (the `.cfg` format), [`network`], [`layers`], [`head`] (decoding, loss, the published method variants), [`tensor`] |
//! | moving models between engines | [`weights`] (`.adw`, safetensors, Darknet), [`onnx`] |
//! | pictures and reports | [`picture`] (annotated frames and bird's-eye views, charts, the evaluation's figures, contact sheets), [`schemas`] (the versioned JSON outputs) |
//!
//! `examples/train_and_eval.rs` trains and evaluates a model in a few lines. The command-line
//! program (`anchordist`, the `cli` feature) is a thin layer over these; the numeric kernels
//! are the `anchordist-kernels` crate and the file containers the `anchordist-weights` crate.
//! The modules hidden from these docs (`files`, `paths`, `rng`, `picture::draw`) are the
//! commands' plumbing: atomic writes, the rule that no output aliases an input, the seeded
//! random stream, pixel drawing.
#![warn(missing_docs)]

pub mod anchors;
pub mod bench;
pub mod boxes;
pub mod camera;
pub mod config;
pub mod data;
pub mod demo;
pub mod detector;
pub mod eval;
#[doc(hidden)]
pub mod files;
pub mod head;
pub mod layers;
pub mod model;
pub mod network;
pub mod onnx;
#[doc(hidden)]
pub mod paths;
pub mod picture;
#[doc(hidden)]
pub mod rng;
pub mod schemas;
pub mod tensor;
pub mod threads;
pub mod train;
pub mod weights;

pub use camera::Intrinsics;
pub use detector::{DetectError, Detection, Detections, Detector};
pub use model::Model;
pub use threads::Threads;
