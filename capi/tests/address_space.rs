//! The C ABI under a 6 GiB address-space limit: hostile model files and bytes, huge thread
//! counts, half weights and images that declare more pixels than they hold end in a status,
//! never an abort (which `catch_unwind` cannot catch). The limit applies to a whole process,
//! so this test binary runs itself again under it, its child doing the calls.

use std::ffi::{CStr, CString};
use std::path::Path;
use std::ptr::null_mut;

use anchordist_c::*;

#[path = "../../tests/support/address_limit.rs"]
mod address_limit;
#[path = "../../tests/support/hostile_files.rs"]
mod hostile_files;
#[allow(dead_code)] // its `str`
#[path = "../../tests/support/temp_dir.rs"]
mod temp_dir;

use address_limit::{limited, LIMIT_KIB};
use hostile_files::*;
use temp_dir::TempDir;

/// Set in the child's environment: it does the calls instead of starting a child.
const CHILD: &str = "ANCHORDIST_ADDRESS_SPACE_CHILD";
/// What the child prints when every call returned.
const DONE: &str = "every C ABI call returned";

#[test]
fn the_c_abi_never_aborts_under_a_6_gib_limit() {
    if std::env::var_os(CHILD).is_some() {
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let Some(mut command) = limited(&exe, LIMIT_KIB) else {
        return;
    };
    let out = command
        .args(["--exact", "child_calls", "--nocapture", "--test-threads=1"])
        .env(CHILD, "1")
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && text.contains(DONE),
        "the child ended with {:?}:\n{text}",
        out.status
    );
}

fn last_error() -> String {
    unsafe { CStr::from_ptr(ad_last_error_message()) }
        .to_string_lossy()
        .into_owned()
}

fn from_file(path: &Path, threads: u32) -> (AdStatus, *mut AdDetector) {
    let c_path = CString::new(path.to_str().unwrap()).unwrap();
    let mut d = null_mut();
    let status = unsafe { ad_detector_from_file(c_path.as_ptr(), threads, &mut d) };
    (status, d)
}

/// The calls, run only in the limited child.
#[test]
fn child_calls() {
    if std::env::var_os(CHILD).is_none() {
        return;
    }
    let dir = TempDir::new("capi-address-space");
    let committed = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(COMMITTED_MODEL);
    let bytes = std::fs::read(&committed).unwrap();
    let bad = bad_models(&committed, &dir.path(""));
    for path in &bad {
        for threads in [1, 256] {
            let (status, d) = from_file(path, threads);
            let message = last_error();
            assert_ne!(status, AdStatus::Ok, "{}", path.display());
            assert!(d.is_null());
            assert!(
                message.contains(&path.display().to_string()),
                "{status:?}: {message}"
            );
        }
    }
    for garbage in [&bytes[..bytes.len() / 3], &corrupted(&bytes, 64)[..]] {
        let mut d = null_mut();
        let status = unsafe { ad_detector_from_bytes(garbage.as_ptr(), garbage.len(), 1, &mut d) };
        assert_ne!(status, AdStatus::Ok);
        assert!(d.is_null());
    }
    // Too many threads for the limit: a status, whichever.
    let (status, d) = from_file(&committed, 256);
    if status == AdStatus::Ok {
        unsafe { ad_detector_free(d) };
    }
    let (status, d) = from_file(&committed, 1);
    assert_eq!(status, AdStatus::Ok, "{}", last_error());
    unsafe {
        let _ = ad_detector_set_threads(d, 256);
        assert_eq!(ad_detector_use_half_weights(d, 1), AdStatus::Ok);
    }
    // An image declaring 60000x60000 pixels over a buffer of 64x32.
    let frame = vec![90u8; 64 * 32 * 3];
    let camera = AdIntrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 32.0,
        cy: 16.0,
    };
    let mut out = vec![AdDetection::default(); 16];
    let mut count = 0;
    for (width, height, size) in [(60000, 60000, frame.len()), (64, 32, frame.len())] {
        let image = AdImage {
            data: frame.as_ptr(),
            size,
            width,
            height,
            stride: width as usize * 3,
            pixel_format: AD_PIXEL_FORMAT_RGB8,
        };
        let status =
            unsafe { ad_detector_detect(d, &image, &camera, out.as_mut_ptr(), 16, &mut count) };
        let fits = width == 64;
        assert_eq!(
            matches!(status, AdStatus::Ok | AdStatus::BufferTooSmall),
            fits,
            "{width}x{height}: {status:?}: {}",
            last_error()
        );
    }
    unsafe { ad_detector_free(d) };
    println!("{DONE}");
}
