//! Zoom: the geometric augmentation. The network's input is seen through a camera whose focal
//! length is `scale` times the frame's, looking at a window of the frame: `scale > 1` crops a
//! window `1 / scale` of the input's size and enlarges it to the input, `scale < 1` shrinks the
//! whole input into a window of the canvas and fills the rest with grey.
//!
//! Objects keep their 3D position and distance, while their image grows by `scale`, as they
//! would for a camera of `scale` times the focal length. The projection of the zoomed input
//! says so ([`Zoom::projection`]), so a head that learns distances in a canonical camera
//! ([`crate::config::HeadConfig::distance_scale`]) gets the target that matches what it sees,
//! and training sees many focal lengths. The loader places the window so that the horizon
//! stays ([`Zoom::keeping_row`]). A head that learns metric distances would be taught that
//! one apparent size has many distances, so training refuses zoom for it (`train::setup`).
//!
//! In pixel-centre coordinates (the left edge of the image at -0.5), a column `u` of the input
//! moves to `scale * (u + 0.5 - left) - 0.5`, where `left` is the window's left edge in the
//! input; rows alike with `top`.

use crate::boxes::BBox;
use crate::camera::affine_projection;
use crate::rng::Rng;

/// The grey that fills what a zoomed-out input does not cover.
pub const FILL: f32 = 0.5;

/// One zoom: the focal length factor and where the window lies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Zoom {
    /// The focal length factor: objects look `scale` times larger.
    pub scale: f64,
    /// Where the window lies across its range, 0 (at the left) to 1 (at the right).
    pub along_x: f64,
    /// Where the window lies down its range, 0 (at the top) to 1 (at the bottom).
    pub along_y: f64,
}

/// A box of the input after a zoom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZoomedBox {
    /// The box clipped to the zoomed input.
    pub clipped: BBox,
    /// The share of the box's area inside the zoomed input, 0..=1.
    pub visible: f64,
}

impl Zoom {
    /// Draws a zoom whose scale is log-uniform in `[1 / max_scale, max_scale]` and whose
    /// window lies uniformly across its range; always three values from `rng`.
    pub fn draw(max_scale: f64, rng: &mut Rng) -> Zoom {
        let u = rng.uniform();
        let scale = (max_scale.max(1.0).ln() * (2.0 * u - 1.0)).exp();
        Zoom {
            scale,
            along_x: rng.uniform(),
            along_y: rng.uniform(),
        }
    }

    /// The same zoom with its window placed down the input so that `row` (in pixel-centre
    /// coordinates, clamped to the input of `height` rows) stays where it is. Placed at the
    /// principal point's row, the horizon of a level camera stays put, as it does for a lens
    /// of another focal length on the same mount: where an object stands then tells its
    /// canonical distance as it did before the zoom. A window placed anywhere else also
    /// moves the horizon, as pitching the camera would.
    pub fn keeping_row(self, row: f64, height: usize) -> Zoom {
        Zoom {
            along_y: ((row + 0.5) / height.max(1) as f64).clamp(0.0, 1.0),
            ..self
        }
    }

    /// The window's left and top edges in the input's pixel-edge coordinates, for an input of
    /// `width` x `height`: between 0 and `size - size / scale` (negative when zooming out).
    fn window(&self, width: usize, height: usize) -> (f64, f64) {
        let slack = |size: usize| size as f64 * (1.0 - 1.0 / self.scale);
        (self.along_x * slack(width), self.along_y * slack(height))
    }

    /// `[a, b]` of the column map `u -> a u + b` and of the row map, for an input of
    /// `width` x `height`.
    fn maps(&self, width: usize, height: usize) -> ([f64; 2], [f64; 2]) {
        let (left, top) = self.window(width, height);
        let s = self.scale;
        ([s, s * (0.5 - left) - 0.5], [s, s * (0.5 - top) - 0.5])
    }

    /// The projection of the zoomed input, from that of the input (`width` x `height`).
    pub fn projection(&self, p: &[f64; 12], width: usize, height: usize) -> [f64; 12] {
        let (x, y) = self.maps(width, height);
        affine_projection(p, x, y)
    }

    /// Where `b` (in the input's pixels) lies in the zoomed input, clipped to `[0, width - 1] x
    /// [0, height - 1]` as KITTI's labels are, and how much of it is left.
    pub fn place(&self, b: &BBox, width: usize, height: usize) -> ZoomedBox {
        let ([ax, bx], [ay, by]) = self.maps(width, height);
        let moved = BBox {
            left: (ax * f64::from(b.left) + bx) as f32,
            top: (ay * f64::from(b.top) + by) as f32,
            right: (ax * f64::from(b.right) + bx) as f32,
            bottom: (ay * f64::from(b.bottom) + by) as f32,
        };
        let (w, h) = (
            width.saturating_sub(1) as f32,
            height.saturating_sub(1) as f32,
        );
        let clipped = BBox {
            left: moved.left.clamp(0.0, w),
            top: moved.top.clamp(0.0, h),
            right: moved.right.clamp(0.0, w),
            bottom: moved.bottom.clamp(0.0, h),
        };
        let area = |b: &BBox| f64::from((b.right - b.left).max(0.0) * (b.bottom - b.top).max(0.0));
        let full = area(&moved);
        let visible = if full > 0.0 {
            (area(&clipped) / full).min(1.0)
        } else {
            let inside = |x: f32, hi: f32| (0.0..=hi).contains(&x);
            f64::from(u8::from(inside(moved.left, w) && inside(moved.top, h)))
        };
        ZoomedBox { clipped, visible }
    }

    /// The zoomed planar `[channels, height, width]` image of `chw`, sampled bilinearly (the
    /// outermost half pixels repeat the edge) with [`FILL`] where a pixel's centre falls
    /// outside the input.
    pub fn warp(&self, chw: &[f32], width: usize, height: usize) -> Vec<f32> {
        let ([ax, bx], [ay, by]) = self.maps(width, height);
        // The input coordinate of each output column and row, with its two taps and weight.
        let taps = |a: f64, b: f64, size: usize| -> Vec<Option<(usize, usize, f32)>> {
            (0..size)
                .map(|o| {
                    let u = (o as f64 - b) / a;
                    if !(-0.5..size as f64 - 0.5).contains(&u) {
                        return None;
                    }
                    let u = u.clamp(0.0, (size - 1) as f64);
                    let i = u.floor() as usize;
                    let j = (i + 1).min(size - 1);
                    Some((i, j, (u - i as f64) as f32))
                })
                .collect()
        };
        let columns = taps(ax, bx, width);
        let rows = taps(ay, by, height);
        let plane = width * height;
        let mut out = vec![FILL; chw.len()];
        for (src, dst) in chw.chunks_exact(plane).zip(out.chunks_exact_mut(plane)) {
            for (row, out_row) in rows.iter().zip(dst.chunks_exact_mut(width)) {
                let Some((r0, r1, fy)) = *row else { continue };
                let (top, bottom) = (&src[r0 * width..][..width], &src[r1 * width..][..width]);
                for (column, o) in columns.iter().zip(out_row.iter_mut()) {
                    let Some((c0, c1, fx)) = *column else {
                        continue;
                    };
                    let upper = top[c0] + fx * (top[c1] - top[c0]);
                    let lower = bottom[c0] + fx * (bottom[c1] - bottom[c0]);
                    *o = upper + fy * (lower - upper);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    fn zoom(scale: f64, along_x: f64, along_y: f64) -> Zoom {
        Zoom {
            scale,
            along_x,
            along_y,
        }
    }

    /// The box of these edges.
    fn bbox(left: f32, top: f32, right: f32, bottom: f32) -> BBox {
        BBox {
            left,
            top,
            right,
            bottom,
        }
    }

    #[test]
    fn scale_one_changes_nothing() {
        let (w, h) = (7, 5);
        let chw: Vec<f32> = (0..3 * w * h).map(|i| (i as f32 * 0.37).sin()).collect();
        for along in [0.0, 0.4, 1.0] {
            let z = zoom(1.0, along, 1.0 - along);
            assert_eq!(z.warp(&chw, w, h), chw);
            let b = bbox(1.25, 0.5, 4.0, 3.75);
            let placed = z.place(&b, w, h);
            assert_eq!(placed.clipped, b);
            assert_eq!(placed.visible, 1.0);
        }
    }

    #[test]
    fn the_projection_moves_points_as_the_pixels_move() {
        // A bright dot at the projection of a 3D point lands, after the warp, at the zoomed
        // projection of the same point.
        let (w, h) = (64usize, 48usize);
        let p = [
            50.0, 0.0, 31.5, 0.0, 0.0, 50.0, 23.5, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let point = [0.6, -0.3, 4.0];
        let pixel = Intrinsics::from_projection(&p).project(point).unwrap();
        let (u, v) = (pixel[0].round() as usize, pixel[1].round() as usize);
        let mut image = vec![0.0f32; w * h];
        image[v * w + u] = 1.0;
        for z in [zoom(2.0, 0.3, 0.6), zoom(1.0 / 1.5, 0.8, 0.2)] {
            let warped = z.warp(&image, w, h);
            let q = z.projection(&p, w, h);
            let expected = Intrinsics::from_projection(&q).project(point).unwrap();
            // The brightness-weighted centre of the warped dot.
            let (mut sum, mut su, mut sv) = (0.0f64, 0.0, 0.0);
            for (i, &x) in warped.iter().enumerate() {
                let x = if x == FILL { 0.0 } else { f64::from(x) };
                sum += x;
                su += x * (i % w) as f64;
                sv += x * (i / w) as f64;
            }
            assert!(sum > 0.0, "{z:?}: the dot left the image");
            let got = [su / sum, sv / sum];
            // The dot sat on the rounded pixel, not on the exact projection; bilinear taps
            // spread it over a pixel or two.
            let tolerance = 0.6;
            for k in 0..2 {
                let moved = expected[k] - z.scale * (pixel[k] - [u, v][k] as f64);
                assert!(
                    (got[k] - moved).abs() < tolerance,
                    "{z:?}: axis {k}: dot at {got:?}, projection says {moved}"
                );
            }
        }
    }

    #[test]
    fn boxes_follow_the_projection_and_are_clipped() {
        let (w, h) = (40usize, 20usize);
        let z = zoom(2.0, 1.0, 0.0);
        // The window is the right half of the top half: columns 19.5.. of the input, rows up
        // to 9.5.
        let inside = bbox(24.5, 2.0, 29.5, 6.0);
        let placed = z.place(&inside, w, h);
        assert_eq!(placed.visible, 1.0);
        let p = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let q = z.projection(&p, w, h);
        // With this projection a point (x, y, 1) is the pixel (x, y): the box's corners move as
        // points do.
        let corner = |x: f32, y: f32| {
            Intrinsics::from_projection(&q)
                .project([x.into(), y.into(), 1.0])
                .unwrap()
        };
        let c = corner(inside.left, inside.top);
        assert!((c[0] - f64::from(placed.clipped.left)).abs() < 1e-4);
        assert!((c[1] - f64::from(placed.clipped.top)).abs() < 1e-4);
        assert_eq!(placed.clipped.left, 2.0 * (24.5 + 0.5 - 20.0) - 0.5);

        // Half of this box is left of the window (it spans -8 to 8 once zoomed).
        let straddling = bbox(15.75, 2.0, 23.75, 6.0);
        let placed = z.place(&straddling, w, h);
        assert!((placed.visible - 0.5).abs() < 1e-6, "{placed:?}");
        assert_eq!(placed.clipped.left, 0.0);
        assert_eq!(placed.clipped.right, 8.0);
        // And this one wholly.
        let outside = bbox(1.0, 12.0, 5.0, 16.0);
        assert_eq!(z.place(&outside, w, h).visible, 0.0);
    }

    #[test]
    fn keeping_a_row_keeps_it_whatever_the_scale() {
        let (w, h) = (64usize, 24usize);
        let p = [
            40.0, 0.0, 31.5, 0.0, 0.0, 40.0, 10.25, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        for scale in [1.0 / 1.5, 1.3, 2.0] {
            let z = zoom(scale, 0.2, 0.9).keeping_row(p[6], h);
            let q = z.projection(&p, w, h);
            assert!(
                (q[6] - p[6]).abs() < 1e-9,
                "{scale}: cy {} -> {}",
                p[6],
                q[6]
            );
            assert!((q[5] - scale * p[5]).abs() < 1e-9);
        }
    }

    #[test]
    fn zooming_out_fills_the_rest_with_grey_and_keeps_the_image() {
        let (w, h) = (30usize, 12usize);
        let chw = vec![0.9f32; 3 * w * h];
        let z = zoom(0.5, 0.5, 0.5);
        let out = z.warp(&chw, w, h);
        // The image covers the middle half of each axis.
        let at = |c: usize, x: usize, y: usize| out[c * w * h + y * w + x];
        assert_eq!(at(0, 0, 0), FILL);
        assert_eq!(at(2, w - 1, h - 1), FILL);
        assert_eq!(at(1, w / 2, h / 2), 0.9);
        let covered = out.iter().filter(|&&x| x == 0.9).count();
        assert_eq!(covered, 3 * (w / 2) * (h / 2));
    }

    #[test]
    fn draws_stay_in_range_and_are_deterministic() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        for _ in 0..200 {
            let z = Zoom::draw(1.5, &mut a);
            assert_eq!(z, Zoom::draw(1.5, &mut b));
            assert!(
                (1.0 / 1.5 - 1e-12..=1.5 + 1e-12).contains(&z.scale),
                "{z:?}"
            );
            assert!((0.0..1.0).contains(&z.along_x) && (0.0..1.0).contains(&z.along_y));
        }
        assert_eq!(Zoom::draw(1.0, &mut a).scale, 1.0);
    }
}
