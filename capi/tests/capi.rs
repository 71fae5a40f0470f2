//! The C ABI called as C would call it: every function with bad arguments, detections equal to
//! the Rust API's, and the checked-in header equal to what cbindgen makes of the source.

use std::ffi::{c_char, CStr, CString};
use std::ptr::{null, null_mut};

use anchordist::camera::Intrinsics;
use anchordist::config::ModelConfig;
use anchordist::detector::Detector;
use anchordist::model::Model;
use anchordist_c::*;

const CONFIG: &str = include_str!("../../configs/anchordist-mult0.125-416x128.cfg");

/// A small untrained detector's model file, as bytes.
fn model_bytes() -> Vec<u8> {
    let model = Model::new(ModelConfig::from_cfg(CONFIG).unwrap(), 7).unwrap();
    model.to_weight_file().to_bytes().unwrap()
}

fn last_error() -> String {
    unsafe { CStr::from_ptr(ad_last_error_message()) }
        .to_string_lossy()
        .into_owned()
}

/// `status` is `want` and the thread's last error mentions `words`.
#[track_caller]
fn assert_fails(status: AdStatus, want: AdStatus, words: &str) {
    assert_eq!(status, want, "message: {}", last_error());
    let message = last_error();
    assert!(
        message.contains(words),
        "{want:?}: {message:?} should mention {words:?}"
    );
}

fn detector(bytes: &[u8], threads: u32) -> *mut AdDetector {
    let mut d = null_mut();
    let status = unsafe { ad_detector_from_bytes(bytes.as_ptr(), bytes.len(), threads, &mut d) };
    assert_eq!(status, AdStatus::Ok, "{}", last_error());
    assert!(!d.is_null());
    d
}

/// A synthetic KITTI-like frame and its intrinsics.
fn frame() -> (image::RgbImage, Intrinsics) {
    let f = anchordist::data::synth::generate_frame(
        3,
        11,
        &anchordist::data::synth::FrameCamera::kitti(1242, 375),
        &anchordist::data::synth::SceneDetail::default(),
    )
    .unwrap();
    (f.image(), Intrinsics::from_projection(f.calib.p2()))
}

fn c_camera(k: &Intrinsics) -> AdIntrinsics {
    AdIntrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    }
}

fn c_image(pixels: &[u8], width: u32, height: u32, stride: usize, format: u32) -> AdImage {
    AdImage {
        data: pixels.as_ptr(),
        size: pixels.len(),
        width,
        height,
        stride,
        pixel_format: format,
    }
}

#[test]
fn creation_rejects_null_corrupt_and_missing_models_with_a_message() {
    let bytes = model_bytes();
    let mut d = std::ptr::dangling_mut::<AdDetector>(); // not null: a failure must reset it
    unsafe {
        assert_fails(
            ad_detector_from_bytes(null(), 10, 1, &mut d),
            AdStatus::NullPointer,
            "bytes",
        );
        assert!(d.is_null());
        assert_fails(
            ad_detector_from_bytes(bytes.as_ptr(), bytes.len(), 1, null_mut()),
            AdStatus::NullPointer,
            "out",
        );
        assert_fails(
            ad_detector_from_bytes(bytes.as_ptr(), 0, 1, &mut d),
            AdStatus::BadModel,
            "model bytes",
        );
        // Truncated, and with a flipped byte in the middle of the tensors.
        assert_fails(
            ad_detector_from_bytes(bytes.as_ptr(), bytes.len() / 2, 1, &mut d),
            AdStatus::BadModel,
            "model bytes",
        );
        let mut corrupt = bytes.clone();
        corrupt[8] ^= 0xff;
        let status = ad_detector_from_bytes(corrupt.as_ptr(), corrupt.len(), 1, &mut d);
        assert_eq!(status, AdStatus::BadModel, "{}", last_error());
        assert!(d.is_null());
        assert_fails(
            ad_detector_from_bytes(bytes.as_ptr(), bytes.len(), AD_MAX_THREADS + 1, &mut d),
            AdStatus::InvalidArgument,
            "threads",
        );
        assert_fails(
            ad_detector_from_file(null(), 1, &mut d),
            AdStatus::NullPointer,
            "path",
        );
        let missing = CString::new("/nonexistent/anchordist/model.adw").unwrap();
        assert_fails(
            ad_detector_from_file(missing.as_ptr(), 1, &mut d),
            AdStatus::Io,
            "/nonexistent/anchordist/model.adw",
        );
        assert!(d.is_null());
        // A file that is not a model.
        let not_a_model = CString::new(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")).unwrap();
        assert_fails(
            ad_detector_from_file(not_a_model.as_ptr(), 1, &mut d),
            AdStatus::BadModel,
            "Cargo.toml",
        );
        // And a good one; success clears the last error.
        let ok = ad_detector_from_bytes(bytes.as_ptr(), bytes.len(), 2, &mut d);
        assert_eq!(ok, AdStatus::Ok);
        assert_eq!(last_error(), "");
        ad_detector_free(d);
        ad_detector_free(null_mut());
    }
}

#[test]
fn every_detector_function_rejects_bad_arguments() {
    let bytes = model_bytes();
    let d = detector(&bytes, 1);
    let (image, k) = frame();
    let camera = c_camera(&k);
    let (w, h) = image.dimensions();
    let pixels = image.as_raw();
    let good = c_image(pixels, w, h, 3 * w as usize, AD_PIXEL_FORMAT_RGB8);
    let mut out = [AdDetection::default(); 8];
    let mut count = 99usize;
    unsafe {
        let detect =
            |d: *mut AdDetector,
             img: *const AdImage,
             cam: *const AdIntrinsics,
             out: *mut AdDetection,
             capacity: usize,
             count: *mut usize| ad_detector_detect(d, img, cam, out, capacity, count);
        let o = out.as_mut_ptr();
        assert_fails(
            detect(null_mut(), &good, &camera, o, 8, &mut count),
            AdStatus::NullPointer,
            "detector",
        );
        assert_eq!(count, 0, "count is reset on failure");
        assert_fails(
            detect(d, null(), &camera, o, 8, &mut count),
            AdStatus::NullPointer,
            "image",
        );
        assert_fails(
            detect(d, &good, null(), o, 8, &mut count),
            AdStatus::NullPointer,
            "camera",
        );
        assert_fails(
            detect(d, &good, &camera, o, 8, null_mut()),
            AdStatus::NullPointer,
            "count",
        );
        assert_fails(
            detect(d, &good, &camera, null_mut(), 8, &mut count),
            AdStatus::NullPointer,
            "detections",
        );
        let no_data = AdImage {
            data: null(),
            ..good
        };
        assert_fails(
            detect(d, &no_data, &camera, o, 8, &mut count),
            AdStatus::NullPointer,
            "image->data",
        );
        let bad = |f: &dyn Fn(&mut AdImage)| {
            let mut img = good;
            f(&mut img);
            img
        };
        for (img, words) in [
            (bad(&|i| i.size = 0), "too small"),
            (bad(&|i| i.size = pixels.len() - 1), "too small"),
            (bad(&|i| i.width = 0), "empty"),
            (bad(&|i| i.height = 0), "empty"),
            (bad(&|i| i.stride = 3 * w as usize - 1), "stride"),
            (bad(&|i| i.stride = 3 * w as usize + 1), "too small"),
            (bad(&|i| i.pixel_format = 7), "pixel_format"),
            (bad(&|i| i.size = usize::MAX), "more than any buffer"),
        ] {
            assert_fails(
                detect(d, &img, &camera, o, 8, &mut count),
                AdStatus::InvalidArgument,
                words,
            );
        }
        for cam in [
            AdIntrinsics { fx: 0.0, ..camera },
            AdIntrinsics { fy: -1.0, ..camera },
            AdIntrinsics {
                fx: f64::NAN,
                ..camera
            },
            AdIntrinsics {
                cx: f64::INFINITY,
                ..camera
            },
            AdIntrinsics {
                fy: 1e308,
                ..camera
            },
            AdIntrinsics { cy: -1e9, ..camera },
        ] {
            assert_fails(
                detect(d, &good, &cam, o, 8, &mut count),
                AdStatus::InvalidArgument,
                "camera",
            );
        }
        // Too small an array: the best ones are written and the count says how many exist.
        assert_eq!(ad_detector_set_thresholds(d, 0.0, 0.45), AdStatus::Ok);
        assert_fails(
            detect(d, &good, &camera, o, 1, &mut count),
            AdStatus::BufferTooSmall,
            "room for 1",
        );
        assert!(count > 1);
        let best = out[0];
        assert_fails(
            detect(d, &good, &camera, null_mut(), 0, &mut count),
            AdStatus::BufferTooSmall,
            "room for 0",
        );
        let mut all = vec![AdDetection::default(); count];
        assert_eq!(
            detect(d, &good, &camera, all.as_mut_ptr(), all.len(), &mut count),
            AdStatus::Ok
        );
        assert_eq!((all.len(), all[0]), (count, best));

        // The other functions.
        assert_fails(
            ad_detector_set_threads(null_mut(), 2),
            AdStatus::NullPointer,
            "detector",
        );
        assert_fails(
            ad_detector_set_threads(d, AD_MAX_THREADS + 1),
            AdStatus::InvalidArgument,
            "threads",
        );
        assert_eq!(ad_detector_set_threads(d, 2), AdStatus::Ok);
        assert_fails(
            ad_detector_use_half_weights(null_mut(), 512),
            AdStatus::NullPointer,
            "detector",
        );
        assert_eq!(ad_detector_use_half_weights(d, 512), AdStatus::Ok);
        assert_eq!(ad_detector_use_half_weights(d, 0), AdStatus::Ok);
        for (score, iou) in [(-0.1, 0.5), (0.5, 1.5), (f64::NAN, 0.5), (0.5, f64::NAN)] {
            assert_fails(
                ad_detector_set_thresholds(d, score, iou),
                AdStatus::InvalidArgument,
                "[0, 1]",
            );
        }
        assert_fails(
            ad_detector_set_thresholds(null_mut(), 0.5, 0.5),
            AdStatus::NullPointer,
            "detector",
        );
        let (mut iw, mut ih) = (0u32, 0u32);
        assert_fails(
            ad_detector_input_size(d, null_mut(), &mut ih),
            AdStatus::NullPointer,
            "width",
        );
        assert_fails(
            ad_detector_input_size(d, &mut iw, null_mut()),
            AdStatus::NullPointer,
            "height",
        );
        assert_fails(
            ad_detector_input_size(null_mut(), &mut iw, &mut ih),
            AdStatus::NullPointer,
            "detector",
        );
        assert_eq!(ad_detector_input_size(d, &mut iw, &mut ih), AdStatus::Ok);
        assert_eq!((iw, ih), (416, 128));
        let mut classes = 0u32;
        assert_fails(
            ad_detector_class_count(d, null_mut()),
            AdStatus::NullPointer,
            "count",
        );
        assert_fails(
            ad_detector_class_count(null_mut(), &mut classes),
            AdStatus::NullPointer,
            "detector",
        );
        assert_eq!(ad_detector_class_count(d, &mut classes), AdStatus::Ok);
        assert_eq!(classes, 1);
        let mut name: *const c_char = null();
        assert_eq!(ad_detector_class_name(d, 0, &mut name), AdStatus::Ok);
        assert_eq!(CStr::from_ptr(name).to_str().unwrap(), "Car");
        assert_fails(
            ad_detector_class_name(d, 1, &mut name),
            AdStatus::InvalidArgument,
            "1 classes",
        );
        assert_fails(
            ad_detector_class_name(d, 0, null_mut()),
            AdStatus::NullPointer,
            "name",
        );
        assert_fails(
            ad_detector_class_name(null_mut(), 0, &mut name),
            AdStatus::NullPointer,
            "detector",
        );
        assert!(CStr::from_ptr(ad_version())
            .to_str()
            .unwrap()
            .starts_with("0."));
        ad_detector_free(d);
    }
}

#[test]
fn detections_equal_the_rust_apis_for_rgb_and_strided_bgr_frames() {
    let bytes = model_bytes();
    let (image, k) = frame();
    let (w, h) = image.dimensions();
    for threads in [1u32, 2] {
        let mut rust = Detector::from_bytes(&bytes, threads as usize).unwrap();
        // An untrained model scores low: a low threshold gives many detections to compare.
        rust.score_threshold = 0.05;
        let want: Vec<AdDetection> = rust
            .detect(&image, &k)
            .unwrap()
            .iter()
            .map(AdDetection::from)
            .collect();
        assert!(want.len() > 3, "{} detections", want.len());

        let d = detector(&bytes, threads);
        unsafe {
            assert_eq!(ad_detector_set_thresholds(d, 0.05, 0.45), AdStatus::Ok);
        }
        let stride = 3 * w as usize + 13;
        let mut bgr = vec![0u8; stride * h as usize];
        for (x, y, p) in image.enumerate_pixels() {
            let at = y as usize * stride + 3 * x as usize;
            bgr[at..at + 3].copy_from_slice(&[p.0[2], p.0[1], p.0[0]]);
        }
        for img in [
            c_image(image.as_raw(), w, h, 3 * w as usize, AD_PIXEL_FORMAT_RGB8),
            c_image(&bgr, w, h, stride, AD_PIXEL_FORMAT_BGR8),
        ] {
            let mut out = vec![AdDetection::default(); 300];
            let mut count = 0;
            let status = unsafe {
                ad_detector_detect(
                    d,
                    &img,
                    &c_camera(&k),
                    out.as_mut_ptr(),
                    out.len(),
                    &mut count,
                )
            };
            assert_eq!(status, AdStatus::Ok, "{}", last_error());
            assert_eq!(
                &out[..count],
                &want[..],
                "{threads} threads, format {}",
                img.pixel_format
            );
        }
        unsafe { ad_detector_free(d) };
    }
}

#[test]
fn header_is_current() {
    let crate_dir = env!("CARGO_MANIFEST_DIR");
    let config = cbindgen::Config::from_file(format!("{crate_dir}/cbindgen.toml")).unwrap();
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_src(format!("{crate_dir}/src/lib.rs"))
        .with_config(config)
        .generate()
        .expect("cbindgen reads capi/src/lib.rs")
        .write(&mut generated);
    let path = format!("{crate_dir}/include/anchordist.h");
    if std::env::var_os("ANCHORDIST_BLESS").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let checked_in = std::fs::read(&path).unwrap_or_default();
    assert!(
        checked_in == generated,
        "{path} is stale: regenerate it with \
         ANCHORDIST_BLESS=1 cargo test --release -p anchordist-capi header_is_current"
    );
}

#[test]
fn a_detector_may_move_to_another_thread() {
    // The header promises that a detector may be used from any thread, one call at a time.
    fn send<T: Send>() {}
    send::<anchordist_c::AdDetector>();
}

#[test]
fn abi_version_is_the_headers() {
    assert_eq!(anchordist_c::ad_abi_version(), anchordist_c::AD_ABI_VERSION);
    let header = include_str!("../include/anchordist.h");
    let define = format!("#define AD_ABI_VERSION {}", anchordist_c::AD_ABI_VERSION);
    assert!(header.contains(&define), "the header lacks {define}");
}
