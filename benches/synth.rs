//! Synthetic frame generation at KITTI's 1242x375 on one core (issue: at least 20 frames/s),
//! rendering only and rendering plus PNG encoding as `anchordist synth` writes it.

use anchordist::data::synth::{generate_frame, FrameCamera, SceneDetail};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 20)]
fn render_1242x375(bencher: divan::Bencher) {
    let mut index = 0;
    bencher.bench_local(|| {
        index += 1;
        generate_frame(
            7,
            index,
            &FrameCamera::kitti(1242, 375),
            &SceneDetail::default(),
        )
        .unwrap()
    });
}

#[divan::bench(sample_count = 20)]
fn render_and_encode_png_1242x375(bencher: divan::Bencher) {
    let mut index = 0;
    let dir = std::env::temp_dir().join(format!("anchordist-synth-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("frame.png");
    bencher.bench_local(|| {
        index += 1;
        let frame = generate_frame(
            7,
            index,
            &FrameCamera::kitti(1242, 375),
            &SceneDetail::default(),
        )
        .unwrap();
        anchordist::data::synth::write_png(&path, &frame.render.rgb, frame.width, frame.height)
            .unwrap();
    });
    std::fs::remove_dir_all(&dir).unwrap();
}
