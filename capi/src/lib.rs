//! The C ABI of anchordist, for robots that link a library and have no ML runtime.
//!
//! A detector is created from a model file or from bytes, runs on exactly the threads it was
//! given (0 or 1: only the caller's; more: a pool of that many, the caller waiting), and fills a
//! caller-provided array of detections from an RGB8 or BGR8 buffer with any row stride. Once it
//! has seen a frame of a size, a detection allocates nothing.
//!
//! Every function answers an [`AdStatus`]; on an error [`ad_last_error_message`] says what went
//! wrong, on the calling thread. Nothing unwinds into C: a panic is caught at the boundary and
//! becomes [`AdStatus::Panic`]. Nothing aborts for want of memory either: a model file's
//! header and configuration are checked against the file and the documented limits before
//! anything is allocated for them, and the buffers they size are allocated fallibly when the
//! detector is made, so that too little memory is [`AdStatus::OutOfMemory`].
//!
//! Threads: a detector may be used from any thread, one call at a time: functions taking an
//! `AdDetector` must not be called on the same detector from two threads at once; different
//! detectors are independent. Every function's documentation (and so the header) says so
//! again under "Thread safety".
//!
//! Versions: [`ad_version`] is the library's release, [`AD_ABI_VERSION`] the ABI of the header
//! a program was compiled with and [`ad_abi_version`] that of the library it runs with; the
//! shared library's soname is `libanchordist_c.so.<AD_ABI_VERSION>` (`build.rs`).
//!
//! The header `include/anchordist.h` is generated from this file by cbindgen.
#![warn(missing_docs)]

use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::io::ErrorKind;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

use anchordist::camera::Intrinsics;
use anchordist::data::resize::{ChannelOrder, PixelView};
use anchordist::detector::{DetectError, Detection, Detector};
use anchordist::model::ModelError;
use anchordist::threads::ThreadsError;

/// What a call came to.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdStatus {
    /// Success.
    Ok = 0,
    /// A required pointer was null.
    NullPointer = 1,
    /// An argument is out of range: an empty image, a stride below the width, an image buffer
    /// smaller than its rows, an unknown pixel format, a focal length outside (0, 1e6] pixels
    /// or a principal point beyond 1e6 pixels (or not finite), a threshold outside [0, 1].
    InvalidArgument = 2,
    /// The model file could not be read.
    Io = 3,
    /// The model is corrupt, truncated or not a detector.
    BadModel = 4,
    /// More detections were found than the array holds: it holds the best ones and the count
    /// says how many there were.
    BufferTooSmall = 5,
    /// A bug in anchordist (a caught panic); the detector should be freed.
    Panic = 6,
    /// The memory the model needs, or the worker threads asked for (each with its own
    /// buffers), could not be allocated (checked before it is used, so nothing aborts): free
    /// other memory, use a smaller model or fewer threads.
    OutOfMemory = 7,
}

/// The ABI version of this header, the shared library's soname's number
/// (`libanchordist_c.so.1`): it increases with every change that breaks programs built against
/// an earlier header (a removed or changed function, type or constant). `build.rs` reads it
/// from this line.
pub const AD_ABI_VERSION: u32 = 1;

/// Bytes in the order red, green, blue.
pub const AD_PIXEL_FORMAT_RGB8: u32 = 0;
/// Bytes in the order blue, green, red (OpenCV's).
pub const AD_PIXEL_FORMAT_BGR8: u32 = 1;
/// The most threads a detector may be given.
pub const AD_MAX_THREADS: u32 = 256;

/// A borrowed 8-bit, 3-channel image: `height` rows of `width` pixels, row `y` starting at
/// byte `y * stride` of `data`, which holds `size` bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct AdImage {
    /// The first byte of the first row.
    pub data: *const u8,
    /// Bytes readable from `data`.
    pub size: usize,
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes from one row to the next, at least `3 * width`.
    pub stride: usize,
    /// `AD_PIXEL_FORMAT_RGB8` or `AD_PIXEL_FORMAT_BGR8`.
    pub pixel_format: u32,
}

/// Pinhole intrinsics of the camera, in the pixels of the image given to
/// [`ad_detector_detect`].
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct AdIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

/// One detected object.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AdDetection {
    /// Class index; [`ad_detector_class_name`] names it.
    pub class_id: u32,
    /// Objectness times class probability, in [0, 1].
    pub score: f64,
    /// Box left edge, pixels of the given image.
    pub left: f64,
    /// Box top edge.
    pub top: f64,
    /// Box right edge.
    pub right: f64,
    /// Box bottom edge.
    pub bottom: f64,
    /// Distance, metres, as the model measures it (to the bottom centre or the 3D centre).
    pub distance: f64,
    /// 3D centre in camera coordinates: x right, metres.
    pub x: f64,
    /// y down.
    pub y: f64,
    /// z forward.
    pub z: f64,
    /// The distance's standard deviation, metres; NaN where the model predicts none.
    pub distance_sigma: f64,
}

impl From<&Detection> for AdDetection {
    fn from(d: &Detection) -> Self {
        let [left, top, right, bottom] = d.bbox;
        let [x, y, z] = d.position;
        Self {
            class_id: d.class as u32,
            score: d.score,
            left,
            top,
            right,
            bottom,
            distance: d.distance,
            x,
            y,
            z,
            distance_sigma: d.distance_sigma.unwrap_or(f64::NAN),
        }
    }
}

/// A loaded detector (opaque).
pub struct AdDetector {
    detector: Detector,
    /// The class names as C strings, made once.
    class_names: Vec<CString>,
}

thread_local! {
    static LAST_ERROR: RefCell<Option<CString>> = const { RefCell::new(None) };
}

/// A failed call: its status and message.
struct Failure {
    status: AdStatus,
    message: String,
}

fn failure(status: AdStatus, message: impl Into<String>) -> Failure {
    Failure {
        status,
        message: message.into(),
    }
}

fn null(what: &str) -> Failure {
    failure(AdStatus::NullPointer, format!("{what} is a null pointer"))
}

fn set_last_error(message: Option<String>) {
    let message =
        message.map(|m| CString::new(m.replace('\0', " ")).expect("NUL bytes were just replaced"));
    LAST_ERROR.with(|e| *e.borrow_mut() = message);
}

/// Runs `body`, turning its error or panic into a status and the thread's last error.
fn guard(body: impl FnOnce() -> Result<AdStatus, Failure>) -> AdStatus {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(status)) => {
            if status == AdStatus::Ok {
                LAST_ERROR.with(|e| *e.borrow_mut() = None);
            }
            status
        }
        Ok(Err(f)) => {
            set_last_error(Some(f.message));
            f.status
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            set_last_error(Some(format!("internal error in anchordist: {what}")));
            AdStatus::Panic
        }
    }
}

fn model_failure(error: DetectError) -> Failure {
    let status = match &error {
        DetectError::Model(e) => match &**e {
            ModelError::Io { error, .. } if error.kind() == ErrorKind::OutOfMemory => {
                AdStatus::OutOfMemory
            }
            ModelError::Io { .. } => AdStatus::Io,
            _ => AdStatus::BadModel,
        },
        DetectError::Memory(_) | DetectError::Threads(ThreadsError::Memory { .. }) => {
            AdStatus::OutOfMemory
        }
        DetectError::Threads(_) => AdStatus::InvalidArgument,
        _ => AdStatus::BadModel,
    };
    failure(status, error.to_string())
}

fn check_threads(threads: u32) -> Result<usize, Failure> {
    if threads > AD_MAX_THREADS {
        return Err(failure(
            AdStatus::InvalidArgument,
            format!("{threads} threads: at most {AD_MAX_THREADS}"),
        ));
    }
    Ok(threads as usize)
}

/// Writes a new detector to `*out` (null on failure).
fn create(
    out: *mut *mut AdDetector,
    load: impl FnOnce(usize) -> Result<Detector, DetectError>,
    threads: u32,
) -> Result<AdStatus, Failure> {
    if out.is_null() {
        return Err(null("out"));
    }
    // SAFETY: `out` is non-null and, by the contract, points to writable storage.
    unsafe { *out = std::ptr::null_mut() };
    let detector = load(check_threads(threads)?).map_err(model_failure)?;
    let class_names = detector
        .classes()
        .iter()
        .map(|c| CString::new(c.replace('\0', " ")).expect("NUL bytes were just replaced"))
        .collect();
    let boxed = Box::new(AdDetector {
        detector,
        class_names,
    });
    // SAFETY: as above.
    unsafe { *out = Box::into_raw(boxed) };
    Ok(AdStatus::Ok)
}

/// Loads a detector from a model file (`.adw`) and writes it to `*out` (null on failure).
///
/// Thread safety: any thread, concurrently with any call; the new detector may then be used
/// from any thread, one call at a time.
///
/// # Safety
/// `path` is null or a NUL-terminated string; `out` is null or points to writable storage.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_from_file(
    path: *const c_char,
    threads: u32,
    out: *mut *mut AdDetector,
) -> AdStatus {
    guard(|| {
        if path.is_null() {
            if !out.is_null() {
                *out = std::ptr::null_mut();
            }
            return Err(null("path"));
        }
        let path = CStr::from_ptr(path);
        #[cfg(unix)]
        let path = {
            use std::os::unix::ffi::OsStrExt;
            PathBuf::from(std::ffi::OsStr::from_bytes(path.to_bytes()))
        };
        #[cfg(not(unix))]
        let path = PathBuf::from(
            path.to_str()
                .map_err(|_| failure(AdStatus::InvalidArgument, "path is not valid UTF-8"))?,
        );
        create(out, |t| Detector::from_file(&path, t), threads)
    })
}

/// Loads a detector from the `size` bytes of a model at `bytes` (e.g. one linked into the
/// program) and writes it to `*out` (null on failure). The bytes are not kept.
///
/// Thread safety: any thread, concurrently with any call; the new detector may then be used
/// from any thread, one call at a time.
///
/// # Safety
/// `bytes` is null or points to `size` readable bytes; `out` is null or points to writable
/// storage.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_from_bytes(
    bytes: *const u8,
    size: usize,
    threads: u32,
    out: *mut *mut AdDetector,
) -> AdStatus {
    guard(|| {
        if bytes.is_null() {
            if !out.is_null() {
                *out = std::ptr::null_mut();
            }
            return Err(null("bytes"));
        }
        if size > isize::MAX as usize {
            return Err(failure(
                AdStatus::InvalidArgument,
                format!("{size} bytes: more than any buffer can hold"),
            ));
        }
        let bytes = std::slice::from_raw_parts(bytes, size);
        create(out, |t| Detector::from_bytes(bytes, t), threads)
    })
}

/// The detector behind a pointer, or the failure to report.
///
/// # Safety
/// `detector` is null or came from `ad_detector_from_*` and was not freed.
unsafe fn detector_mut<'a>(detector: *mut AdDetector) -> Result<&'a mut AdDetector, Failure> {
    detector.as_mut().ok_or_else(|| null("detector"))
}

/// Runs the detector on `threads` threads from now on (0 or 1: only the caller's).
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_set_threads(
    detector: *mut AdDetector,
    threads: u32,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        let threads = check_threads(threads)?;
        d.detector
            .set_threads(threads)
            .map_err(|e| model_failure(e.into()))?;
        Ok(AdStatus::Ok)
    })
}

/// Stores the weights that the deep layers of a small input stream from memory in half
/// precision (summing in f32) in the layers over at least `min_channels` input channels; 0
/// turns it off (the default). At 416x128, 512 takes 0.74-0.85x the time of f32 and moves the
/// output by up to 8e-4 of its largest value.
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_use_half_weights(
    detector: *mut AdDetector,
    min_channels: u32,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        let min_channels = (min_channels > 0).then_some(min_channels as usize);
        d.detector
            .use_half_weights(min_channels)
            .map_err(model_failure)?;
        Ok(AdStatus::Ok)
    })
}

/// Sets the score below which detections are dropped (default 0.5) and the IoU above which
/// same-class boxes are suppressed (default 0.45), both in [0, 1].
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_set_thresholds(
    detector: *mut AdDetector,
    score_threshold: f64,
    nms_iou: f64,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        for (name, v) in [("score_threshold", score_threshold), ("nms_iou", nms_iou)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(failure(
                    AdStatus::InvalidArgument,
                    format!("{name} = {v}: must be in [0, 1]"),
                ));
            }
        }
        d.detector.score_threshold = score_threshold;
        d.detector.nms_iou = nms_iou;
        Ok(AdStatus::Ok)
    })
}

/// Writes the model's input size (what frames are resized to) to `*width` and `*height`.
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector; `width` and `height` are null or writable.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_input_size(
    detector: *mut AdDetector,
    width: *mut u32,
    height: *mut u32,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        if width.is_null() || height.is_null() {
            return Err(null(if width.is_null() { "width" } else { "height" }));
        }
        let config = &d.detector.model().config;
        *width = config.width as u32;
        *height = config.height as u32;
        Ok(AdStatus::Ok)
    })
}

/// Writes the number of classes to `*count`.
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector; `count` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_class_count(
    detector: *mut AdDetector,
    count: *mut u32,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        if count.is_null() {
            return Err(null("count"));
        }
        *count = d.class_names.len() as u32;
        Ok(AdStatus::Ok)
    })
}

/// Writes to `*name` the NUL-terminated name of class `class_id`, owned by the detector and
/// valid until it is freed.
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector; `name` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_class_name(
    detector: *mut AdDetector,
    class_id: u32,
    name: *mut *const c_char,
) -> AdStatus {
    guard(|| {
        let d = detector_mut(detector)?;
        if name.is_null() {
            return Err(null("name"));
        }
        let Some(c) = d.class_names.get(class_id as usize) else {
            return Err(failure(
                AdStatus::InvalidArgument,
                format!(
                    "class {class_id}: the model has {} classes",
                    d.class_names.len()
                ),
            ));
        };
        *name = c.as_ptr();
        Ok(AdStatus::Ok)
    })
}

/// Checks an image description and borrows its pixels.
///
/// # Safety
/// `image.data` is null or points to `image.size` readable bytes.
unsafe fn pixel_view(image: &AdImage) -> Result<PixelView<'_>, Failure> {
    if image.data.is_null() {
        return Err(null("image->data"));
    }
    let order = match image.pixel_format {
        AD_PIXEL_FORMAT_RGB8 => ChannelOrder::Rgb,
        AD_PIXEL_FORMAT_BGR8 => ChannelOrder::Bgr,
        other => {
            return Err(failure(
                AdStatus::InvalidArgument,
                format!("image->pixel_format = {other}: expected AD_PIXEL_FORMAT_RGB8 (0) or AD_PIXEL_FORMAT_BGR8 (1)"),
            ))
        }
    };
    if image.size > isize::MAX as usize {
        return Err(failure(
            AdStatus::InvalidArgument,
            format!(
                "image->size = {}: more than any buffer can hold",
                image.size
            ),
        ));
    }
    let pixels = std::slice::from_raw_parts(image.data, image.size);
    PixelView::new(
        pixels,
        image.width as usize,
        image.height as usize,
        image.stride,
        order,
    )
    .map_err(|e| failure(AdStatus::InvalidArgument, format!("image: {e}")))
}

fn intrinsics(camera: &AdIntrinsics) -> Result<Intrinsics, Failure> {
    let AdIntrinsics { fx, fy, cx, cy } = *camera;
    Intrinsics { fx, fy, cx, cy }
        .checked()
        .map_err(|e| failure(AdStatus::InvalidArgument, format!("camera: {e}")))
}

/// Detects objects in `image`, taken with intrinsics `camera`, and writes up to `capacity` of
/// them, best first, to `detections`; `*count` receives how many were found. When more were
/// found than fit, the array holds the best `capacity` and the answer is
/// `AD_STATUS_BUFFER_TOO_SMALL`. `detections` may be null when `capacity` is 0.
///
/// Thread safety: not concurrently with another call on the same detector; other detectors
/// may be used at the same time from other threads.
///
/// # Safety
/// `detector` is null or a live detector; `image` and `camera` are null or readable, and
/// `image->data` points to `image->size` readable bytes; `detections` is null or points to
/// `capacity` writable elements; `count` is null or writable.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_detect(
    detector: *mut AdDetector,
    image: *const AdImage,
    camera: *const AdIntrinsics,
    detections: *mut AdDetection,
    capacity: usize,
    count: *mut usize,
) -> AdStatus {
    guard(|| {
        if !count.is_null() {
            *count = 0;
        }
        let d = detector_mut(detector)?;
        let image = image.as_ref().ok_or_else(|| null("image"))?;
        let camera = camera.as_ref().ok_or_else(|| null("camera"))?;
        if count.is_null() {
            return Err(null("count"));
        }
        if detections.is_null() && capacity > 0 {
            return Err(null("detections"));
        }
        let view = pixel_view(image)?;
        let camera = intrinsics(camera)?;
        let found = d
            .detector
            .detect_pixels(&view, &camera)
            .map_err(|e| failure(AdStatus::InvalidArgument, e.to_string()))?;
        *count = found.len();
        for (i, det) in found.iter().take(capacity).enumerate() {
            *detections.add(i) = AdDetection::from(det);
        }
        if found.len() > capacity {
            return Err(failure(
                AdStatus::BufferTooSmall,
                format!(
                    "{} detections found, room for {capacity}: the best {capacity} were written",
                    found.len()
                ),
            ));
        }
        Ok(AdStatus::Ok)
    })
}

/// The message of the calling thread's last failed call, or an empty string after a success.
/// Valid until the next call on this thread.
///
/// Thread safety: any thread; each thread has its own last error.
#[no_mangle]
pub extern "C" fn ad_last_error_message() -> *const c_char {
    LAST_ERROR.with(|e| match &*e.borrow() {
        Some(message) => message.as_ptr(),
        None => c"".as_ptr(),
    })
}

/// The library's version, e.g. "0.1.0".
///
/// Thread safety: any thread, at any time.
#[no_mangle]
pub extern "C" fn ad_version() -> *const c_char {
    const VERSION: &CStr =
        match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
            Ok(v) => v,
            Err(_) => panic!("the version has no NUL byte"),
        };
    VERSION.as_ptr()
}

/// The ABI version of the library, to compare with the `AD_ABI_VERSION` of the header a
/// program was compiled with: they differ only when the program runs with a library it was not
/// built for (the soname prevents that for the shared library).
///
/// Thread safety: any thread, at any time.
#[no_mangle]
pub extern "C" fn ad_abi_version() -> u32 {
    AD_ABI_VERSION
}

/// Frees a detector and ends its threads; null is ignored.
///
/// Thread safety: not concurrently with another call on the same detector (nor any after it).
///
/// # Safety
/// `detector` is null or a live detector, not used again.
#[no_mangle]
pub unsafe extern "C" fn ad_detector_free(detector: *mut AdDetector) {
    if !detector.is_null() {
        // A panic in a destructor must not unwind into C either.
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(detector))));
    }
}
