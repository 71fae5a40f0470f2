//! Datasets, images and the batch loader on small KITTI-layout folders written by the tests:
//! every bad-input case gets its clear error, and batches are the same for a seed whatever the
//! thread count.

use std::path::{Path, PathBuf};

use anchordist::boxes::{BBox, Dimensions, ObjectClass};
use anchordist::camera::{box_corners, projected_bbox, DistanceTo};
use anchordist::data::augment::{AugmentConfig, Chance, InputSize};
use anchordist::data::dataset::{
    image_size, Dataset, DatasetConfig, IgnoreKind, IgnoreRegion, ImageLimits,
};
use anchordist::data::kitti::{write_calib, write_labels, Calib, Object};
use anchordist::data::loader::{Batch, Loader, LoaderConfig};
use image::{Rgb, RgbImage};

/// KITTI's P2 of frame 000000, scaled to a 128x40 image so that the test images stay tiny.
fn calib(width: u32) -> Calib {
    let s = width as f64 / 1242.0;
    let p2 = anchordist::camera::scale_projection(&anchordist::camera::KITTI_P2, s, s);
    let eye3x4 = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    Calib {
        p: [p2, p2, p2, p2],
        r0_rect: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        tr_velo_to_cam: eye3x4,
        tr_imu_to_velo: eye3x4,
        mount: None,
    }
}

const WIDTH: u32 = 128;
const HEIGHT: u32 = 40;

/// An object of `class` whose 2D box is the exact projection of its 3D box.
fn object(class: ObjectClass, location: [f32; 3], rotation_y: f32) -> Object {
    let dimensions = Dimensions {
        height: 1.5,
        width: 1.6,
        length: 3.9,
    };
    let corners = box_corners(&dimensions, location.map(f64::from), rotation_y.into());
    let bbox = projected_bbox(calib(WIDTH).p2(), &corners, Some((WIDTH, HEIGHT))).unwrap();
    Object {
        class: class.name().to_string(),
        truncated: 0.0,
        occluded: 0,
        alpha: 0.0,
        bbox,
        dimensions,
        location,
        rotation_y,
        score: None,
    }
}

fn dont_care(left: f32, right: f32) -> Object {
    Object {
        class: "DontCare".into(),
        truncated: -1.0,
        occluded: -1,
        alpha: -10.0,
        bbox: BBox {
            left,
            top: 10.0,
            right,
            bottom: 20.0,
        },
        dimensions: Dimensions {
            height: -1.0,
            width: -1.0,
            length: -1.0,
        },
        location: [-1000.0, -1000.0, -1000.0],
        rotation_y: -10.0,
        score: None,
    }
}

/// A fresh folder under the system's temporary directory, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("anchordist-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for sub in ["image_2", "label_2", "calib"] {
            std::fs::create_dir_all(dir.join("training").join(sub)).unwrap();
        }
        TempDir(dir)
    }

    fn file(&self, sub: &str, name: &str) -> PathBuf {
        self.0.join("training").join(sub).join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A picture whose left half is dark and right half bright, with a per-frame tint, so that a
/// flip and the frame order are both visible in the pixels.
fn picture(tint: u8) -> RgbImage {
    RgbImage::from_fn(WIDTH, HEIGHT, |x, _| {
        if x < WIDTH / 2 {
            Rgb([tint, 10, 10])
        } else {
            Rgb([tint, 240, 240])
        }
    })
}

/// Writes frames `000000..n` with a Car, a Van, a Pedestrian and a DontCare each.
fn write_frames(dir: &TempDir, n: usize) {
    for i in 0..n {
        let id = format!("{i:06}");
        let z = 8.0 + 3.0 * i as f32;
        let objects = [
            object(ObjectClass::Car, [-1.0, 1.6, z], 0.3),
            object(ObjectClass::Van, [3.0, 1.6, z + 10.0], -1.2),
            object(ObjectClass::Pedestrian, [1.0, 1.6, 15.0], 1.0),
            dont_care(2.0, 9.0),
        ];
        write_labels(dir.file("label_2", &format!("{id}.txt")), &objects).unwrap();
        write_calib(dir.file("calib", &format!("{id}.txt")), &calib(WIDTH)).unwrap();
        picture(20 * i as u8)
            .save(dir.file("image_2", &format!("{id}.png")))
            .unwrap();
    }
}

fn open(dir: &TempDir, config: DatasetConfig) -> Dataset {
    Dataset::open(&dir.0, None, config).unwrap()
}

#[test]
fn class_filter_keeps_targets_and_turns_dont_care_and_neighbours_into_ignore_regions() {
    let dir = TempDir::new("filter");
    write_frames(&dir, 1);
    let cars = open(&dir, DatasetConfig::default())
        .labels("000000")
        .unwrap();
    assert_eq!(cars.objects.len(), 1);
    assert_eq!(cars.objects[0].class, "Car");
    assert_eq!(
        cars.ignore.len(),
        2,
        "DontCare and the Van (Car's neighbour)"
    );
    assert_eq!(cars.all.len(), 4);
    let people = open(
        &dir,
        DatasetConfig {
            classes: vec![ObjectClass::Pedestrian, ObjectClass::Cyclist],
            neighbours_as_ignore: false,
            ..DatasetConfig::default()
        },
    )
    .labels("000000")
    .unwrap();
    assert_eq!(people.objects.len(), 1);
    assert_eq!(people.objects[0].class, "Pedestrian");
    assert_eq!(
        people.ignore,
        vec![IgnoreRegion {
            bbox: dont_care(2.0, 9.0).bbox,
            kind: IgnoreKind::DontCare
        }]
    );
    assert_eq!(
        cars.ignore.iter().map(|r| r.kind).collect::<Vec<_>>(),
        [IgnoreKind::Neighbour, IgnoreKind::DontCare],
        "in the label file's order"
    );
}

#[test]
fn missing_calib_image_and_folders_are_named() {
    let dir = TempDir::new("missing");
    write_frames(&dir, 2);
    std::fs::remove_file(dir.file("calib", "000000.txt")).unwrap();
    std::fs::remove_file(dir.file("image_2", "000001.png")).unwrap();
    let ds = open(&dir, DatasetConfig::default());
    let e = ds.load("000000").unwrap_err().to_string();
    assert!(
        e.ends_with("training/calib/000000.txt: calib file not found"),
        "{e}"
    );
    let e = ds.load("000001").unwrap_err().to_string();
    assert!(
        e.ends_with("training/image_2/000001.png: image not found"),
        "{e}"
    );
    let e = Dataset::open(&dir.0.join("nowhere"), None, DatasetConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("nowhere/label_2: label_2 folder"), "{e}");
    let e = Dataset::open(
        &dir.0,
        Some(&dir.0.join("val.txt")),
        DatasetConfig::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.ends_with("val.txt: split file not found"), "{e}");
}

#[test]
fn split_files_select_frames_in_order_and_bad_lines_are_named() {
    let dir = TempDir::new("split");
    write_frames(&dir, 3);
    let split = dir.0.join("split.txt");
    std::fs::write(&split, "000002\n\n000000\n").unwrap();
    let ds = Dataset::open(&dir.0, Some(&split), DatasetConfig::default()).unwrap();
    assert_eq!(ds.frames(), ["000002", "000000"]);
    std::fs::write(&split, "000002\n../etc/passwd\n").unwrap();
    let e = Dataset::open(&dir.0, Some(&split), DatasetConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.ends_with("split.txt:2: expected a frame id (letters, digits, `_` or `-`), found \"../etc/passwd\""),
        "{e}"
    );
}

#[test]
fn bad_frames_are_skipped_and_counted_by_default_and_fail_in_strict_mode() {
    let dir = TempDir::new("policy");
    write_frames(&dir, 3);
    let label = dir.file("label_2", "000001.txt");
    let text = std::fs::read_to_string(&label).unwrap();
    let broken: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 1 {
                l.replacen(" 1.6 ", " NaN ", 1)
            } else {
                l.to_string()
            }
        })
        .collect();
    std::fs::write(&label, broken.join("\n")).unwrap();
    let (frames, bad) = open(&dir, DatasetConfig::default()).all_labels().unwrap();
    let ids: Vec<&str> = frames.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(ids, ["000000", "000002"]);
    assert_eq!(bad.len(), 1);
    let (id, reason) = &bad.skipped[0];
    assert_eq!(id, "000001");
    assert!(
        reason.ends_with("000001.txt:2: field 10 (width) is not finite: \"NaN\""),
        "{reason}"
    );
    assert_eq!(
        bad.warnings(5)[0],
        format!("warning: skipped frame 000001: {reason}")
    );
    let strict = DatasetConfig {
        strict: true,
        ..DatasetConfig::default()
    };
    let e = open(&dir, strict).all_labels().unwrap_err().to_string();
    assert_eq!(&e, reason);
}

#[path = "support/hostile_files.rs"]
mod hostile_files;
use hostile_files::png_header_only;

#[test]
fn oversized_and_corrupt_images_are_refused_with_their_file_named() {
    let dir = TempDir::new("images");
    write_frames(&dir, 3);
    let huge = dir.file("image_2", "000000.png");
    std::fs::write(&huge, png_header_only(100_000, 100_000)).unwrap();
    let ds = open(&dir, DatasetConfig::default());
    let e = ds.load("000000").unwrap_err().to_string();
    assert!(
        e.ends_with("000000.png: image is 100000x100000, larger than the limit of 4096x4096"),
        "{e}"
    );
    // The limit is configurable, and checked on width and height separately.
    let small = ImageLimits {
        max_width: 100,
        ..ImageLimits::default()
    };
    let e = image_size(&dir.file("image_2", "000001.png"), &small)
        .unwrap_err()
        .to_string();
    assert!(
        e.ends_with("image is 128x40, larger than the limit of 100x4096"),
        "{e}"
    );
    let bytes = ImageLimits {
        max_bytes: 10,
        ..ImageLimits::default()
    };
    let e = image_size(&dir.file("image_2", "000001.png"), &bytes)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bytes, more than the limit of 10 bytes"), "{e}");
    assert_eq!(
        image_size(&dir.file("image_2", "000001.png"), &ImageLimits::default()).unwrap(),
        (WIDTH, HEIGHT)
    );
    // A header that fits the limits but no pixel data, and plain garbage.
    std::fs::write(dir.file("image_2", "000001.png"), png_header_only(64, 32)).unwrap();
    std::fs::write(dir.file("image_2", "000002.png"), b"not a png at all").unwrap();
    for id in ["000001", "000002"] {
        let e = ds.load(id).unwrap_err().to_string();
        assert!(e.contains(&format!("{id}.png: cannot decode image")), "{e}");
    }
}

#[test]
fn jpeg_frames_are_found_read_and_limited_like_png_ones() {
    let dir = TempDir::new("jpeg");
    write_frames(&dir, 3);
    // Frame 000001 as a JPEG (written by the image crate's encoder), 000002 as a `.JPEG`.
    for (id, name) in [("000001", "000001.jpg"), ("000002", "000002.jpeg")] {
        std::fs::remove_file(dir.file("image_2", &format!("{id}.png"))).unwrap();
        picture(99).save(dir.file("image_2", name)).unwrap();
    }
    let ds = open(&dir, DatasetConfig::default());
    assert_eq!(ds.image_path("000001"), dir.file("image_2", "000001.jpg"));
    assert_eq!(ds.image_path("000002"), dir.file("image_2", "000002.jpeg"));
    for id in ["000000", "000001", "000002"] {
        let frame = ds.load(id).unwrap();
        assert_eq!(frame.image.dimensions(), (WIDTH, HEIGHT), "{id}");
    }
    // JPEG is lossy: the halves stay dark and bright.
    let frame = ds.load("000001").unwrap();
    assert!(frame.image.get_pixel(4, 20)[1] < 60 && frame.image.get_pixel(WIDTH - 4, 20)[1] > 190);

    // The size limits hold for JPEG headers too, and the error names the file.
    let small = ImageLimits {
        max_width: 100,
        ..ImageLimits::default()
    };
    let e = image_size(&dir.file("image_2", "000001.jpg"), &small)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("000001.jpg")
            && e.ends_with("image is 128x40, larger than the limit of 100x4096"),
        "{e}"
    );
    // A broken JPEG is an error naming it, not a panic.
    std::fs::write(
        dir.file("image_2", "000001.jpg"),
        b"\xff\xd8\xff\xe0 truncated",
    )
    .unwrap();
    let e = ds.load("000001").unwrap_err().to_string();
    assert!(e.contains("000001.jpg"), "{e}");

    // Without labels, the frames are every image's stem, whatever its format.
    std::fs::remove_dir_all(dir.0.join("training/label_2")).unwrap();
    assert_eq!(
        open(&dir, DatasetConfig::default()).frames(),
        ["000000", "000001", "000002"]
    );
}

fn loader_config(seed: u64, decode_threads: usize) -> LoaderConfig {
    LoaderConfig {
        batch_size: 3,
        sizes: vec![
            InputSize::new(64, 32).unwrap(),
            InputSize::new(96, 32).unwrap(),
        ],
        augment: AugmentConfig {
            flip: Chance {
                probability: 0.5,
                strength: 0.0,
            },
            ..AugmentConfig::default()
        },
        seed,
        decode_threads,
        ..LoaderConfig::default()
    }
}

fn epoch(dir: &TempDir, config: LoaderConfig, epoch: u64) -> Vec<Batch> {
    let loader = Loader::new(open(dir, DatasetConfig::default()), config).unwrap();
    loader.epoch(epoch).unwrap().map(|b| b.unwrap()).collect()
}

#[test]
fn the_frame_cache_changes_no_batch_and_keeps_to_its_budget() {
    let dir = TempDir::new("cache");
    write_frames(&dir, 5);
    let uncached = Loader::new(open(&dir, DatasetConfig::default()), loader_config(4, 2)).unwrap();
    // Room for every frame at both sizes, and room for only some.
    for budget in [1 << 20, 3 * 64 * 32 * 4 * 3] {
        let config = LoaderConfig {
            cache_bytes: budget,
            ..loader_config(4, 2)
        };
        let cached = Loader::new(open(&dir, DatasetConfig::default()), config).unwrap();
        for e in 0..3 {
            let want: Vec<Batch> = uncached.epoch(e).unwrap().map(|b| b.unwrap()).collect();
            let got: Vec<Batch> = cached.epoch(e).unwrap().map(|b| b.unwrap()).collect();
            assert_eq!(got, want, "budget {budget}, epoch {e}");
        }
    }
}

#[test]
fn batches_are_the_same_for_a_seed_whatever_the_thread_count() {
    let dir = TempDir::new("determinism");
    write_frames(&dir, 7);
    let one = epoch(&dir, loader_config(11, 1), 0);
    let three = epoch(&dir, loader_config(11, 3), 0);
    assert_eq!(one, three);
    assert_eq!(one.len(), 3, "7 frames in batches of 3");
    assert_eq!(one.iter().map(|b| b.images.n()).sum::<usize>(), 7);
    for b in &one {
        let [n, c, h, w] = b.images.shape();
        assert_eq!((n, c), (b.targets.len(), 3));
        assert_eq!((w as u32, h as u32), (b.size.width(), b.size.height()));
    }
    let order = |batches: &[Batch]| -> Vec<String> {
        batches
            .iter()
            .flat_map(|b| b.targets.iter().map(|t| t.frame.clone()))
            .collect()
    };
    assert_ne!(order(&one), order(&epoch(&dir, loader_config(12, 1), 0)));
    assert_ne!(order(&one), order(&epoch(&dir, loader_config(11, 1), 1)));
}

#[test]
fn targets_follow_resizing_and_flips_and_keep_their_distances() {
    let dir = TempDir::new("targets");
    write_frames(&dir, 4);
    let ds = open(&dir, DatasetConfig::default());
    let mut flips = 0;
    for b in (0..4).flat_map(|e| epoch(&dir, loader_config(3, 1), e)) {
        let (w, h) = (b.size.width() as usize, b.size.height() as usize);
        for (i, t) in b.targets.iter().enumerate() {
            let car = &ds.labels(&t.frame).unwrap().objects[0];
            let target = &t.objects[0];
            // The box is the projection of the (possibly mirrored) 3D box with the returned
            // projection: labels, pixels and camera agree after resizing and flipping.
            let corners = box_corners(
                &target.dimensions,
                target.location.map(f64::from),
                target.rotation_y.into(),
            );
            let p = projected_bbox(&t.projection, &corners, None).unwrap();
            for (a, e) in [
                (p.left, target.bbox.left),
                (p.right, target.bbox.right),
                (p.top, target.bbox.top),
                (p.bottom, target.bbox.bottom),
            ] {
                assert!(
                    (a - e).abs() < 1e-3,
                    "{}: {p:?} vs {:?}",
                    t.frame,
                    target.bbox
                );
            }
            let loc = car.location.map(f64::from);
            let d = anchordist::camera::object_distance(
                loc,
                car.dimensions.height.into(),
                DistanceTo::BottomCentre,
            );
            assert!((target.distance as f64 - d).abs() < 1e-5);
            assert_eq!(t.ignore.len(), 2);
            // Left half dark, right half bright (green channel, row 0), unless flipped or
            // inverted.
            let green = &b.images.image(i)[w * h..2 * w * h];
            let bright_right = green[0] < green[w - 1];
            let a = t.augmentation;
            assert_eq!(bright_right, a.flip == a.invert, "{}: {a:?}", t.frame);
            if a.flip {
                flips += 1;
                assert_eq!(target.location[0], -car.location[0]);
            } else {
                assert_eq!(target.location, car.location);
            }
        }
    }
    assert!(flips > 3 && flips < 13, "{flips} of 16 flipped at p = 0.5");
}

#[test]
fn targets_follow_zooms_and_keep_their_distances_while_the_camera_takes_the_focal_length() {
    let dir = TempDir::new("zoom");
    write_frames(&dir, 5);
    let ds = open(&dir, DatasetConfig::default());
    let config = |seed| LoaderConfig {
        augment: AugmentConfig {
            zoom: Chance {
                probability: 1.0,
                strength: 4.0,
            },
            ..loader_config(seed, 1).augment
        },
        ..loader_config(seed, 1)
    };
    let (mut kept, mut cut, mut nearer, mut wider) = (0, 0, 0, 0);
    for b in (0..20).flat_map(|e| epoch(&dir, config(5), e)) {
        let (w, h) = (b.size.width(), b.size.height());
        for t in &b.targets {
            let zoom = t.augmentation.zoom.expect("p = 1 zooms every image");
            let car = &ds.labels(&t.frame).unwrap().objects[0];
            // The camera's focal length grows by the zoom's factor, over the resize's, and
            // the horizon (the principal point's row) stays.
            let sy = f64::from(h) / f64::from(HEIGHT);
            let resized_fy = calib(WIDTH).p2()[5] * sy;
            assert!((t.intrinsics.fy / resized_fy - zoom.scale).abs() < 1e-9);
            let resized_cy = anchordist::camera::scale_coordinate(calib(WIDTH).p2()[6], sy);
            assert!((t.intrinsics.cy - resized_cy).abs() < 1e-9, "{zoom:?}");
            if zoom.scale > 1.0 {
                nearer += 1;
            } else {
                wider += 1;
            }
            let location = match t.augmentation.flip {
                true => anchordist::camera::mirror_point(car.location.map(f64::from)),
                false => car.location.map(f64::from),
            };
            let rotation_y = match t.augmentation.flip {
                true => anchordist::camera::mirror_angle(car.rotation_y.into()),
                false => car.rotation_y.into(),
            };
            let corners = box_corners(&car.dimensions, location, rotation_y);
            let whole = projected_bbox(&t.projection, &corners, None).unwrap();
            let seen = projected_bbox(&t.projection, &corners, Some((w, h)));
            match t.objects.first() {
                Some(target) => {
                    // Kept: its box is the projection of its 3D box, clipped to the input,
                    // and its distance is the label's.
                    kept += 1;
                    let seen = seen.expect("a kept object is in view");
                    for (a, e) in [
                        (seen.left, target.bbox.left),
                        (seen.right, target.bbox.right),
                        (seen.top, target.bbox.top),
                        (seen.bottom, target.bbox.bottom),
                    ] {
                        assert!((a - e).abs() < 1e-3, "{}: {seen:?} vs {target:?}", t.frame);
                    }
                    let d = anchordist::camera::object_distance(
                        car.location.map(f64::from),
                        car.dimensions.height.into(),
                        DistanceTo::BottomCentre,
                    );
                    assert!((f64::from(target.distance) - d).abs() < 1e-5);
                }
                None => {
                    // Cut: less than half of it is left, and that part is ignored.
                    cut += 1;
                    let area = |b: &BBox| (b.right - b.left) * (b.bottom - b.top);
                    let left = seen.map_or(0.0, |b| area(&b) / area(&whole));
                    assert!(left < 0.5 + 1e-3, "{}: {left} of the car in view", t.frame);
                    if let Some(seen) = seen.filter(|b| area(b) > 0.0) {
                        assert!(
                            t.ignore.iter().any(|r| r.kind == IgnoreKind::DontCare
                                && (r.bbox.left - seen.left).abs() < 1e-3
                                && (r.bbox.right - seen.right).abs() < 1e-3),
                            "{}: the cut car is not ignored: {:?}",
                            t.frame,
                            t.ignore
                        );
                    }
                }
            }
        }
    }
    assert!(kept > 5 && cut > 0, "kept {kept}, cut {cut}");
    assert!(nearer > 3 && wider > 3, "nearer {nearer}, wider {wider}");
}

#[test]
fn a_bad_frame_is_left_out_of_its_batch_and_counted_once() {
    let dir = TempDir::new("loader-bad");
    write_frames(&dir, 4);
    std::fs::remove_file(dir.file("calib", "000002.txt")).unwrap();
    let allowing = LoaderConfig {
        max_bad_frames: 0.25,
        ..loader_config(5, 2)
    };
    let loader = Loader::new(open(&dir, DatasetConfig::default()), allowing).unwrap();
    for e in 0..2 {
        let n: usize = loader
            .epoch(e)
            .unwrap()
            .map(|b| b.unwrap().images.n())
            .sum();
        assert_eq!(n, 3);
    }
    let bad = loader.bad_frames();
    assert_eq!(bad.len(), 1);
    assert!(bad.skipped[0]
        .1
        .ends_with("000002.txt: calib file not found"));
    let strict = DatasetConfig {
        strict: true,
        ..DatasetConfig::default()
    };
    let loader = Loader::new(open(&dir, strict), loader_config(5, 2)).unwrap();
    let results: Vec<_> = loader.epoch(0).unwrap().collect();
    let e = results.last().unwrap().as_ref().unwrap_err().to_string();
    assert!(e.ends_with("000002.txt: calib file not found"), "{e}");
    // More than the fraction allowed (by default 1%, here one of four): the epoch ends with
    // an error naming the frame and its reason.
    let loader = Loader::new(open(&dir, DatasetConfig::default()), loader_config(5, 2)).unwrap();
    let results: Vec<_> = loader.epoch(0).unwrap().collect();
    let e = results.last().unwrap().as_ref().unwrap_err().to_string();
    assert!(
        e.starts_with("1 of 4 frames are bad, more than the 1.000% allowed")
            && e.contains("frame 000002: ")
            && e.ends_with("000002.txt: calib file not found"),
        "{e}"
    );
}

#[test]
fn loader_refuses_what_it_cannot_do() {
    let dir = TempDir::new("loader-config");
    write_frames(&dir, 1);
    let make = |config| Loader::new(open(&dir, DatasetConfig::default()), config);
    let zero = LoaderConfig {
        batch_size: 0,
        ..LoaderConfig::default()
    };
    assert_eq!(
        make(zero).err().unwrap().to_string(),
        "batch size must be at least 1"
    );
    let no_sizes = LoaderConfig {
        sizes: vec![],
        ..LoaderConfig::default()
    };
    assert!(make(no_sizes).is_err());
    let empty = Dataset::open(
        &dir.0,
        Some(Path::new("/dev/null")),
        DatasetConfig::default(),
    );
    assert_eq!(
        empty.err().unwrap().to_string(),
        "/dev/null: the dataset has no frames"
    );
}

/// Runs the `anchordist` binary; returns (success, stdout, stderr).
fn anchordist(args: &[&str]) -> (bool, String, String) {
    let run = binary::run(args);
    (run.ok(), run.stdout, run.stderr)
}

#[path = "support/binary.rs"]
mod binary;

#[test]
fn dataset_stats_counts_warns_about_bad_frames_and_fails_on_them_when_strict() {
    let dir = TempDir::new("cli-stats");
    write_frames(&dir, 3);
    std::fs::write(dir.file("label_2", "000002.txt"), "Car 0 0 1\n").unwrap();
    let data = dir.0.to_str().unwrap();
    let png = dir.0.join("stats.png");
    let (ok, stdout, stderr) = anchordist(&[
        "dataset",
        "stats",
        "--data",
        data,
        "--png",
        png.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("3 frames listed, 2 read, 1 skipped"),
        "{stdout}"
    );
    for line in [
        "  Car                   2",
        "  Van                   2",
        "  DontCare              2",
        "selected classes Car: 2 objects",
    ] {
        assert!(stdout.contains(line), "{line:?} in\n{stdout}");
    }
    assert!(
        stderr.contains("warning: skipped frame 000002: ")
            && stderr.contains("000002.txt:1: expected 15 fields (16 with a score), found 4"),
        "{stderr}"
    );
    assert_eq!(
        image_size(&png, &ImageLimits::default()).unwrap(),
        (1280, 800)
    );
    let (ok, _, stderr) = anchordist(&["dataset", "stats", "--data", data, "--strict"]);
    assert!(!ok);
    assert!(
        stderr.starts_with("error: ") && stderr.contains("000002.txt:1: expected 15 fields"),
        "{stderr}"
    );
    let (ok, _, stderr) = anchordist(&["dataset", "stats", "--data", data, "--classes", "Bus"]);
    assert!(
        !ok && stderr.contains("\"Bus\" is not a KITTI class"),
        "{stderr}"
    );
}

#[test]
fn dataset_show_writes_a_contact_sheet_of_the_frames_that_load() {
    let dir = TempDir::new("cli-show");
    write_frames(&dir, 3);
    std::fs::remove_file(dir.file("image_2", "000001.png")).unwrap();
    let out = dir.0.join("sheet.png");
    let (ok, stdout, stderr) = anchordist(&[
        "dataset",
        "show",
        "--data",
        dir.0.to_str().unwrap(),
        "--frames",
        "2",
        "--columns",
        "1",
        "--tile-width",
        "256",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("(2 frames, "), "{stdout}");
    assert!(stderr.contains("000001.png: image not found"), "{stderr}");
    let sheet = image::open(&out).unwrap().to_rgb8();
    assert_eq!(sheet.width(), 256 + 2 * 8);
    // The Car's box is drawn in its class colour.
    let car = anchordist::picture::sheet::class_color(ObjectClass::Car);
    assert!(sheet.pixels().filter(|p| **p == car).count() > 100);
    let (ok, _, stderr) = anchordist(&[
        "dataset",
        "show",
        "--data",
        dir.0.to_str().unwrap(),
        "--frames",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !ok && stderr.contains("--frames must be 1..=256, got 0"),
        "{stderr}"
    );
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::with_cases(32))]

    /// Arbitrary bytes as an image, or a PNG signature and header followed by arbitrary bytes,
    /// or arbitrary text as a split file: an error or a picture, never a panic.
    #[test]
    fn arbitrary_image_and_split_files_never_panic(
        bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..256),
        width in 0u32..5000,
        height in 0u32..5000,
        split in ".{0,200}",
    ) {
        let dir = TempDir::new("fuzz");
        let path = dir.0.join("frame.png");
        let mut png = png_header_only(width, height);
        png.truncate(33); // signature and IHDR only
        png.extend_from_slice(&bytes);
        for contents in [&bytes, &png] {
            std::fs::write(&path, contents).unwrap();
            if let Err(e) = anchordist::data::dataset::read_image(&path, &ImageLimits::default()) {
                proptest::prop_assert!(e.to_string().contains("frame.png"), "{e}");
            }
        }
        let split_path = dir.0.join("split.txt");
        std::fs::write(&split_path, &split).unwrap();
        if let Err(e) = anchordist::data::dataset::read_split(&split_path, anchordist::data::dataset::Repeats::Refused) {
            proptest::prop_assert!(e.to_string().contains("split.txt:"), "{e}");
        }
    }
}
