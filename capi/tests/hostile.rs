//! Model files made to exhaust memory, through the C ABI: refused with `AD_STATUS_BAD_MODEL`
//! and a message naming the file and the field, never an abort (which `catch_unwind` could not
//! catch). (Its own test binary: the counting allocator sees every thread of the process.)

use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};
use std::ptr::null_mut;
use std::sync::{Mutex, MutexGuard, PoisonError};

use anchordist_c::*;

#[path = "../../tests/support/counting_allocator.rs"]
mod counting_allocator;
use counting_allocator::{held_bytes, peak_bytes, reset_peak};

const COMMITTED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../models/synth-car-k5-mult0.25-416x128.adw"
);
const MIB: usize = 1 << 20;

/// Held by every test, so that each one's allocations are counted alone.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(PoisonError::into_inner)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-capi-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn last_error() -> String {
    unsafe { CStr::from_ptr(ad_last_error_message()) }
        .to_string_lossy()
        .into_owned()
}

#[path = "../../tests/support/hostile_files.rs"]
mod hostile_files;

/// The committed model with `edit` applied to its configuration text.
fn edited(dir: &Path, name: &str, edit: impl FnOnce(&str) -> String) -> PathBuf {
    hostile_files::edited_model(Path::new(COMMITTED), &dir.join(name), edit)
}

/// `ad_detector_from_file` on `path`: its status, message and peak allocation.
fn load(path: &Path) -> (AdStatus, String, usize, *mut AdDetector) {
    let c_path = CString::new(path.to_str().unwrap()).unwrap();
    let mut d = null_mut();
    let before = held_bytes();
    reset_peak();
    let status = unsafe { ad_detector_from_file(c_path.as_ptr(), 1, &mut d) };
    let peak = peak_bytes().saturating_sub(before);
    (status, last_error(), peak, d)
}

#[test]
fn a_huge_input_size_is_refused_naming_the_file_and_the_field() {
    let _serial = serial();
    let dir = temp_dir("input");
    let path = edited(&dir, "huge.adw", |cfg| {
        cfg.replacen("width=416\nheight=128\n", "width=8192\nheight=8192\n", 1)
    });
    let (status, message, peak, d) = load(&path);
    assert_eq!(status, AdStatus::BadModel, "{message}");
    assert!(d.is_null());
    assert!(
        message.contains(&path.display().to_string())
            && message.contains("[net]")
            && message.contains("width=8192, height=8192"),
        "{message}"
    );
    assert!(peak < 64 * MIB, "refusing cost {peak} bytes");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_configuration_wider_than_the_files_tensors_is_refused_at_once() {
    let _serial = serial();
    let dir = temp_dir("wide");
    // The head's last 3x3 convolution 32 times as wide: 24 M parameters in a 6 MB file.
    let path = edited(&dir, "wide.adw", |cfg| {
        let at = cfg.rfind("filters=256\n").unwrap();
        format!(
            "{}filters=8192\n{}",
            &cfg[..at],
            &cfg[at + "filters=256\n".len()..]
        )
    });
    let (status, message, peak, d) = load(&path);
    assert_eq!(status, AdStatus::BadModel, "{message}");
    assert!(d.is_null());
    assert!(
        message.contains(&path.display().to_string())
            && message.contains("tensor `head.2.conv.weight` has shape [256, 320, 3, 3]")
            && message.contains("[8192, 320, 3, 3] in the network"),
        "{message}"
    );
    assert!(peak < 64 * MIB, "refusing cost {peak} bytes");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_committed_model_loads_and_detects_within_its_budget() {
    let _serial = serial();
    let (status, message, _, d) = load(Path::new(COMMITTED));
    assert_eq!(status, AdStatus::Ok, "{message}");
    let frame = vec![90u8; 64 * 32 * 3];
    let image = AdImage {
        data: frame.as_ptr(),
        size: frame.len(),
        width: 64,
        height: 32,
        stride: 64 * 3,
        pixel_format: AD_PIXEL_FORMAT_RGB8,
    };
    let camera = AdIntrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 32.0,
        cy: 16.0,
    };
    let mut out = vec![AdDetection::default(); 16];
    let mut count = 0;
    let status =
        unsafe { ad_detector_detect(d, &image, &camera, out.as_mut_ptr(), 16, &mut count) };
    assert!(
        matches!(status, AdStatus::Ok | AdStatus::BufferTooSmall),
        "{status:?}: {}",
        last_error()
    );
    unsafe { ad_detector_free(d) };
}
