//! Pictures of detections: boxes with distances drawn on the image, and a bird's-eye view of
//! estimated (and, when known, true) positions.

use image::{Rgb, RgbImage};

use std::path::Path;

use crate::camera::{centre, Intrinsics};
use crate::data::dataset::Frame;
use crate::detector::{DetectError, Detection, Detector};
use crate::files::{write_png, FileError};
use crate::picture::draw::{self, Rect};
use crate::picture::plot::nice_ticks;
use crate::picture::text::{self, LabelColors, LabelPlacer, Style};

const ESTIMATE: Rgb<u8> = Rgb([255, 200, 0]);
const SIGMA_BAR: Rgb<u8> = Rgb([255, 140, 60]);
const TRUTH: Rgb<u8> = Rgb([0, 220, 90]);
const BEV_BACKGROUND: Rgb<u8> = Rgb([24, 24, 28]);
const BEV_GRID: Rgb<u8> = Rgb([70, 70, 80]);
const BEV_TEXT: Rgb<u8> = Rgb([225, 225, 232]);

/// The text size of the labels on an image: readable at 100% on a small frame, in proportion
/// on a large one.
fn label_style(image: &RgbImage) -> Style {
    Style::regular((image.height() as f32 / 26.0).clamp(11.0, 22.0))
}

/// The image with every detection's box and `distance m  score` label.
pub fn annotate(image: &RgbImage, detections: &[Detection]) -> RgbImage {
    annotate_with_labels(image, detections).0
}

/// [`annotate`], and the box of each detection's label, in the order of `detections`.
///
/// Labels never overlap one another: the nearest objects' labels are placed first, each above
/// its box if that is free, else below it, else inside its top, else moved up or down to the
/// nearest free place, with a line to its box when it does not touch it.
pub fn annotate_with_labels(image: &RgbImage, detections: &[Detection]) -> (RgbImage, Vec<Rect>) {
    let mut out = image.clone();
    let thickness = (image.width() as i64 / 600).max(1) + 1;
    let boxes: Vec<Rect> = detections
        .iter()
        .map(|d| {
            let [l, t, r, b] = d.bbox.map(|v| v.round() as i64);
            Rect::new(l, t, r, b)
        })
        .collect();
    for b in &boxes {
        draw::rect_outline(
            &mut out, b.left, b.top, b.right, b.bottom, thickness, ESTIMATE,
        );
    }
    let style = label_style(image);
    let texts: Vec<String> = detections
        .iter()
        .map(|d| match d.distance_sigma {
            Some(sigma) => format!("{:.1}\u{b1}{sigma:.1} m  {:.2}", d.distance, d.score),
            None => format!("{:.1} m  {:.2}", d.distance, d.score),
        })
        .collect();
    let mut order: Vec<usize> = (0..detections.len()).collect();
    order.sort_by(|&a, &b| detections[a].distance.total_cmp(&detections[b].distance));
    let mut placer = LabelPlacer::for_image(image);
    let mut labels = vec![Rect::new(0, 0, 0, 0); detections.len()];
    for &i in &order {
        let (w, h) = text::label_size(&texts[i], style);
        let b = boxes[i];
        labels[i] = placer.place(
            (w, h),
            &[
                (b.left, b.top - h),
                (b.left, b.bottom + 1),
                (b.left + thickness, b.top + thickness),
            ],
        );
    }
    for (label, b) in labels.iter().zip(&boxes) {
        if label.overlap_area(&b.grown(2)) == 0 {
            let (cx, cy) = (
                (label.left + label.right) / 2,
                (label.top + label.bottom) / 2,
            );
            let (bx, by) = (cx.clamp(b.left, b.right), cy.clamp(b.top, b.bottom));
            let (lx, ly) = (
                bx.clamp(label.left, label.right),
                by.clamp(label.top, label.bottom),
            );
            draw::line(
                &mut out, lx as f64, ly as f64, bx as f64, by as f64, ESTIMATE,
            );
        }
    }
    let colors = LabelColors {
        text: Rgb([0, 0, 0]),
        background: ESTIMATE,
        opacity: 0.85,
    };
    for (label, s) in labels.iter().zip(&texts) {
        text::label(&mut out, label.left, label.top, s, style, colors);
    }
    (out, labels)
}

/// An estimated position (`[x, z]`, metres) for a bird's-eye view, with its distance's
/// sigma over the distance when the model predicts one: drawn as a bar of one sigma each side
/// along the ray from the camera, the direction a distance error moves the estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevEstimate {
    /// Lateral x and depth z, metres.
    pub position: [f64; 2],
    /// The distance's standard deviation over the distance.
    pub relative_sigma: Option<f64>,
}

impl From<&Detection> for BevEstimate {
    fn from(d: &Detection) -> Self {
        Self {
            position: [d.position[0], d.position[2]],
            relative_sigma: d.distance_sigma.map(|s| s / d.distance),
        }
    }
}

/// True positions (`[x, z]`) for a bird's-eye view, and which estimate goes with which.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// True positions, drawn as outlined squares.
    pub positions: &'a [[f64; 2]],
    /// `(estimate, truth)` index pairs, each joined by a line; pairs out of range are passed
    /// over.
    pub pairs: &'a [(usize, usize)],
}

const LEGEND: Style = Style::regular(13.0);
const RING_LABEL: Style = Style::regular(12.0);

/// A top-down view, camera at the bottom centre looking up: x across (`half_width` metres
/// each side, labelled every 10 m along the bottom), z up to `depth` metres (rings every 10 m,
/// labelled); estimates as filled squares with their sigma bars, true positions, when there
/// are any to show, as outlined ones, each estimate joined to its truth when paired. The
/// legend names only what is drawn: without `truth`, no truth entry; without sigmas, no bar.
pub fn birds_eye(
    estimates: &[BevEstimate],
    truth: Option<Truth>,
    half_width: f64,
    depth: f64,
) -> RgbImage {
    let (w, h) = (480u32, 640u32);
    let mut img = RgbImage::from_pixel(w, h, BEV_BACKGROUND);
    let px = |x: f64, z: f64| {
        (
            (w as f64 / 2.0 + x / half_width * (w as f64 / 2.0)).round() as i64,
            (h as f64 - 1.0 - z / depth * (h as f64 - 1.0)).round() as i64,
        )
    };
    let ring_colors = LabelColors {
        text: BEV_TEXT,
        background: BEV_BACKGROUND,
        opacity: 0.85,
    };
    let mut z = 10.0;
    while z < depth {
        let (_, y) = px(0.0, z);
        draw::line(&mut img, 0.0, y as f64, w as f64 - 1.0, y as f64, BEV_GRID);
        let (_, lh) = text::label_size("0", RING_LABEL);
        text::label(
            &mut img,
            2,
            y - lh / 2,
            &format!("{z:.0} m"),
            RING_LABEL,
            ring_colors,
        );
        z += 10.0;
    }
    let (cx, cy) = px(0.0, 0.0);
    draw::line(&mut img, cx as f64, cy as f64, cx as f64, 0.0, BEV_GRID);
    let (_, lh) = text::label_size("0", RING_LABEL);
    for x in nice_ticks(-half_width, half_width, 4) {
        let (tx, _) = px(x, 0.0);
        draw::fill_rect(&mut img, tx, h as i64 - 6, tx, h as i64 - 1, BEV_TEXT, 1.0);
        let s = if x < 0.0 {
            format!("\u{2212}{:.0} m", -x)
        } else {
            format!("{x:.0} m")
        };
        let (tw, _) = text::label_size(&s, RING_LABEL);
        let left = (tx - tw / 2).clamp(0, w as i64 - tw);
        text::label(
            &mut img,
            left,
            h as i64 - 7 - lh,
            &s,
            RING_LABEL,
            ring_colors,
        );
    }
    if let Some(truth) = truth {
        for &(e, t) in truth.pairs {
            let (Some(e), Some(t)) = (estimates.get(e).map(|e| e.position), truth.positions.get(t))
            else {
                continue;
            };
            let (a, b) = (px(e[0], e[1]), px(t[0], t[1]));
            let grey = Rgb([150, 150, 150]);
            draw::line(
                &mut img, a.0 as f64, a.1 as f64, b.0 as f64, b.1 as f64, grey,
            );
        }
        for p in truth.positions {
            let (x, y) = px(p[0], p[1]);
            draw::rect_outline(&mut img, x - 4, y - 4, x + 4, y + 4, 2, TRUTH);
        }
    }
    for e in estimates {
        let [x, z] = e.position;
        if let Some(r) = e.relative_sigma {
            let (near, far) = (
                px(x * (1.0 - r), z * (1.0 - r)),
                px(x * (1.0 + r), z * (1.0 + r)),
            );
            sigma_bar(&mut img, near, far);
        }
    }
    for e in estimates {
        let (x, y) = px(e.position[0], e.position[1]);
        draw::fill_rect(&mut img, x - 3, y - 3, x + 3, y + 3, ESTIMATE, 1.0);
    }
    let with_sigma = estimates.iter().any(|e| e.relative_sigma.is_some());
    bev_legend(&mut img, truth.is_some(), with_sigma);
    img
}

/// A bar from `a` to `b` (pixels) with short caps across it at both ends.
fn sigma_bar(img: &mut RgbImage, a: (i64, i64), b: (i64, i64)) {
    let (ax, ay, bx, by) = (a.0 as f64, a.1 as f64, b.0 as f64, b.1 as f64);
    draw::line(img, ax, ay, bx, by, SIGMA_BAR);
    let length = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt().max(1e-9);
    // Caps 4 px each side, across the bar.
    let (nx, ny) = (-(by - ay) / length * 4.0, (bx - ax) / length * 4.0);
    for (x, y) in [(ax, ay), (bx, by)] {
        draw::line(img, x - nx, y - ny, x + nx, y + ny, SIGMA_BAR);
    }
}

/// The bird's-eye view's legend, top left: the estimate's mark, the truth's and the sigma
/// bar's when shown.
fn bev_legend(img: &mut RgbImage, with_truth: bool, with_sigma: bool) {
    let mut entries = vec![LegendEntry::Estimate];
    if with_truth {
        entries.push(LegendEntry::Truth);
    }
    if with_sigma {
        entries.push(LegendEntry::Sigma);
    }
    let (_, row_h) = text::size("Ag", LEGEND);
    let text_w = entries
        .iter()
        .map(|e| text::size(e.label(), LEGEND).0)
        .max()
        .unwrap_or(0);
    let (x, y) = (6i64, 6i64);
    let (w, h) = (
        8 + 12 + 6 + text_w + 8,
        6 + entries.len() as i64 * (row_h + 2) + 4,
    );
    draw::fill_rect(img, x, y, x + w - 1, y + h - 1, Rgb([44, 44, 52]), 0.92);
    draw::rect_outline(img, x, y, x + w - 1, y + h - 1, 1, BEV_GRID);
    for (i, entry) in entries.iter().enumerate() {
        let top = y + 6 + i as i64 * (row_h + 2);
        let (mx, my) = (x + 8 + 5, top + row_h / 2);
        match entry {
            LegendEntry::Estimate => {
                draw::fill_rect(img, mx - 3, my - 3, mx + 3, my + 3, ESTIMATE, 1.0)
            }
            LegendEntry::Truth => draw::rect_outline(img, mx - 4, my - 4, mx + 4, my + 4, 2, TRUTH),
            LegendEntry::Sigma => sigma_bar(img, (mx - 5, my), (mx + 5, my)),
        }
        text::draw(img, x + 8 + 12 + 6, top, entry.label(), LEGEND, BEV_TEXT);
    }
}

/// What a bird's-eye legend row shows.
#[derive(Clone, Copy)]
enum LegendEntry {
    Estimate,
    Truth,
    Sigma,
}

impl LegendEntry {
    fn label(self) -> &'static str {
        match self {
            LegendEntry::Estimate => "estimate",
            LegendEntry::Truth => "truth",
            LegendEntry::Sigma => "\u{b1}1\u{3c3} distance",
        }
    }
}

/// Half the width and the depth, metres, of the bird's-eye views of [`write_views`].
pub const VIEW_HALF_WIDTH: f64 = 20.0;
/// See [`VIEW_HALF_WIDTH`].
pub const VIEW_DEPTH: f64 = 80.0;

/// Writes `dir/{stem}.png`, `image` with `detections` drawn ([`annotate`]), and
/// `dir/{stem}_bev.png`, their bird's-eye view ([`birds_eye`], [`VIEW_HALF_WIDTH`] by
/// [`VIEW_DEPTH`]) with `truth` when given.
pub fn write_views(
    dir: &Path,
    stem: &str,
    image: &RgbImage,
    detections: &[Detection],
    truth: Option<Truth>,
) -> Result<(), FileError> {
    write_png(
        &dir.join(format!("{stem}.png")),
        &annotate(image, detections),
    )?;
    let estimates: Vec<BevEstimate> = detections.iter().map(BevEstimate::from).collect();
    write_png(
        &dir.join(format!("{stem}_bev.png")),
        &birds_eye(&estimates, truth, VIEW_HALF_WIDTH, VIEW_DEPTH),
    )
}

/// Why the views of a dataset's frames could not be drawn.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ViewsError {
    /// Detection failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// A picture could not be written.
    #[error(transparent)]
    File(#[from] FileError),
}

/// For each of `frames`: what `detector` finds with the frame's camera, drawn by
/// [`write_views`] as `dir/{id}.png` and `dir/{id}_bev.png` with the true positions (3D
/// centres) of the frame's objects.
pub fn write_frame_views(
    detector: &mut Detector,
    frames: &[Frame],
    dir: &Path,
) -> Result<(), ViewsError> {
    for frame in frames {
        let camera = Intrinsics::from_projection(frame.calib.p2());
        let detections = detector.detect(&frame.image, &camera)?.to_vec();
        let truth: Vec<[f64; 2]> = frame
            .labels
            .objects
            .iter()
            .map(|o| {
                let c = centre(o.location.map(f64::from), o.dimensions.height as f64);
                [c[0], c[2]]
            })
            .collect();
        let truth = Truth {
            positions: &truth,
            pairs: &[],
        };
        write_views(dir, &frame.id, &frame.image, &detections, Some(truth))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_the_annotated_image_and_the_birds_eye() {
        let dir = std::env::temp_dir().join(format!("anchordist-views-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let image = RgbImage::from_pixel(160, 96, Rgb([90, 90, 90]));
        let found = [Detection {
            class: 0,
            score: 0.9,
            bbox: [20.0, 30.0, 80.0, 70.0],
            distance: 15.0,
            distance_sigma: Some(1.0),
            position: [1.0, 0.5, 14.9],
        }];
        let truth = [[1.5, 16.0]];
        let with_truth = Truth {
            positions: &truth,
            pairs: &[(0, 0)],
        };
        write_views(&dir, "f", &image, &found, Some(with_truth)).unwrap();
        let annotated = image::open(dir.join("f.png")).unwrap().to_rgb8();
        assert_eq!(annotated, annotate(&image, &found));
        let bev = image::open(dir.join("f_bev.png")).unwrap().to_rgb8();
        let estimates = [BevEstimate::from(&found[0])];
        assert_eq!(
            bev,
            birds_eye(&estimates, Some(with_truth), VIEW_HALF_WIDTH, VIEW_DEPTH)
        );
        assert_ne!(
            bev,
            birds_eye(&estimates, None, VIEW_HALF_WIDTH, VIEW_DEPTH)
        );
        let e = write_views(&dir.join("missing"), "f", &image, &found, None).unwrap_err();
        assert_eq!(e.path, dir.join("missing/f.png"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn frame_views_show_each_frames_truth() {
        use crate::data::dataset::{Dataset, DatasetConfig};
        use crate::data::synth::{write_dataset, DatasetSpec};
        let dir =
            std::env::temp_dir().join(format!("anchordist-frame-views-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let threads = crate::Threads::single();
        write_dataset(&dir, &DatasetSpec::clean(2, 416, 128), &threads, &|| {}).unwrap();
        let dataset = Dataset::open(&dir, None, DatasetConfig::default()).unwrap();
        let (frames, _) = dataset.first_frames(2).unwrap();
        let config = crate::config::ModelConfig::from_cfg(include_str!(
            "../../configs/anchordist-mult0.125-416x128.cfg"
        ))
        .unwrap();
        let model = crate::model::Model::new(config, 0).unwrap();
        let mut detector = Detector::new(model, 1).unwrap();
        let views = dir.join("views");
        std::fs::create_dir_all(&views).unwrap();
        write_frame_views(&mut detector, &frames, &views).unwrap();
        for frame in &frames {
            assert!(!frame.labels.objects.is_empty(), "{}", frame.id);
            let camera = Intrinsics::from_projection(frame.calib.p2());
            let found = detector.detect(&frame.image, &camera).unwrap().to_vec();
            let annotated = image::open(views.join(format!("{}.png", frame.id)));
            assert_eq!(annotated.unwrap().to_rgb8(), annotate(&frame.image, &found));
            let bev = image::open(views.join(format!("{}_bev.png", frame.id)));
            let estimates: Vec<BevEstimate> = found.iter().map(BevEstimate::from).collect();
            // The truth is drawn: the view differs from the one without it.
            let bare = birds_eye(&estimates, None, VIEW_HALF_WIDTH, VIEW_DEPTH);
            assert_ne!(bev.unwrap().to_rgb8(), bare);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
