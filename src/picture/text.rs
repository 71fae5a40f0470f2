//! Text on RGB images in an embedded TrueType font, DejaVu Sans regular and bold
//! (`assets/fonts/`, with its licence), rasterised with antialiasing: each glyph's coverage is
//! blended over the image. The one text renderer of charts, annotated frames, bird's-eye views
//! and contact sheets; also the labels (text on a box) they write and the greedy placement
//! that keeps neighbouring labels apart.
//!
//! Coordinates are pixel indices (`i64`, so that text may start off the canvas); everything is
//! clipped to the image, and the glyphs rasterised are only those that reach it.

use std::sync::LazyLock;

use ab_glyph::{point, Font, FontRef, GlyphId, PxScale, ScaleFont};
use image::{Rgb, RgbImage};

use crate::picture::draw::{self, Rect};

fn parse(bytes: &'static [u8]) -> FontRef<'static> {
    FontRef::try_from_slice(bytes).expect("the embedded font is a valid TrueType file")
}

static REGULAR: LazyLock<FontRef<'static>> =
    LazyLock::new(|| parse(include_bytes!("../../assets/fonts/DejaVuSans.ttf")));
static BOLD: LazyLock<FontRef<'static>> =
    LazyLock::new(|| parse(include_bytes!("../../assets/fonts/DejaVuSans-Bold.ttf")));

/// The smallest text size in pixels: below it letters are unreadable blurs.
pub const MIN_PX: f32 = 6.0;
/// The largest text size in pixels: larger than any figure needs, and it bounds the memory that
/// rasterising one glyph takes.
pub const MAX_PX: f32 = 400.0;

/// A face and a size: `px` is the height of a line from the font's ascent to its descent,
/// limited to `MIN_PX..=MAX_PX` (a non-finite size is `MIN_PX`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Line height in pixels.
    pub px: f32,
    /// The bold face instead of the regular one.
    pub bold: bool,
}

impl Style {
    /// The regular face at `px` pixels.
    pub const fn regular(px: f32) -> Style {
        Style { px, bold: false }
    }

    /// The bold face at `px` pixels.
    pub const fn bold(px: f32) -> Style {
        Style { px, bold: true }
    }

    fn font(&self) -> &'static FontRef<'static> {
        if self.bold {
            &BOLD
        } else {
            &REGULAR
        }
    }

    fn scale(&self) -> PxScale {
        let px = if self.px.is_finite() { self.px } else { MIN_PX };
        PxScale::from(px.clamp(MIN_PX, MAX_PX))
    }
}

/// The glyphs of `text` with their pen positions from the start of the line, in pixels.
fn layout(text: &str, style: Style) -> impl Iterator<Item = (GlyphId, f64, f64)> + '_ {
    let font = style.font().as_scaled(style.scale());
    let mut caret = 0.0f64;
    text.chars().map(move |c| {
        let id = font.glyph_id(c);
        let advance = font.h_advance(id) as f64;
        let at = caret;
        caret += advance;
        (id, at, advance)
    })
}

/// Width and height in pixels of `text` drawn in `style` on one line: the sum of the advances
/// across, the font's ascent to its descent down.
pub fn size(text: &str, style: Style) -> (i64, i64) {
    let width: f64 = layout(text, style).map(|(_, _, advance)| advance).sum();
    let height = style.font().as_scaled(style.scale()).height();
    (width.ceil() as i64, height.ceil() as i64)
}

/// Draws `text` in `style` with the top-left corner of its line box at `(x, y)`.
pub fn draw(img: &mut RgbImage, x: i64, y: i64, text: &str, style: Style, color: Rgb<u8>) {
    let font = style.font();
    let scale = style.scale();
    let baseline = font.as_scaled(scale).ascent().round();
    let width = img.width() as f64;
    for (id, at, advance) in layout(text, style) {
        let left = x as f64 + at;
        if left >= width {
            break;
        }
        if left + advance < 0.0 {
            continue;
        }
        // The glyph is rasterised near the origin, at the pen's fraction of a pixel, and
        // moved by whole pixels: far-off positions lose no precision.
        let whole = left.floor();
        let glyph = id.with_scale_and_position(scale, point((left - whole) as f32, baseline));
        let Some(outline) = font.outline_glyph(glyph) else {
            continue;
        };
        let bounds = outline.px_bounds();
        let (gx, gy) = (whole as i64 + bounds.min.x as i64, y + bounds.min.y as i64);
        outline.draw(|px, py, coverage| {
            draw::blend_pixel(img, gx + px as i64, gy + py as i64, color, coverage);
        });
    }
}

/// Draws `text` centred on `cx` across, its line box's top at `y`.
pub fn draw_centred(img: &mut RgbImage, cx: i64, y: i64, text: &str, style: Style, color: Rgb<u8>) {
    let (w, _) = size(text, style);
    draw(img, cx - w / 2, y, text, style, color);
}

/// The margin between a label's text and the edge of its box, in pixels.
fn padding(style: Style) -> (i64, i64) {
    let px = style.scale().x;
    (
        ((px * 0.3).round() as i64).max(2),
        ((px * 0.1).round() as i64).max(1),
    )
}

/// Width and height of the box that [`label`] draws for `text`.
pub fn label_size(text: &str, style: Style) -> (i64, i64) {
    let (w, h) = size(text, style);
    let (mx, my) = padding(style);
    (w + 2 * mx, h + 2 * my)
}

/// Colours of a label: text over a box filled with `background` at opacity `opacity`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelColors {
    /// The text.
    pub text: Rgb<u8>,
    /// The box behind it.
    pub background: Rgb<u8>,
    /// The box's opacity in 0..=1: 1 hides what is under it, less lets it show through.
    pub opacity: f32,
}

/// Draws `text` on a filled box with its top-left corner at `(x, y)`, for legibility over a
/// photograph or a plot's lines; returns the box.
pub fn label(
    img: &mut RgbImage,
    x: i64,
    y: i64,
    text: &str,
    style: Style,
    colors: LabelColors,
) -> Rect {
    let (w, h) = label_size(text, style);
    let (mx, my) = padding(style);
    let rect = Rect::new(x, y, x + w - 1, y + h - 1);
    rect.fill(img, colors.background, colors.opacity);
    draw(img, x + mx, y + my, text, style, colors.text);
    rect
}

/// How far [`LabelPlacer`] moves a label from a wanted position, in steps of the label's own
/// height, before it settles for an overlap.
const MAX_SHIFTS: i64 = 6;

/// Places rectangles (labels) one after another inside a region where they overlap none placed
/// before: each label gets the first of its wanted positions that is free, else the nearest
/// free position found by moving those up or down a label's height at a time; if none is free
/// the one that overlaps least. Greedy: earlier labels keep their places, so place the most
/// important first.
#[derive(Debug, Clone)]
pub struct LabelPlacer {
    bounds: Rect,
    taken: Vec<Rect>,
}

impl LabelPlacer {
    /// A placer for labels inside `bounds` (e.g. the whole image, or a plot's area), with
    /// nothing placed yet.
    pub fn new(bounds: Rect) -> LabelPlacer {
        LabelPlacer {
            bounds,
            taken: Vec::new(),
        }
    }

    /// A placer for a whole `width` x `height` image.
    pub fn for_image(img: &RgbImage) -> LabelPlacer {
        LabelPlacer::new(Rect::new(
            0,
            0,
            img.width() as i64 - 1,
            img.height() as i64 - 1,
        ))
    }

    /// Marks `rect` as taken (e.g. a legend), so that no label is placed over it.
    pub fn block(&mut self, rect: Rect) {
        self.taken.push(rect);
    }

    /// Places a `(width, height)` label at one of the top-left corners in `wanted` (in order
    /// of preference), moved inside the bounds, and returns its rectangle, which is now taken.
    /// With no wanted position it goes at the bounds' top-left corner.
    pub fn place(&mut self, (width, height): (i64, i64), wanted: &[(i64, i64)]) -> Rect {
        let (width, height) = (width.max(1), height.max(1));
        let fit = |(x, y): (i64, i64)| {
            let x = x.min(self.bounds.right - width + 1).max(self.bounds.left);
            let y = y.min(self.bounds.bottom - height + 1).max(self.bounds.top);
            Rect::new(x, y, x + width - 1, y + height - 1)
        };
        let overlap = |r: &Rect| -> i64 { self.taken.iter().map(|t| r.overlap_area(t)).sum() };
        let corner = [(self.bounds.left, self.bounds.top)];
        let wanted = if wanted.is_empty() {
            &corner[..]
        } else {
            wanted
        };
        let step = height + 1;
        let candidates = (0..=MAX_SHIFTS).flat_map(|n| {
            wanted.iter().flat_map(move |&(x, y)| {
                let shifts = if n == 0 { vec![0] } else { vec![-n, n] };
                shifts.into_iter().map(move |s| (x, y + s * step))
            })
        });
        let mut best: Option<(i64, Rect)> = None;
        for candidate in candidates {
            let rect = fit(candidate);
            let cost = overlap(&rect);
            if best.is_none_or(|(least, _)| cost < least) {
                best = Some((cost, rect));
            }
            if cost == 0 {
                break;
            }
        }
        let rect = best.map_or_else(|| fit(wanted[0]), |(_, r)| r);
        self.taken.push(rect);
        rect
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

    fn inked(img: &RgbImage) -> usize {
        img.pixels().filter(|p| p.0 != [0, 0, 0]).count()
    }

    #[test]
    fn both_faces_have_the_characters_figures_use() {
        for style in [Style::regular(14.0), Style::bold(14.0)] {
            let font = style.font();
            for c in "0123456789 .,:;-+=%/()[]<>|'\"~_*#!?°±×µδσ–—…≈≤≥∞←→ agyqpj AZ".chars()
            {
                assert_ne!(font.glyph_id(c).0, 0, "{c:?} missing");
            }
        }
    }

    #[test]
    fn descenders_reach_below_the_baseline() {
        // The complaint about the old bitmap font: "average" read "avera9e".
        let style = Style::regular(20.0);
        let (_, h) = size("g", style);
        let lowest_row = |s: &str| {
            let mut img = RgbImage::new(40, 40);
            draw(&mut img, 2, 2, s, style, WHITE);
            (0..40u32)
                .filter(|&y| (0..40).any(|x| img.get_pixel(x, y).0[0] > 64))
                .max()
                .expect("something is drawn")
        };
        let baseline = lowest_row("a");
        assert!(lowest_row("g") >= baseline + 3, "g has no descender");
        assert!(
            lowest_row("g") < 2 + h as u32,
            "the descender stays in the line box"
        );
    }

    #[test]
    fn text_is_antialiased_sized_and_clipped() {
        let style = Style::regular(16.0);
        let (w, h) = size("average", style);
        assert!((40..80).contains(&w) && (16..=17).contains(&h), "{w}x{h}");
        assert_eq!(size("", style).0, 0);
        assert!(size("average", Style::bold(16.0)).0 > w, "bold is wider");
        let mut img = RgbImage::new(100, 30);
        draw(&mut img, 2, 2, "average", style, WHITE);
        let grey = img.pixels().filter(|p| p.0[0] > 0 && p.0[0] < 255).count();
        assert!(grey > 20, "edges are blended, not hard");
        let ink_right = (0..100u32)
            .filter(|&x| (0..30).any(|y| img.get_pixel(x, y).0[0] > 0))
            .max()
            .expect("drawn");
        assert!(
            ink_right as i64 <= 2 + w,
            "ink stays inside the measured width"
        );
        // Off-canvas, enormous or absurdly sized text is clipped, not a panic or a long loop.
        let before = img.clone();
        draw(&mut img, i64::MAX / 4, 0, "overflow?", style, WHITE);
        draw(
            &mut img,
            i64::MIN / 4,
            i64::MIN / 4,
            "overflow?",
            Style::regular(f32::INFINITY),
            WHITE,
        );
        draw(
            &mut img,
            0,
            0,
            "x",
            Style::regular(f32::NAN),
            Rgb([0, 0, 0]),
        );
        assert_eq!(img, before, "off-canvas text draws nothing");
        let mut img = RgbImage::new(100, 30);
        draw(&mut img, -1000, 5, &"x".repeat(1_000_000), style, WHITE);
        assert!(inked(&img) > 100, "the visible part is drawn");
        assert!(size("x", Style::regular(1e9)).1 <= MAX_PX.ceil() as i64);
    }

    #[test]
    fn labels_fill_their_box_behind_the_text() {
        let mut img = RgbImage::new(120, 40);
        let colors = LabelColors {
            text: WHITE,
            background: Rgb([0, 0, 200]),
            opacity: 1.0,
        };
        let rect = label(&mut img, 5, 5, "12.5 m", Style::regular(14.0), colors);
        assert_eq!(
            (rect.width(), rect.height()),
            label_size("12.5 m", Style::regular(14.0))
        );
        let inside = |x: u32, y: u32| rect.contains(x as i64, y as i64);
        let (mut text, mut boxed) = (0, 0);
        for (x, y, p) in img.enumerate_pixels() {
            if inside(x, y) {
                boxed += 1;
                if p.0[0] > 128 {
                    text += 1;
                }
            } else {
                assert_eq!(p.0, [0, 0, 0], "nothing drawn outside the box");
            }
        }
        assert!(text > 30 && text < boxed / 2, "{text} of {boxed}");
    }

    #[test]
    fn placer_keeps_labels_apart_and_inside() {
        let mut placer = LabelPlacer::new(Rect::new(0, 0, 199, 99));
        // Three labels wanting the same spot: each ends up elsewhere, none overlapping.
        let rects: Vec<Rect> = (0..3)
            .map(|_| placer.place((50, 12), &[(20, 40), (20, 60)]))
            .collect();
        assert_eq!(rects[0], Rect::new(20, 40, 69, 51));
        assert_eq!(
            rects[1],
            Rect::new(20, 60, 69, 71),
            "the second wanted spot"
        );
        for (i, a) in rects.iter().enumerate() {
            assert!(a.left >= 0 && a.top >= 0 && a.right < 200 && a.bottom < 100);
            for b in &rects[i + 1..] {
                assert_eq!(a.overlap_area(b), 0, "{a:?} {b:?}");
            }
        }
        // A label wanted off the image is moved inside it; a blocked region is avoided.
        let mut placer = LabelPlacer::new(Rect::new(0, 0, 199, 99));
        placer.block(Rect::new(0, 0, 199, 20));
        let r = placer.place((50, 12), &[(180, -30)]);
        assert!(r.right <= 199 && r.top > 20, "{r:?}");
        // With no room at all, it still returns a rectangle inside the image.
        let mut full = LabelPlacer::new(Rect::new(0, 0, 59, 13));
        full.block(Rect::new(0, 0, 59, 13));
        let r = full.place((50, 12), &[(0, 0)]);
        assert!(r.left >= 0 && r.bottom <= 13);
    }
}
