//! A robot's steady state: once a detector has seen a frame of a size, `ad_detector_detect`
//! allocates nothing, on one thread or two. (Its own test binary: the counting allocator sees
//! every thread of the process.)

use std::ptr::null_mut;

use anchordist::camera::Intrinsics;
use anchordist::config::ModelConfig;
use anchordist::model::Model;
use anchordist_c::*;

#[path = "../../tests/support/counting_allocator.rs"]
mod counting_allocator;
use counting_allocator::allocations;

#[test]
fn steady_state_detection_allocates_nothing() {
    let config = ModelConfig::from_cfg(include_str!(
        "../../configs/anchordist-mult0.125-416x128.cfg"
    ))
    .unwrap();
    let model = Model::new(config, 3).unwrap();
    let bytes = model.to_weight_file().to_bytes().unwrap();
    let frame = anchordist::data::synth::generate_frame(
        5,
        2,
        &anchordist::data::synth::FrameCamera::kitti(1242, 375),
        &anchordist::data::synth::SceneDetail::default(),
    )
    .unwrap();
    let k = Intrinsics::from_projection(frame.calib.p2());
    let camera = AdIntrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    };
    let image = AdImage {
        data: frame.render.rgb.as_ptr(),
        size: frame.render.rgb.len(),
        width: 1242,
        height: 375,
        stride: 1242 * 3,
        pixel_format: AD_PIXEL_FORMAT_RGB8,
    };
    for threads in [1, 2] {
        let mut d = null_mut();
        let mut out = vec![AdDetection::default(); 300];
        let out_ptr = out.as_mut_ptr();
        let mut count = 0;
        unsafe {
            assert_eq!(
                ad_detector_from_bytes(bytes.as_ptr(), bytes.len(), threads, &mut d),
                AdStatus::Ok
            );
            // A low threshold so that decoding and suppression have work to do.
            assert_eq!(ad_detector_set_thresholds(d, 0.05, 0.45), AdStatus::Ok);
            let detect =
                |count: &mut usize| ad_detector_detect(d, &image, &camera, out_ptr, 300, count);
            // The first frame of a size sizes every buffer.
            assert_eq!(detect(&mut count), AdStatus::Ok);
            let before = allocations();
            for _ in 0..5 {
                assert_eq!(detect(&mut count), AdStatus::Ok);
            }
            let during = allocations() - before;
            assert!(count > 0, "some detections were decoded");
            assert_eq!(
                during, 0,
                "{threads} threads: {during} allocations in 5 detections"
            );
            ad_detector_free(d);
        }
    }
}
