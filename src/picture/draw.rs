//! Drawing on RGB images: rectangles, lines (thin, or antialiased of any width), plot markers,
//! alpha blending and hatching; text is drawn by the internal `text` module. For contact
//! sheets, charts and debugging views, not for speed.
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

/// An inclusive rectangle of pixels `[left, right] x [top, bottom]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// Leftmost column.
    pub left: i64,
    /// Top row.
    pub top: i64,
    /// Rightmost column.
    pub right: i64,
    /// Bottom row.
    pub bottom: i64,
}

impl Rect {
    /// The rectangle with these corners.
    pub const fn new(left: i64, top: i64, right: i64, bottom: i64) -> Rect {
        Rect {
            left,
            top,
            right,
            bottom,
        }
    }

    /// Columns covered (0 when empty).
    pub fn width(&self) -> i64 {
        (self.right - self.left + 1).max(0)
    }

    /// Rows covered (0 when empty).
    pub fn height(&self) -> i64 {
        (self.bottom - self.top + 1).max(0)
    }

    /// Whether the pixel `(x, y)` lies inside.
    pub fn contains(&self, x: i64, y: i64) -> bool {
        (self.left..=self.right).contains(&x) && (self.top..=self.bottom).contains(&y)
    }

    /// Pixels that both rectangles cover.
    pub fn overlap_area(&self, other: &Rect) -> i64 {
        let w = self.right.min(other.right) - self.left.max(other.left) + 1;
        let h = self.bottom.min(other.bottom) - self.top.max(other.top) + 1;
        w.max(0) * h.max(0)
    }

    /// Fills it with `color` at opacity `alpha` ([`fill_rect`] of its corners).
    pub fn fill(&self, img: &mut RgbImage, color: Rgb<u8>, alpha: f32) {
        fill_rect(
            img,
            self.left,
            self.top,
            self.right,
            self.bottom,
            color,
            alpha,
        );
    }

    /// Draws its edges `thickness` pixels wide inside it ([`rect_outline`] of its corners).
    pub fn outline(&self, img: &mut RgbImage, thickness: i64, color: Rgb<u8>) {
        rect_outline(
            img,
            self.left,
            self.top,
            self.right,
            self.bottom,
            thickness,
            color,
        );
    }

    /// Grown by `by` pixels on every side (shrunk for a negative `by`).
    pub fn grown(&self, by: i64) -> Rect {
        Rect::new(
            self.left - by,
            self.top - by,
            self.right + by,
            self.bottom + by,
        )
    }
}

/// Distance from `(px, py)` to the segment from `a` to `b`.
fn segment_distance(px: f64, py: f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let length2 = dx * dx + dy * dy;
    let t = if length2 > 0.0 {
        (((px - a.0) * dx + (py - a.1) * dy) / length2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (px - a.0 - t * dx).hypot(py - a.1 - t * dy)
}

/// An antialiased line `width` pixels wide from `(x0, y0)` to `(x1, y1)` (pixel centres at
/// whole coordinates): each pixel is blended by how much of it the line covers. The pixels
/// visited are those of the line's bounding box inside the image.
pub fn stroke(img: &mut RgbImage, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, color: Rgb<u8>) {
    if ![x0, y0, x1, y1, width].iter().all(|v| v.is_finite()) || width <= 0.0 {
        return;
    }
    let half = width / 2.0;
    let reach = half + 1.0;
    let (w, h) = (img.width() as f64, img.height() as f64);
    let xa = (x0.min(x1) - reach).floor().max(0.0);
    let xb = (x0.max(x1) + reach).ceil().min(w - 1.0);
    let ya = (y0.min(y1) - reach).floor().max(0.0);
    let yb = (y0.max(y1) + reach).ceil().min(h - 1.0);
    if xa > xb || ya > yb {
        return;
    }
    for y in ya as i64..=yb as i64 {
        for x in xa as i64..=xb as i64 {
            let d = segment_distance(x as f64, y as f64, (x0, y0), (x1, y1));
            let coverage = (half + 0.5 - d).clamp(0.0, 1.0);
            if coverage > 0.0 {
                blend_pixel(img, x, y, color, coverage as f32);
            }
        }
    }
}

/// The shape of the marker drawn at each point of a plotted series.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    /// A filled disc.
    Circle,
    /// A filled square.
    Square,
    /// A filled triangle, point up.
    TriangleUp,
    /// A filled square on its corner.
    Diamond,
    /// A filled triangle, point down.
    TriangleDown,
    /// An upright cross, `+`.
    Plus,
    /// A diagonal cross, `x`.
    Cross,
}

/// Every marker shape, in the order series take them.
pub const MARKERS: [Marker; 7] = [
    Marker::Circle,
    Marker::Square,
    Marker::TriangleUp,
    Marker::Diamond,
    Marker::TriangleDown,
    Marker::Plus,
    Marker::Cross,
];

impl Marker {
    /// Whether `(u, v)`, an offset from the centre in units of the marker's radius (v down),
    /// lies inside the shape.
    fn covers(self, u: f64, v: f64) -> bool {
        let (au, av) = (u.abs(), v.abs());
        match self {
            Marker::Circle => u * u + v * v <= 1.0,
            Marker::Square => au <= 0.85 && av <= 0.85,
            Marker::Diamond => au + av <= 1.15,
            Marker::TriangleUp => v <= 0.75 && v >= -1.0 + 1.85 * au,
            Marker::TriangleDown => v >= -0.75 && v <= 1.0 - 1.85 * au,
            Marker::Plus => (au <= 0.25 && av <= 1.0) || (av <= 0.25 && au <= 1.0),
            Marker::Cross => {
                au <= 0.9 && av <= 0.9 && ((u - v).abs() <= 0.36 || (u + v).abs() <= 0.36)
            }
        }
    }
}

/// Samples per pixel side when measuring how much of a pixel a marker covers.
const MARKER_SAMPLES: usize = 4;

/// Draws `shape` centred on `(cx, cy)`, `radius` pixels from the centre to its edge
/// (limited to 1..=64), antialiased.
pub fn marker(img: &mut RgbImage, cx: f64, cy: f64, radius: f64, shape: Marker, color: Rgb<u8>) {
    if !(cx.is_finite() && cy.is_finite() && radius.is_finite()) {
        return;
    }
    let r = radius.clamp(1.0, 64.0);
    let (w, h) = (img.width() as f64, img.height() as f64);
    if cx + r < -1.0 || cy + r < -1.0 || cx - r > w || cy - r > h {
        return;
    }
    let n = MARKER_SAMPLES as f64;
    for y in (cy - r - 1.0).floor() as i64..=(cy + r + 1.0).ceil() as i64 {
        for x in (cx - r - 1.0).floor() as i64..=(cx + r + 1.0).ceil() as i64 {
            let mut hits = 0usize;
            for sy in 0..MARKER_SAMPLES {
                for sx in 0..MARKER_SAMPLES {
                    let u = (x as f64 - 0.5 + (sx as f64 + 0.5) / n - cx) / r;
                    let v = (y as f64 - 0.5 + (sy as f64 + 0.5) / n - cy) / r;
                    hits += usize::from(shape.covers(u, v));
                }
            }
            if hits > 0 {
                let coverage = hits as f32 / (MARKER_SAMPLES * MARKER_SAMPLES) as f32;
                blend_pixel(img, x, y, color, coverage);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(img: &RgbImage, c: Rgb<u8>) -> usize {
        img.pixels().filter(|p| **p == c).count()
    }

    const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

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
    fn strokes_and_markers_are_antialiased_and_clipped() {
        let mut img = RgbImage::new(40, 40);
        stroke(&mut img, 5.0, 20.0, 35.0, 20.0, 2.0, WHITE);
        let ink: f64 = img.pixels().map(|p| p.0[0] as f64 / 255.0).sum();
        assert!(
            (60.0..=68.0).contains(&ink),
            "a 2-pixel line 30 long: {ink}"
        );
        let mut img = RgbImage::new(40, 40);
        stroke(&mut img, 3.0, 3.0, 36.0, 30.0, 1.5, WHITE);
        let partial = img.pixels().filter(|p| p.0[0] > 0 && p.0[0] < 255).count();
        assert!(partial > 30, "a slanted line has blended edges");
        let mut img = RgbImage::new(10, 10);
        stroke(&mut img, -1e12, 5.0, 1e12, 5.0, 1.0, WHITE);
        stroke(&mut img, f64::NAN, 0.0, 3.0, 3.0, 1.0, WHITE);
        assert_eq!(count(&img, WHITE), 10);
        // Each marker is a distinct shape of about the expected area.
        let shapes: Vec<RgbImage> = MARKERS
            .iter()
            .map(|&m| {
                let mut img = RgbImage::new(30, 30);
                marker(&mut img, 15.0, 15.0, 8.0, m, WHITE);
                marker(&mut img, -1e9, f64::NAN, 8.0, m, WHITE);
                img
            })
            .collect();
        for (i, a) in shapes.iter().enumerate() {
            let lit = a.pixels().filter(|p| p.0[0] > 127).count();
            assert!((40..=260).contains(&lit), "{:?}: {lit}", MARKERS[i]);
            for b in &shapes[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn hatching_marks_diagonals_and_dims_the_rest() {
        let mut img = RgbImage::from_pixel(8, 8, Rgb([200, 200, 200]));
        hatch_rect(&mut img, 0, 0, 7, 7, 4, WHITE, 0.5);
        assert_eq!(count(&img, WHITE), 16);
        assert_eq!(count(&img, Rgb([100, 100, 100])), 48);
    }
}
