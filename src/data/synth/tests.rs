//! Tests of the whole generator: determinism, the written layout, labels against the render,
//! and the distance distribution against KITTI's.

use super::kitti_stats::CAR_DISTANCE_PERCENTILES;
use super::*;
use crate::boxes::BBox;
use crate::camera::{distance, projected_bbox};
use crate::data::kitti::{read_calib, read_labels, Calib};

/// A fresh empty directory under the system's temporary directory.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anchordist-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_frame_depends_on_seed_and_index_alone() {
    let a = generate_frame(7, 3, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
    let b = generate_frame(7, 3, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
    assert_eq!(a, b);
    let c = generate_frame(7, 4, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
    assert_ne!(a.render.rgb, c.render.rgb);
    let d = generate_frame(8, 3, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
    assert_ne!(a.render.rgb, d.render.rgb);
    // The layout alone is the one the render used.
    assert_eq!(
        sample_layout(7, 3, &FrameCamera::kitti(320, 96)).unwrap(),
        a.layout
    );
}

#[test]
fn datasets_are_identical_on_one_and_two_threads_and_read_back() {
    let spec = DatasetSpec {
        frames: 6,
        seed: 21,
        width: 320,
        height: 96,
        focal_scale: 1.0,
        mount: super::camera::MountRange::KITTI,
        val_fraction: 0.5,
        sensor: SensorEffects::none(),
        detail: SceneDetail::default(),
    };
    let (one, two) = (temp_dir("synth-1"), temp_dir("synth-2"));
    let count = std::sync::atomic::AtomicUsize::new(0);
    let tick = || {
        count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let s1 = write_dataset(&one, &spec, &Threads::single(), &tick).unwrap();
    let s2 = write_dataset(&two, &spec, &Threads::new(Some(2)).unwrap(), &tick).unwrap();
    assert_eq!(s1, s2);
    assert_eq!(count.into_inner(), 12);
    assert_eq!((s1.frames, s1.train, s1.val), (6, 3, 3));
    let files = |root: &Path| -> Vec<(PathBuf, Vec<u8>)> {
        let mut out = Vec::new();
        for sub in [
            "training/image_2",
            "training/label_2",
            "training/calib",
            "ImageSets",
        ] {
            let mut names: Vec<_> = std::fs::read_dir(root.join(sub))
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            names.sort();
            for p in names {
                let rel = p.strip_prefix(root).unwrap().to_path_buf();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
        out
    };
    let f1 = files(&one);
    assert_eq!(f1.len(), 6 * 3 + 2);
    assert_eq!(f1, files(&two));
    let mut cars = 0;
    for i in 0..spec.frames {
        let frame = generate_frame(
            spec.seed,
            i as u64,
            &FrameCamera::kitti(spec.width, spec.height),
            &SceneDetail::default(),
        )
        .unwrap();
        let labels = read_labels(one.join(format!("training/label_2/{i:06}.txt"))).unwrap();
        assert_eq!(labels, frame.render.objects);
        let calib = read_calib(one.join(format!("training/calib/{i:06}.txt"))).unwrap();
        assert_eq!(calib, frame.calib);
        let png = image::open(one.join(format!("training/image_2/{i:06}.png"))).unwrap();
        assert_eq!(png.to_rgb8(), frame.image());
        cars += labels.iter().filter(|o| !o.is_dont_care()).count();
    }
    assert_eq!(cars, s1.cars);
    let train = std::fs::read_to_string(one.join("ImageSets/train.txt")).unwrap();
    let val = std::fs::read_to_string(one.join("ImageSets/val.txt")).unwrap();
    let mut all: Vec<&str> = train.lines().chain(val.lines()).collect();
    all.sort_unstable();
    assert_eq!(all, (0..6).map(|i| format!("{i:06}")).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(&one);
    let _ = std::fs::remove_dir_all(&two);
}

#[test]
fn other_mounts_move_the_scene_and_are_written_into_the_calib_files() {
    let mount = super::camera::MountRange {
        height: [1.0, 2.5],
        pitch: [-4f64.to_radians(), 4f64.to_radians()],
    };
    let spec = DatasetSpec {
        frames: 3,
        seed: 21,
        width: 320,
        height: 96,
        focal_scale: 1.0,
        mount,
        val_fraction: 0.5,
        sensor: SensorEffects::none(),
        detail: SceneDetail::default(),
    };
    let dir = temp_dir("synth-mount");
    write_dataset(&dir, &spec, &Threads::single(), &|| {}).unwrap();
    let camera = FrameCamera {
        mount,
        ..FrameCamera::kitti(320, 96)
    };
    let mut heights = Vec::new();
    for i in 0..3u64 {
        let frame = generate_frame(21, i, &camera, &SceneDetail::default()).unwrap();
        let pose = &frame.layout.pose;
        assert!((1.0..=2.5).contains(&pose.height), "{}", pose.height);
        assert!(pose.pitch.abs() <= (4.0f64 + 1.5).to_radians());
        heights.push(pose.height);
        let path = dir.join(format!("training/calib/{i:06}.txt"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains(&format!("camera_height: {}\n", pose.height)),
            "{text}"
        );
        assert!(
            text.contains(&format!("camera_pitch: {}\n", pose.pitch)),
            "{text}"
        );
        // KITTI's keys read as ever beside the mount's, which are read too.
        let read = read_calib(&path).unwrap();
        assert_eq!(
            read.mount,
            Some(crate::camera::Mount {
                height: pose.height,
                pitch: pose.pitch
            })
        );
        assert_eq!(
            Calib {
                mount: None,
                ..read
            },
            frame.calib
        );
        let kitti =
            generate_frame(21, i, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
        assert_ne!(kitti.render.rgb, frame.render.rgb);
        assert_eq!(
            kitti.layout.road, frame.layout.road,
            "the mount draws from its own stream"
        );
    }
    assert!(heights.windows(2).any(|w| w[0] != w[1]), "{heights:?}");
    // Ranges outside what can be rendered are refused, naming them.
    let low = FrameCamera {
        mount: super::camera::MountRange {
            height: [0.1, 1.0],
            ..mount
        },
        ..camera
    };
    let e = generate_frame(21, 0, &low, &SceneDetail::default()).unwrap_err();
    assert!(e.to_string().contains("camera heights"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sensor_effects_change_the_images_but_not_the_labels() {
    let spec = DatasetSpec {
        frames: 2,
        seed: 3,
        width: 320,
        height: 96,
        focal_scale: 1.0,
        mount: super::camera::MountRange::KITTI,
        val_fraction: 0.5,
        sensor: SensorEffects::none(),
        detail: SceneDetail::default(),
    };
    let (clean, camera) = (temp_dir("synth-clean"), temp_dir("synth-sensor"));
    write_dataset(&clean, &spec, &Threads::single(), &|| {}).unwrap();
    let with_sensor = DatasetSpec {
        sensor: SensorEffects::all(),
        detail: SceneDetail::default(),
        ..spec
    };
    write_dataset(&camera, &with_sensor, &Threads::single(), &|| {}).unwrap();
    for id in ["000000", "000001"] {
        let read = |root: &Path, dir: &str, ext: &str| {
            std::fs::read(root.join(format!("training/{dir}/{id}.{ext}"))).unwrap()
        };
        assert_eq!(
            read(&clean, "label_2", "txt"),
            read(&camera, "label_2", "txt")
        );
        assert_eq!(read(&clean, "calib", "txt"), read(&camera, "calib", "txt"));
        let image = |root: &Path| {
            image::open(root.join(format!("training/image_2/{id}.png")))
                .unwrap()
                .to_rgb8()
        };
        let (a, b) = (image(&clean), image(&camera));
        assert_eq!(a.dimensions(), b.dimensions());
        assert_ne!(a, b, "frame {id}: the sensor changed nothing");
    }
    let _ = std::fs::remove_dir_all(&clean);
    let _ = std::fs::remove_dir_all(&camera);
}

/// FNV-1a of a byte string.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Without scene details a frame is, bit for bit, the one the generator wrote before they
/// existed (the hash of the RGB bytes of commit 40ed977's frame), so that datasets and the
/// models trained on them stay reproducible.
#[test]
fn frames_without_scene_details_are_unchanged() {
    let frame =
        generate_frame(7, 3, &FrameCamera::kitti(320, 96), &SceneDetail::default()).unwrap();
    assert_eq!(fnv1a(&frame.render.rgb), FRAME_7_3_HASH);
}

/// See [`frames_without_scene_details_are_unchanged`].
const FRAME_7_3_HASH: u64 = 7892913286402966079;

/// Each scene detail changes the images of a few frames; shadows and textures change nothing
/// else (boundaries may hide cars, so they may change labels).
#[test]
fn each_scene_detail_changes_the_image_and_shadows_and_textures_keep_the_labels() {
    let details = SceneDetail::parse("shadows").unwrap();
    let textures = SceneDetail::parse("textures").unwrap();
    let boundaries = SceneDetail::parse("boundaries").unwrap();
    for (detail, keeps_labels) in [(details, true), (textures, true), (boundaries, false)] {
        let mut changed = 0;
        for index in 0..4 {
            let plain = generate_frame(
                5,
                index,
                &FrameCamera::kitti(320, 96),
                &SceneDetail::default(),
            )
            .unwrap();
            let rich = generate_frame(5, index, &FrameCamera::kitti(320, 96), &detail).unwrap();
            assert_eq!(plain.layout, rich.layout);
            assert_eq!(plain.calib, rich.calib);
            if keeps_labels {
                assert_eq!(
                    plain.render.objects,
                    rich.render.objects,
                    "{}",
                    detail.names()
                );
            }
            changed += usize::from(plain.render.rgb != rich.render.rgb);
        }
        assert!(
            changed >= 2,
            "{}: {changed} of 4 frames changed",
            detail.names()
        );
    }
}

#[test]
fn bad_specs_are_refused_with_a_reason() {
    let spec = DatasetSpec {
        frames: 1,
        seed: 0,
        width: 8,
        height: 96,
        focal_scale: 1.0,
        mount: super::camera::MountRange::KITTI,
        val_fraction: 0.5,
        sensor: SensorEffects::none(),
        detail: SceneDetail::default(),
    };
    let dir = temp_dir("synth-bad");
    let e = write_dataset(&dir, &spec, &Threads::single(), &|| {}).unwrap_err();
    assert!(e.to_string().contains("8x96"), "{e}");
    let spec = DatasetSpec {
        width: 320,
        val_fraction: 1.5,
        ..spec
    };
    let e = write_dataset(&dir, &spec, &Threads::single(), &|| {}).unwrap_err();
    assert!(e.to_string().contains("1.5"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pixel extent `[u_min, v_min, u_max, v_max]` of id `id` in a frame's id buffer.
fn pixel_extent(frame: &SynthFrame, id: u16) -> Option<[usize; 4]> {
    let w = frame.width as usize;
    let mut e: Option<[usize; 4]> = None;
    for (i, _) in frame
        .render
        .ids
        .iter()
        .enumerate()
        .filter(|(_, &x)| x == id)
    {
        let (u, v) = (i % w, i / w);
        e = Some(match e {
            None => [u, v, u, v],
            Some(e) => [e[0].min(u), e[1].min(v), e[2].max(u), e[3].max(v)],
        });
    }
    e
}

#[test]
fn boxes_are_the_extent_of_the_visible_pixels() {
    let mut checked = 0;
    for (index, (w, h)) in [(320, 96), (320, 96), (621, 188), (1242, 375)]
        .into_iter()
        .cycle()
        .take(24)
        .enumerate()
    {
        let frame = generate_frame(
            3,
            index as u64,
            &FrameCamera::kitti(w, h),
            &SceneDetail::default(),
        )
        .unwrap();
        let r = &frame.render;
        assert_eq!(r.objects.len(), r.object_ids.len());
        for (o, &id) in r.objects.iter().zip(&r.object_ids) {
            let e = pixel_extent(&frame, id).expect("a labelled car has visible pixels");
            let b = &o.bbox;
            let (mx, my) = (w as f32 - 1.0, h as f32 - 1.0);
            // Each side lies between the last visible pixel's centre and one pixel beyond
            // (the projection's exact edge), clipped to the image.
            let within = |side: f32, pixel: usize, out: f32, max: f32| {
                let p = pixel as f32;
                let (lo, hi) = if out < 0.0 {
                    (p - 1.0, p)
                } else {
                    (p, p + 1.0)
                };
                side >= lo.max(0.0) - 1e-3 && side <= hi.min(max) + 1e-3
            };
            assert!(within(b.left, e[0], -1.0, mx), "{b:?} {e:?}");
            assert!(within(b.top, e[1], -1.0, my), "{b:?} {e:?}");
            assert!(within(b.right, e[2], 1.0, mx), "{b:?} {e:?}");
            assert!(within(b.bottom, e[3], 1.0, my), "{b:?} {e:?}");
            if !o.is_dont_care() {
                assert!((0.0..=1.0).contains(&o.truncated));
                assert!((0..=2).contains(&o.occluded));
                // Truncation only where the box touches the border.
                let touches = b.left <= 0.0 || b.top <= 0.0 || b.right >= mx || b.bottom >= my;
                assert!(o.truncated == 0.0 || touches, "{o:?}");
                checked += 1;
            }
        }
    }
    assert!(checked > 30, "{checked}");
}

#[test]
fn unoccluded_untruncated_boxes_match_the_projected_3d_box() {
    let (w, h) = (1242, 375);
    let mut ious = Vec::new();
    for index in 0..12 {
        let frame =
            generate_frame(5, index, &FrameCamera::kitti(w, h), &SceneDetail::default()).unwrap();
        for o in &frame.render.objects {
            if o.is_dont_care() || o.truncated > 0.0 || o.occluded > 0 {
                continue;
            }
            let corners = crate::camera::box_corners(
                &o.dimensions,
                o.location.map(f64::from),
                o.rotation_y as f64,
            );
            let projected: BBox = projected_bbox(frame.calib.p2(), &corners, Some((w, h))).unwrap();
            ious.push(projected.iou(&o.bbox));
        }
    }
    ious.sort_by(f32::total_cmp);
    let median = ious[ious.len() / 2];
    eprintln!(
        "projected 3D box vs label, {} unoccluded untruncated cars: median IoU {median:.4}, min {:.4}",
        ious.len(),
        ious[0]
    );
    assert!(ious.len() >= 10 && median >= 0.98, "{median}");
}

/// The value of KITTI's piecewise-linear distance CDF at `d`.
fn kitti_cdf(d: f64) -> f64 {
    let p = &CAR_DISTANCE_PERCENTILES;
    if d <= p[0] {
        return 0.0;
    }
    for k in 0..100 {
        if d < p[k + 1] {
            return (k as f64 + (d - p[k]) / (p[k + 1] - p[k])) / 100.0;
        }
    }
    1.0
}

#[test]
fn distances_of_2000_sampled_frames_follow_kittis_histogram() {
    let mut d: Vec<f64> = (0..2000)
        .flat_map(|i| {
            sample_layout(17, i, &FrameCamera::kitti(1242, 375))
                .unwrap()
                .cars
        })
        .map(|c| distance(c.location))
        .collect();
    d.sort_by(f64::total_cmp);
    let n = d.len();
    let ks = d
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let f = kitti_cdf(x);
            (f - i as f64 / n as f64)
                .abs()
                .max((f - (i + 1) as f64 / n as f64).abs())
        })
        .fold(0.0, f64::max);
    eprintln!("{n} cars; decile: synthetic / KITTI (m)");
    for k in 1..10 {
        let (ours, kitti) = (d[k * n / 10], CAR_DISTANCE_PERCENTILES[10 * k]);
        eprintln!("  p{:<2} {ours:6.2} / {kitti:6.2}", 10 * k);
        assert!(
            (ours / kitti - 1.0).abs() < 0.15,
            "p{}: {ours} vs {kitti}",
            10 * k
        );
    }
    eprintln!("Kolmogorov-Smirnov distance {ks:.4}");
    assert!(n > 7000 && ks < 0.05, "{n} cars, KS {ks}");
}
