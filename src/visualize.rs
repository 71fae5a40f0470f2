//! Pictures of detections: boxes with distances drawn on the image, and a bird's-eye view of
//! estimated (and, when known, true) positions.

use image::{Rgb, RgbImage};

use crate::detector::Detection;
use crate::draw;

const ESTIMATE: Rgb<u8> = Rgb([255, 200, 0]);
const TRUTH: Rgb<u8> = Rgb([0, 220, 90]);

/// The image with every detection's box and `distance m (score)` label.
pub fn annotate(image: &RgbImage, detections: &[Detection]) -> RgbImage {
    let mut out = image.clone();
    let thickness = (image.width() as i64 / 600).max(1) + 1;
    for d in detections {
        let [l, t, r, b] = d.bbox.map(|v| v.round() as i64);
        draw::rect_outline(&mut out, l, t, r, b, thickness, ESTIMATE);
        let text = format!("{:.1}m {:.2}", d.distance, d.score);
        draw::label(
            &mut out,
            l,
            (t - 12).max(0),
            &text,
            1,
            Rgb([0, 0, 0]),
            ESTIMATE,
        );
    }
    out
}

/// A top-down view, camera at the bottom centre looking up: x across (`half_width` metres
/// each side), z up to `depth` metres, rings every 10 m; estimates as filled squares, true
/// positions (`[x, z]`) as outlined ones, each estimate joined to its truth when paired.
pub fn birds_eye(
    estimates: &[[f64; 2]],
    truth: &[[f64; 2]],
    pairs: &[(usize, usize)],
    half_width: f64,
    depth: f64,
) -> RgbImage {
    let (w, h) = (480u32, 640u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([24, 24, 28]));
    let px = |x: f64, z: f64| {
        (
            (w as f64 / 2.0 + x / half_width * (w as f64 / 2.0)).round() as i64,
            (h as f64 - 1.0 - z / depth * (h as f64 - 1.0)).round() as i64,
        )
    };
    let grid = Rgb([70, 70, 80]);
    let mut z = 10.0;
    while z < depth {
        let (_, y) = px(0.0, z);
        draw::line(&mut img, 0.0, y as f64, w as f64 - 1.0, y as f64, grid);
        draw::text(&mut img, 4, y - 10, &format!("{z:.0} m"), 1, grid);
        z += 10.0;
    }
    let (cx, cy) = px(0.0, 0.0);
    draw::line(&mut img, cx as f64, cy as f64, cx as f64, 0.0, grid);
    for &(e, t) in pairs {
        let (a, b) = (
            px(estimates[e][0], estimates[e][1]),
            px(truth[t][0], truth[t][1]),
        );
        draw::line(
            &mut img,
            a.0 as f64,
            a.1 as f64,
            b.0 as f64,
            b.1 as f64,
            Rgb([150, 150, 150]),
        );
    }
    for p in truth {
        let (x, y) = px(p[0], p[1]);
        draw::rect_outline(&mut img, x - 4, y - 4, x + 4, y + 4, 2, TRUTH);
    }
    for p in estimates {
        let (x, y) = px(p[0], p[1]);
        draw::fill_rect(&mut img, x - 3, y - 3, x + 3, y + 3, ESTIMATE, 1.0);
    }
    draw::label(&mut img, 4, 4, "estimate", 1, Rgb([0, 0, 0]), ESTIMATE);
    draw::label(&mut img, 90, 4, "truth", 1, Rgb([0, 0, 0]), TRUTH);
    img
}
