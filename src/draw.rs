//! Drawing on RGB images: rectangles, lines, alpha blending, hatching and text in a small
//! embedded 5x7 bitmap font. For contact sheets, charts and debugging views, not for speed.
//!
//! Coordinates are pixel indices (`i64`, so that shapes may start off the canvas); everything
//! is clipped to the image, and the work done is bounded by the image size, whatever the
//! coordinates.

use image::{Rgb, RgbImage};

/// Blends `color` over the pixel at `(x, y)` with opacity `alpha` in 0..=1; outside the image
/// nothing happens.
pub fn blend_pixel(img: &mut RgbImage, x: i64, y: i64, color: Rgb<u8>, alpha: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let a = alpha.clamp(0.0, 1.0);
    let p = img.get_pixel_mut(x as u32, y as u32);
    for k in 0..3 {
        p.0[k] = (p.0[k] as f32 * (1.0 - a) + color.0[k] as f32 * a).round() as u8;
    }
}

/// The part of the inclusive rectangle `[x0, x1] x [y0, y1]` inside the image, as half-open
/// `u32` ranges; `None` when it is empty.
fn clip(img: &RgbImage, x0: i64, y0: i64, x1: i64, y1: i64) -> Option<(u32, u32, u32, u32)> {
    let xa = x0.max(0);
    let ya = y0.max(0);
    let xb = x1.saturating_add(1).min(img.width() as i64);
    let yb = y1.saturating_add(1).min(img.height() as i64);
    (xa < xb && ya < yb).then_some((xa as u32, ya as u32, xb as u32, yb as u32))
}

/// Fills the inclusive rectangle `[x0, x1] x [y0, y1]`, blended with opacity `alpha`.
pub fn fill_rect(
    img: &mut RgbImage,
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
    color: Rgb<u8>,
    alpha: f32,
) {
    let Some((xa, ya, xb, yb)) = clip(img, x0, y0, x1, y1) else {
        return;
    };
    for y in ya..yb {
        for x in xa..xb {
            blend_pixel(img, x as i64, y as i64, color, alpha);
        }
    }
}

/// Outlines the inclusive rectangle `[x0, x1] x [y0, y1]` with lines `thickness` pixels wide,
/// drawn inwards so that the outline stays inside the rectangle.
pub fn rect_outline(
    img: &mut RgbImage,
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
    thickness: i64,
    color: Rgb<u8>,
) {
    let t = thickness.max(1) - 1;
    fill_rect(img, x0, y0, x1, (y0 + t).min(y1), color, 1.0);
    fill_rect(img, x0, (y1 - t).max(y0), x1, y1, color, 1.0);
    fill_rect(img, x0, y0, (x0 + t).min(x1), y1, color, 1.0);
    fill_rect(img, (x1 - t).max(x0), y0, x1, y1, color, 1.0);
}

/// Draws diagonal hatching (lines `spacing` pixels apart) over the inclusive rectangle, and
/// dims the rest of it with `dim` opacity of black: the mark of an ignored region.
pub fn hatch_rect(
    img: &mut RgbImage,
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
    spacing: i64,
    color: Rgb<u8>,
    dim: f32,
) {
    let Some((xa, ya, xb, yb)) = clip(img, x0, y0, x1, y1) else {
        return;
    };
    let spacing = spacing.max(2);
    for y in ya..yb {
        for x in xa..xb {
            let (x, y) = (x as i64, y as i64);
            if (x + y).rem_euclid(spacing) == 0 {
                blend_pixel(img, x, y, color, 1.0);
            } else {
                blend_pixel(img, x, y, Rgb([0, 0, 0]), dim);
            }
        }
    }
}

/// A line from `(x0, y0)` to `(x1, y1)`, one pixel wide, clipped to the image first so that far
/// off-canvas endpoints cost nothing.
pub fn line(img: &mut RgbImage, x0: f64, y0: f64, x1: f64, y1: f64, color: Rgb<u8>) {
    if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) {
        return;
    }
    let (w, h) = (img.width() as f64, img.height() as f64);
    // Liang-Barsky against the pixel centres [0, w - 1] x [0, h - 1]: rounding then keeps every
    // step on the canvas.
    let (dx, dy) = (x1 - x0, y1 - y0);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, x0), (dx, w - 1.0 - x0), (-dy, y0), (dy, h - 1.0 - y0)] {
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 {
        return;
    }
    let (ax, ay) = (x0 + t0 * dx, y0 + t0 * dy);
    let (bx, by) = (x0 + t1 * dx, y0 + t1 * dy);
    let steps = (bx - ax).abs().max((by - ay).abs()).ceil().max(1.0) as usize;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let x = (ax + t * (bx - ax)).round() as i64;
        let y = (ay + t * (by - ay)).round() as i64;
        blend_pixel(img, x, y, color, 1.0);
    }
}

/// Copies `src` onto `dst` with its top-left corner at `(x, y)`, clipped.
pub fn paste(dst: &mut RgbImage, src: &RgbImage, x: i64, y: i64) {
    image::imageops::replace(dst, src, x, y);
}

/// Glyph cell width at scale 1: 5 columns of glyph and 1 of spacing.
pub const GLYPH_ADVANCE: i64 = 6;
/// Glyph cell height at scale 1: 7 rows of glyph and 1 of spacing.
pub const GLYPH_HEIGHT: i64 = 8;

/// 5x7 glyphs, one byte per row, bit 4 the leftmost column (the classic character-LCD font).
const FONT: &[(char, [u8; 7])] = &[
    (' ', [0, 0, 0, 0, 0, 0, 0]),
    ('0', [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E]),
    ('1', [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E]),
    ('2', [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F]),
    ('3', [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E]),
    ('4', [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02]),
    ('5', [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E]),
    ('6', [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E]),
    ('7', [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08]),
    ('8', [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E]),
    ('9', [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C]),
    ('A', [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11]),
    ('B', [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E]),
    ('C', [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E]),
    ('D', [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C]),
    ('E', [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F]),
    ('F', [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10]),
    ('G', [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F]),
    ('H', [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11]),
    ('I', [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E]),
    ('J', [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C]),
    ('K', [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11]),
    ('L', [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F]),
    ('M', [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11]),
    ('N', [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11]),
    ('O', [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
    ('P', [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10]),
    ('Q', [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D]),
    ('R', [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11]),
    ('S', [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E]),
    ('T', [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04]),
    ('U', [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
    ('V', [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04]),
    ('W', [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A]),
    ('X', [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11]),
    ('Y', [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04]),
    ('Z', [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F]),
    ('a', [0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F]),
    ('b', [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E]),
    ('c', [0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E]),
    ('d', [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F]),
    ('e', [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E]),
    ('f', [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08]),
    ('g', [0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E]),
    ('h', [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11]),
    ('i', [0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E]),
    ('j', [0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0C]),
    ('k', [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12]),
    ('l', [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E]),
    ('m', [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11]),
    ('n', [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11]),
    ('o', [0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E]),
    ('p', [0x00, 0x00, 0x1E, 0x11, 0x1E, 0x10, 0x10]),
    ('q', [0x00, 0x00, 0x0D, 0x13, 0x0F, 0x01, 0x01]),
    ('r', [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10]),
    ('s', [0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E]),
    ('t', [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06]),
    ('u', [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D]),
    ('v', [0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04]),
    ('w', [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A]),
    ('x', [0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11]),
    ('y', [0x00, 0x00, 0x11, 0x11, 0x0F, 0x01, 0x0E]),
    ('z', [0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F]),
    ('.', [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C]),
    (',', [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08]),
    (':', [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00]),
    (';', [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x04, 0x08]),
    ('-', [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00]),
    ('+', [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00]),
    ('=', [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00]),
    ('_', [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F]),
    ('%', [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03]),
    ('/', [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00]),
    ('(', [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02]),
    (')', [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08]),
    ('[', [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E]),
    (']', [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E]),
    ('<', [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02]),
    ('>', [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08]),
    ('#', [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A]),
    ('*', [0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00]),
    ('!', [0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x04]),
    ('?', [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04]),
    ('\'', [0x0C, 0x04, 0x08, 0x00, 0x00, 0x00, 0x00]),
    ('"', [0x0A, 0x0A, 0x0A, 0x00, 0x00, 0x00, 0x00]),
    ('|', [0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04]),
    ('~', [0x00, 0x00, 0x08, 0x15, 0x02, 0x00, 0x00]),
];

/// Drawn for characters the font lacks, so that they are visible rather than silently dropped.
const MISSING_GLYPH: [u8; 7] = [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F];

fn glyph(c: char) -> &'static [u8; 7] {
    FONT.iter()
        .find(|(g, _)| *g == c)
        .map_or(&MISSING_GLYPH, |(_, rows)| rows)
}

/// The largest text scale: a glyph 64 times its size already fills a large chart, and the bound
/// keeps every coordinate computed from a scale far from overflow.
pub const MAX_TEXT_SCALE: i64 = 64;

/// `scale` limited to `1..=MAX_TEXT_SCALE`, as every text function uses it.
fn text_scale(scale: i64) -> i64 {
    scale.clamp(1, MAX_TEXT_SCALE)
}

/// Width and height in pixels of `text` drawn at `scale` (one line; no trailing spacing).
pub fn text_size(text: &str, scale: i64) -> (i64, i64) {
    let n = text.chars().count() as i64;
    let s = text_scale(scale);
    ((n * GLYPH_ADVANCE - 1).max(0) * s, (GLYPH_HEIGHT - 1) * s)
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel a `scale` x `scale`
/// square.
pub fn text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, color: Rgb<u8>) {
    let s = text_scale(scale);
    let advance = GLYPH_ADVANCE * s;
    // Characters wholly left or right of the image are not visited, so that a huge string or
    // far-off position costs nothing.
    let first = (x.saturating_neg() / advance).max(0) as usize;
    let end = ((img.width() as i64).saturating_sub(x) / advance + 1).max(0) as usize;
    for (i, c) in text.chars().enumerate().take(end).skip(first) {
        let gx = x + i as i64 * advance;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    let px = gx + col * s;
                    let py = y + row as i64 * s;
                    fill_rect(img, px, py, px + s - 1, py + s - 1, color, 1.0);
                }
            }
        }
    }
}

/// Draws `text` on a filled background box with a margin of `scale` pixels, for legibility
/// over a photograph; returns the box's size.
pub fn label(
    img: &mut RgbImage,
    x: i64,
    y: i64,
    text_str: &str,
    scale: i64,
    fg: Rgb<u8>,
    bg: Rgb<u8>,
) -> (i64, i64) {
    let (w, h) = text_size(text_str, scale);
    let m = text_scale(scale);
    fill_rect(img, x, y, x + w + 2 * m - 1, y + h + 2 * m - 1, bg, 0.75);
    text(img, x + m, y + m, text_str, scale, fg);
    (w + 2 * m, h + 2 * m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(img: &RgbImage, c: Rgb<u8>) -> usize {
        img.pixels().filter(|p| **p == c).count()
    }

    const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

    #[test]
    fn font_has_each_character_once_and_distinct_glyphs() {
        for (i, (c, rows)) in FONT.iter().enumerate() {
            for (d, other) in &FONT[i + 1..] {
                assert_ne!(c, d, "{c:?} twice");
                assert_ne!(rows, other, "{c:?} and {d:?} look the same");
            }
            assert!(rows.iter().all(|r| r & !0x1F == 0), "{c:?} wider than 5");
        }
        for c in "0123456789.-m:%ABCXYZabcxyz".chars() {
            assert_ne!(glyph(c), &MISSING_GLYPH, "{c:?}");
        }
    }

    #[test]
    fn text_draws_the_glyph_pixels_scaled() {
        let mut img = RgbImage::new(40, 20);
        text(&mut img, 1, 1, "8", 2, WHITE);
        let lit: u32 = glyph('8').iter().map(|r| r.count_ones()).sum();
        assert_eq!(count(&img, WHITE), 4 * lit as usize);
        assert_eq!(text_size("12.5m", 1), (29, 7));
        // Off-canvas and enormous text is clipped, not a panic or a long loop.
        text(&mut img, i64::MAX / 4, 0, "overflow?", 1, WHITE);
        text(&mut img, i64::MIN, i64::MIN, "overflow?", i64::MAX, WHITE);
        assert_eq!(
            count(&img, WHITE),
            4 * lit as usize,
            "off-canvas text draws nothing"
        );
        text(&mut img, -1000, -5, &"x".repeat(1_000_000), 3, WHITE);
        assert!(
            count(&img, WHITE) > 4 * lit as usize,
            "the visible part is drawn"
        );
    }

    #[test]
    fn shapes_are_clipped_and_outlines_stay_inside() {
        let mut img = RgbImage::new(10, 10);
        rect_outline(&mut img, 2, 2, 7, 7, 1, WHITE);
        assert_eq!(count(&img, WHITE), 20);
        let mut img = RgbImage::new(10, 10);
        fill_rect(&mut img, -5, -5, 100, 2, WHITE, 1.0);
        assert_eq!(count(&img, WHITE), 30);
        let mut img = RgbImage::new(10, 10);
        line(&mut img, -1e12, 5.0, 1e12, 5.0, WHITE);
        assert_eq!(count(&img, WHITE), 10);
        line(&mut img, f64::NAN, 0.0, 3.0, 3.0, WHITE);
        line(&mut img, 0.0, 0.0, f64::INFINITY, 3.0, WHITE);
        assert_eq!(count(&img, WHITE), 10, "non-finite lines draw nothing");
        let mut img = RgbImage::new(4, 1);
        blend_pixel(&mut img, 0, 0, WHITE, 0.5);
        assert_eq!(img.get_pixel(0, 0).0, [128, 128, 128]);
    }

    #[test]
    fn hatching_marks_diagonals_and_dims_the_rest() {
        let mut img = RgbImage::from_pixel(8, 8, Rgb([200, 200, 200]));
        hatch_rect(&mut img, 0, 0, 7, 7, 4, WHITE, 0.5);
        assert_eq!(count(&img, WHITE), 16);
        assert_eq!(count(&img, Rgb([100, 100, 100])), 48);
    }
}
