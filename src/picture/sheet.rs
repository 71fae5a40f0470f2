//! Contact sheets: frames with their labels drawn, for a person to check a dataset (real or
//! synthetic) at a glance.

use image::{Rgb, RgbImage};

use crate::boxes::ObjectClass;
use crate::camera::{
    box_corners, object_distance, project, scale_coordinate, scale_projection, DistanceTo,
    BOX_EDGES,
};
use crate::data::dataset::Frame;
use crate::data::kitti::Object;
use crate::picture::draw::{self, Rect};
use crate::picture::text::{self, LabelColors, LabelPlacer, Style};

/// The colour a class is drawn in, the same everywhere (sheets, synthetic previews, evaluation).
pub fn class_color(class: ObjectClass) -> Rgb<u8> {
    Rgb(match class {
        ObjectClass::Car => [0, 230, 0],
        ObjectClass::Van => [0, 200, 255],
        ObjectClass::Truck => [255, 140, 0],
        ObjectClass::Pedestrian => [255, 40, 40],
        ObjectClass::PersonSitting => [255, 110, 210],
        ObjectClass::Cyclist => [255, 235, 0],
        ObjectClass::Tram => [170, 100, 255],
        ObjectClass::Misc => [210, 210, 210],
        ObjectClass::DontCare => [150, 150, 150],
    })
}

/// How a sheet is laid out and labelled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SheetOptions {
    /// Frames per row. Default 2.
    pub columns: usize,
    /// Width of each frame on the sheet, pixels; frames are scaled to it. Default 800.
    pub tile_width: u32,
    /// Height of a line of text, pixels. Default 18.
    pub text_px: f32,
    /// What the written distances measure.
    pub distance_to: DistanceTo,
}

impl Default for SheetOptions {
    fn default() -> Self {
        SheetOptions {
            columns: 2,
            tile_width: 800,
            text_px: 18.0,
            distance_to: DistanceTo::default(),
        }
    }
}

/// The colour of the 3D wireframe of an object: its class colour, lightened, so that a person
/// can tell the projected 3D box from the labelled 2D box around it.
fn wireframe_color(class: ObjectClass) -> Rgb<u8> {
    Rgb(class_color(class).0.map(|c| ((c as u16 + 255) / 2) as u8))
}

/// Draws `objects` on `img`, an image scaled by `(sx, sy)` from the one they were labelled on:
/// DontCare regions hatched and dimmed, other objects as 2D boxes in their class colour with
/// their distance in metres written above the box (or below, or inside its top, or moved to
/// the nearest place where it covers no other label, nearest objects first). With the
/// frame's `P2`, each object's 3D box is drawn too, projected, so that labels whose 3D and 2D
/// boxes disagree stand out.
pub fn draw_objects(
    img: &mut RgbImage,
    objects: &[Object],
    p2: Option<&[f64; 12]>,
    sx: f64,
    sy: f64,
    opts: &SheetOptions,
) {
    let rect = |o: &Object| {
        let b = &o.bbox;
        (
            scale_coordinate(b.left.into(), sx).round() as i64,
            scale_coordinate(b.top.into(), sy).round() as i64,
            scale_coordinate(b.right.into(), sx).round() as i64,
            scale_coordinate(b.bottom.into(), sy).round() as i64,
        )
    };
    for o in objects.iter().filter(|o| o.is_dont_care()) {
        let (l, t, r, b) = rect(o);
        draw::hatch_rect(img, l, t, r, b, 5, class_color(ObjectClass::DontCare), 0.45);
    }
    // Far objects first, so that the labels of near ones, which cover more, end up on top.
    let mut shown: Vec<&Object> = objects.iter().filter(|o| !o.is_dont_care()).collect();
    shown.sort_by(|a, b| b.location[2].total_cmp(&a.location[2]));
    let projection = p2.map(|p| scale_projection(p, sx, sy));
    for o in &shown {
        let Some(class) = o.object_class() else {
            continue;
        };
        if let Some(p) = &projection {
            let corners = box_corners(
                &o.dimensions,
                o.location.map(f64::from),
                o.rotation_y.into(),
            );
            let uv = corners.map(|c| project(p, c));
            for (a, b) in BOX_EDGES {
                // An edge with a corner behind the camera is left out rather than clipped: this
                // is a picture for checking labels, not a measurement.
                if let (Some(a), Some(b)) = (uv[a], uv[b]) {
                    draw::line(img, a[0], a[1], b[0], b[1], wireframe_color(class));
                }
            }
        }
        let (l, t, r, b) = rect(o);
        draw::rect_outline(img, l, t, r, b, 2, class_color(class));
    }
    let style = Style::regular(opts.text_px);
    let mut placer = LabelPlacer::for_image(img);
    for o in shown.iter().rev() {
        let Some(class) = o.object_class() else {
            continue;
        };
        let (l, t, _, b) = rect(o);
        let d = object_distance(
            o.location.map(f64::from),
            o.dimensions.height.into(),
            opts.distance_to,
        );
        let label = format!("{d:.1} m");
        let (w, h) = text::label_size(&label, style);
        let at: Rect = placer.place((w, h), &[(l, t - h), (l, b + 1), (l + 2, t + 2)]);
        let colors = LabelColors {
            text: class_color(class),
            background: Rgb([0, 0, 0]),
            opacity: 0.75,
        };
        text::label(img, at.left, at.top, &label, style, colors);
    }
}

/// A grid of `frames` with their labels drawn (2D boxes, projected 3D boxes, distances), each
/// titled with its id and object count, and a colour legend underneath.
pub fn contact_sheet(frames: &[Frame], opts: &SheetOptions) -> RgbImage {
    let columns = opts.columns.max(1);
    let tile_w = opts.tile_width.max(32);
    let gap = 8u32;
    let scales: Vec<f64> = frames
        .iter()
        .map(|f| tile_w as f64 / f.image.width().max(1) as f64)
        .collect();
    let tile_h = frames
        .iter()
        .zip(&scales)
        .map(|(f, s)| (f.image.height() as f64 * s).round() as u32)
        .max()
        .unwrap_or(tile_w / 4)
        .max(1);
    let rows = frames.len().div_ceil(columns).max(1) as u32;
    let style = Style::regular(opts.text_px);
    let (_, line_h) = text::size("Ag", style);
    let legend_h = (line_h + 12) as u32;
    let width = columns as u32 * (tile_w + gap) + gap;
    let height = rows * (tile_h + gap) + gap + legend_h;
    let mut sheet = RgbImage::from_pixel(width, height, Rgb([24, 24, 24]));
    for (i, (frame, &scale)) in frames.iter().zip(&scales).enumerate() {
        let th = (frame.image.height() as f64 * scale).round().max(1.0) as u32;
        let mut tile = image::imageops::resize(
            &frame.image,
            tile_w,
            th,
            image::imageops::FilterType::Triangle,
        );
        let sy = th as f64 / frame.image.height().max(1) as f64;
        draw_objects(
            &mut tile,
            &frame.labels.all,
            Some(frame.calib.p2()),
            scale,
            sy,
            opts,
        );
        let n = frame
            .labels
            .all
            .iter()
            .filter(|o| !o.is_dont_care())
            .count();
        let title = format!("{}  {n} object{}", frame.id, if n == 1 { "" } else { "s" });
        let (_, lh) = text::label_size(&title, style);
        let colors = LabelColors {
            text: Rgb([255, 255, 255]),
            background: Rgb([0, 0, 0]),
            opacity: 0.75,
        };
        text::label(&mut tile, 0, th as i64 - lh, &title, style, colors);
        let (c, r) = ((i % columns) as u32, (i / columns) as u32);
        draw::paste(
            &mut sheet,
            &tile,
            (gap + c * (tile_w + gap)) as i64,
            (gap + r * (tile_h + gap)) as i64,
        );
    }
    let mut x = gap as i64;
    let y = (height - legend_h) as i64 + 6;
    let sw = line_h;
    for class in ObjectClass::ALL {
        let color = class_color(class);
        let (bottom, right) = (y + sw - 2, x + sw);
        if class == ObjectClass::DontCare {
            draw::fill_rect(&mut sheet, x, y, right, bottom, Rgb([90, 90, 90]), 1.0);
            draw::hatch_rect(&mut sheet, x, y, right, bottom, 5, color, 0.0);
        } else {
            draw::rect_outline(&mut sheet, x, y, right, bottom, 2, color);
        }
        x += sw + 6;
        text::draw(&mut sheet, x, y, class.name(), style, Rgb([230, 230, 230]));
        x += text::size(class.name(), style).0 + 16;
    }
    sheet
}
