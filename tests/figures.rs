//! Each kind of figure the project writes, rendered from fixed data and saved as a PNG, then
//! read back and checked for what a reader needs: the expected size, text inside the legend
//! and labels, a legend that lines do not run through, labels that do not overlap, and a
//! bird's-eye legend that names only what is drawn.

use std::path::{Path, PathBuf};

use anchordist::detector::Detection;
use anchordist::eval::metrics::{binned_errors, DISTANCE_BIN_EDGES};
use anchordist::picture::draw::{Marker, Rect};
use anchordist::picture::figures::{error_against_distance, rmse_against_fps, Axis, SpeedPoint};
use anchordist::picture::plot::{lines_with_layout, Chart, Series};
use anchordist::picture::visualize::{annotate_with_labels, birds_eye, BevEstimate, Truth};
use image::{Rgb, RgbImage};

fn out_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("anchordist-figures-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Saves `img` as a PNG in `dir` and reads it back, checking its size on the way.
fn round_trip(img: &RgbImage, dir: &Path, name: &str) -> RgbImage {
    let path = dir.join(name);
    img.save(&path).expect("save png");
    let back = image::open(&path).expect("decode png").to_rgb8();
    assert_eq!(back.dimensions(), img.dimensions(), "{name}");
    back
}

fn pixels_in<'a>(img: &'a RgbImage, r: &Rect) -> impl Iterator<Item = Rgb<u8>> + 'a {
    let r = *r;
    (r.top.max(0)..=r.bottom.min(img.height() as i64 - 1)).flat_map(move |y| {
        (r.left.max(0)..=r.right.min(img.width() as i64 - 1))
            .map(move |x| *img.get_pixel(x as u32, y as u32))
    })
}

fn luminance(p: Rgb<u8>) -> f64 {
    0.299 * p.0[0] as f64 + 0.587 * p.0[1] as f64 + 0.114 * p.0[2] as f64
}

fn near(a: Rgb<u8>, b: Rgb<u8>, tolerance: i32) -> bool {
    (0..3).all(|k| (a.0[k] as i32 - b.0[k] as i32).abs() <= tolerance)
}

fn assert_apart(rects: &[Rect], what: &str) {
    for (i, a) in rects.iter().enumerate() {
        for b in &rects[i + 1..] {
            assert_eq!(a.overlap_area(b), 0, "{what}: {a:?} overlaps {b:?}");
        }
    }
}

#[test]
fn line_plot_has_an_opaque_legend_with_text_and_labels_apart() {
    let dir = out_dir("plot");
    let red = Rgb([220, 30, 30]);
    let blue = Rgb([30, 30, 220]);
    // Points in every corner, so that the legend cannot avoid them without room made above.
    let across: Vec<(f64, f64)> = (0..=20)
        .map(|i| (i as f64, 10.0 - (i as f64 - 10.0).abs()))
        .collect();
    let corners = [(0.0, 0.0), (0.0, 10.0), (20.0, 10.0), (20.0, 0.0)];
    let labels: Vec<String> = (0..corners.len()).map(|i| format!("k={i}")).collect();
    let series = [
        Series::new("a long series name (m)", &across, red, Marker::Circle),
        Series {
            labels: &labels,
            ..Series::new("corners", &corners, blue, Marker::Square)
        },
    ];
    let chart = Chart::new("a plot", "x (m)", "y (m)");
    let (img, layout) = lines_with_layout(&chart, &series);
    let img = round_trip(&img, &dir, "plot.png");
    assert_eq!(img.dimensions(), (chart.width, chart.height));
    let legend = layout.legend.expect("named series have a legend");
    assert!(
        layout.plot_area.overlap_area(&legend) == legend.width() * legend.height(),
        "the legend lies inside the plot area"
    );
    // Right of the line samples is the legend's text: dark ink on a light box, and no
    // series colour, so no line runs through it.
    let text_column = Rect::new(
        legend.left + 40,
        legend.top + 1,
        legend.right - 1,
        legend.bottom - 1,
    );
    let inside: Vec<Rgb<u8>> = pixels_in(&img, &text_column).collect();
    let dark = inside.iter().filter(|p| luminance(**p) < 100.0).count();
    let light = inside.iter().filter(|p| luminance(**p) > 230.0).count();
    assert!(dark > 40, "legend text drawn: {dark} dark pixels");
    assert!(
        light > inside.len() / 2,
        "legend background light: {light} of {}",
        inside.len()
    );
    assert!(
        !inside
            .iter()
            .any(|p| near(*p, red, 40) || near(*p, blue, 40)),
        "a series line shows through the legend"
    );
    // Every point label is placed, inside the plot area, apart from the others and the legend.
    assert_eq!(layout.point_labels.len(), corners.len());
    let mut boxes = layout.point_labels.clone();
    boxes.push(legend);
    assert_apart(&boxes, "point labels and legend");
    for r in &layout.point_labels {
        assert_eq!(
            layout.plot_area.overlap_area(r),
            r.width() * r.height(),
            "{r:?}"
        );
        assert!(
            pixels_in(&img, r).any(|p| luminance(p) < 100.0),
            "label text at {r:?}"
        );
    }
}

#[test]
fn evaluation_figures_render_at_their_size() {
    let dir = out_dir("eval");
    let pairs: Vec<([f64; 3], [f64; 3])> = (0..60)
        .map(|i| {
            let z = 3.0 + i as f64;
            ([0.0, 1.0, z], [0.2, 1.0, z * 1.04])
        })
        .collect();
    let model = binned_errors(pairs.iter().copied(), &DISTANCE_BIN_EDGES);
    let far_off = binned_errors(
        pairs
            .iter()
            .map(|(t, e)| (*t, [e[0] * 40.0, e[1], e[2] * 3.0])),
        &DISTANCE_BIN_EDGES,
    );
    for axis in [Axis::X, Axis::Z] {
        let img = error_against_distance("t", &[("model", &model), ("ipm", &far_off)], axis);
        assert_eq!(round_trip(&img, &dir, "error.png").dimensions(), (800, 480));
    }
    let point = |k, fps, rmse| SpeedPoint { k, fps, rmse };
    let img = rmse_against_fps(
        "t",
        &[
            (
                "a",
                vec![
                    point(3, 30.0, 3.0),
                    point(5, 28.0, 2.5),
                    point(9, 25.0, 2.4),
                ],
            ),
            ("b", vec![point(3, 31.0, 4.0), point(5, 29.0, 3.6)]),
        ],
    );
    assert_eq!(
        round_trip(&img, &dir, "rmse_fps.png").dimensions(),
        (800, 480)
    );
}

fn detection(bbox: [f64; 4], distance: f64) -> Detection {
    Detection {
        class: 0,
        score: 0.9,
        bbox,
        distance,
        distance_sigma: Some(distance * 0.05),
        position: [bbox[0] / 20.0 - 10.0, 1.0, distance],
    }
}

#[test]
fn annotated_frame_labels_do_not_collide() {
    let dir = out_dir("annotate");
    let frame = RgbImage::from_pixel(416, 128, Rgb([90, 100, 110]));
    // Overlapping neighbours, one at the top border, one at the right border.
    let detections = [
        detection([100.0, 50.0, 160.0, 90.0], 12.3),
        detection([120.0, 52.0, 180.0, 88.0], 18.0),
        detection([140.0, 54.0, 200.0, 86.0], 25.4),
        detection([160.0, 55.0, 210.0, 85.0], 31.0),
        detection([0.0, 0.0, 40.0, 30.0], 9.0),
        detection([380.0, 60.0, 415.0, 80.0], 40.1),
    ];
    let (img, labels) = annotate_with_labels(&frame, &detections);
    let img = round_trip(&img, &dir, "annotated.png");
    assert_eq!(img.dimensions(), frame.dimensions());
    assert_eq!(labels.len(), detections.len());
    assert_apart(&labels, "frame labels");
    for r in &labels {
        assert!(r.left >= 0 && r.top >= 0, "{r:?}");
        assert!(r.right < 416 && r.bottom < 128, "{r:?}");
        assert!(
            pixels_in(&img, r).any(|p| luminance(p) < 60.0),
            "label text at {r:?}"
        );
    }
    // The nearest object's label sits right above its box.
    assert_eq!((labels[0].left, labels[0].bottom), (100, 49));
}

#[test]
fn birds_eye_legend_names_only_what_is_drawn() {
    let dir = out_dir("bev");
    let truth_green = Rgb([0, 220, 90]);
    let sigma_orange = Rgb([255, 140, 60]);
    let estimate = |x, z| BevEstimate {
        position: [x, z],
        relative_sigma: None,
    };
    let estimates = [
        estimate(-3.0, 12.0),
        estimate(2.0, 25.0),
        estimate(5.0, 60.0),
    ];
    let without = round_trip(&birds_eye(&estimates, None, 20.0, 80.0), &dir, "bev.png");
    assert_eq!(without.dimensions(), (480, 640));
    assert!(
        !without.pixels().any(|p| near(*p, truth_green, 30)),
        "no truth given, yet something is drawn in the truth's colour"
    );
    assert!(
        !without.pixels().any(|p| near(*p, sigma_orange, 10)),
        "no sigma given, yet a sigma bar is drawn"
    );
    // A 10% sigma at 60 m: a bar 12 m long on the ray, +-48 px on the 80 m / 640 px view.
    let far = BevEstimate {
        relative_sigma: Some(0.1),
        ..estimates[2]
    };
    let with_sigma = round_trip(&birds_eye(&[far], None, 20.0, 80.0), &dir, "bev_sigma.png");
    let bar: Vec<u32> = with_sigma
        .enumerate_pixels()
        .filter(|(x, _, p)| *x > 200 && near(**p, sigma_orange, 10))
        .map(|(_, y, _)| y)
        .collect();
    let (top, bottom) = (bar.iter().min().unwrap(), bar.iter().max().unwrap());
    assert!(
        (bottom - top).abs_diff(96) <= 3,
        "bar from row {top} to {bottom}"
    );
    let legend = Rect::new(0, 0, 160, 60);
    assert!(
        pixels_in(&with_sigma, &legend).any(|p| near(p, sigma_orange, 10)),
        "the legend shows the sigma bar"
    );
    let truth = [[-3.5, 13.0], [2.5, 24.0], [4.0, 58.0]];
    let pairs = [(0, 0), (1, 1), (2, 2), (7, 9)];
    let with = birds_eye(
        &estimates,
        Some(Truth {
            positions: &truth,
            pairs: &pairs,
        }),
        20.0,
        80.0,
    );
    let with = round_trip(&with, &dir, "bev_truth.png");
    let legend = Rect::new(0, 0, 120, 60);
    assert!(
        pixels_in(&with, &legend).any(|p| near(p, truth_green, 30)),
        "the legend shows the truth's mark"
    );
    // The ring labels are light text on the dark view.
    let ring_label = Rect::new(0, 555, 50, 575);
    assert!(
        pixels_in(&with, &ring_label).any(|p| luminance(p) > 180.0),
        "ring label readable"
    );
}

#[path = "support/binary.rs"]
mod binary;

#[test]
fn detect_draws_no_truth_where_it_has_none() {
    let dir = out_dir("detect");
    let _ = std::fs::remove_dir_all(dir.join("out"));
    let plain = anchordist::data::synth::SceneDetail::default();
    let frame = anchordist::data::synth::generate_frame(
        778,
        0,
        &anchordist::data::synth::FrameCamera::kitti(1242, 375),
        &plain,
    )
    .expect("a frame");
    let image = dir.join("frame.png");
    frame.image().save(&image).expect("save frame");
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/synth-car-k5-mult0.25-416x128.adw"
    );
    let out = dir.join("out");
    let run = binary::run([
        "detect",
        "--weights",
        model,
        "--image",
        image.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(run.ok(), "{}", run.text());
    let annotated = image::open(out.join("frame.png"))
        .expect("annotated png")
        .to_rgb8();
    assert_eq!(annotated.dimensions(), (1242, 375));
    let amber = Rgb([255, 200, 0]);
    assert!(
        annotated.pixels().any(|p| *p == amber),
        "no box drawn: {}",
        run.text()
    );
    let bev = image::open(out.join("frame_bev.png"))
        .expect("bev png")
        .to_rgb8();
    assert_eq!(bev.dimensions(), (480, 640));
    assert!(bev.pixels().any(|p| *p == amber), "no estimate drawn");
    assert!(
        !bev.pixels().any(|p| near(*p, Rgb([0, 220, 90]), 30)),
        "detect's bird's-eye view shows a truth it does not have"
    );
}
