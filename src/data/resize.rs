//! Resizing camera images to the network input: a separable triangle filter from 8-bit RGB or
//! BGR rows with any stride into planar RGB f32 in [0, 1], with every buffer kept between
//! calls so that a robot's steady state allocates nothing.

use image::RgbImage;

use super::augment::InputSize;

/// The order of the three bytes of a pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelOrder {
    /// Red, green, blue (what `image` decodes).
    Rgb,
    /// Blue, green, red (OpenCV's and many cameras' order).
    Bgr,
}

impl ChannelOrder {
    /// Where red, green and blue sit in a pixel.
    fn offsets(self) -> [usize; 3] {
        match self {
            ChannelOrder::Rgb => [0, 1, 2],
            ChannelOrder::Bgr => [2, 1, 0],
        }
    }
}

/// Why a pixel buffer cannot be viewed as an image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PixelViewError {
    /// Zero width or height.
    #[error("the image is empty ({width}x{height})")]
    Empty {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
    },
    /// A row's stride cannot hold its pixels.
    #[error("a stride of {stride} bytes is smaller than a row of {width} pixels ({} bytes)", 3 * width)]
    Stride {
        /// Bytes from one row to the next.
        stride: usize,
        /// Width in pixels.
        width: usize,
    },
    /// The buffer ends before the last row does.
    #[error("a buffer of {len} bytes is too small for {width}x{height} pixels with a stride of {stride} bytes ({needed} bytes)")]
    TooSmall {
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        needed: usize,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Bytes from one row to the next.
        stride: usize,
    },
}

/// A borrowed 8-bit, 3-channel image: `height` rows of `width` pixels, row `y` starting at
/// byte `y * stride`.
#[derive(Debug, Clone, Copy)]
pub struct PixelView<'a> {
    pixels: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    order: ChannelOrder,
}

impl<'a> PixelView<'a> {
    /// Checks that `pixels` holds the image; `stride` is in bytes, at least `3 * width`.
    pub fn new(
        pixels: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
        order: ChannelOrder,
    ) -> Result<Self, PixelViewError> {
        if width == 0 || height == 0 {
            return Err(PixelViewError::Empty { width, height });
        }
        let row = width
            .checked_mul(3)
            .ok_or(PixelViewError::Stride { stride, width })?;
        if stride < row {
            return Err(PixelViewError::Stride { stride, width });
        }
        let needed = stride
            .checked_mul(height - 1)
            .and_then(|n| n.checked_add(row))
            .unwrap_or(usize::MAX);
        if pixels.len() < needed {
            return Err(PixelViewError::TooSmall {
                len: pixels.len(),
                needed,
                width,
                height,
                stride,
            });
        }
        Ok(Self {
            pixels,
            width,
            height,
            stride,
            order,
        })
    }

    /// An `image` crate RGB image (never empty-checked: an empty one resizes to black).
    pub fn rgb(image: &'a RgbImage) -> Self {
        let width = image.width() as usize;
        Self {
            pixels: image.as_raw(),
            width,
            height: image.height() as usize,
            stride: 3 * width,
            order: ChannelOrder::Rgb,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels of row `y`, `3 * width` bytes.
    fn row(&self, y: usize) -> &[u8] {
        &self.pixels[y * self.stride..y * self.stride + 3 * self.width]
    }
}

/// The source samples and weights of one output sample of a 1-D resampling.
#[derive(Debug)]
struct Taps {
    /// First source index.
    first: usize,
    /// Weights of source indices `first..first + weights.len()`, summing to 1.
    weights: Vec<f32>,
}

/// Triangle-filter taps for resampling `src_len` samples to `dst_len`. Output `i` is centred on
/// source coordinate `(i + 0.5) / s - 0.5` with `s = dst_len / src_len`, the mapping of
/// [`crate::camera::scale_coordinate`]; the triangle's radius is one source sample when
/// enlarging and `1 / s` when shrinking, so that a shrunk image averages every source pixel
/// (no aliasing of far, small objects). Taps outside the image are dropped and the rest
/// renormalised.
fn triangle_taps(src_len: usize, dst_len: usize) -> Vec<Taps> {
    let scale = dst_len as f64 / src_len as f64;
    let radius = (1.0 / scale).max(1.0);
    (0..dst_len)
        .map(|i| {
            let centre = (i as f64 + 0.5) / scale - 0.5;
            let lo = ((centre - radius).floor() + 1.0).max(0.0) as usize;
            let hi = ((centre + radius).ceil() - 1.0).min(src_len as f64 - 1.0) as usize;
            let mut weights: Vec<f32> = (lo..=hi.max(lo))
                .map(|j| (1.0 - (j as f64 - centre).abs() / radius).max(0.0) as f32)
                .collect();
            let sum: f32 = weights.iter().sum();
            if sum > 0.0 {
                weights.iter_mut().for_each(|w| *w /= sum);
            } else {
                // Only when the image is a single pixel wide: copy it.
                weights = vec![1.0];
            }
            Taps { first: lo, weights }
        })
        .collect()
}

/// Resizes images to a network input, keeping its filter taps and intermediate rows from call
/// to call: after the first image of a size it allocates nothing.
#[derive(Debug, Default)]
pub struct Resizer {
    /// `(source width, source height, width, height)` the taps were made for.
    made_for: Option<[usize; 4]>,
    cols: Vec<Taps>,
    rows: Vec<Taps>,
    /// The source rows resized to the output width, interleaved RGB, still 0..255.
    wide: Vec<f32>,
    /// One output row, interleaved RGB, being accumulated.
    acc: Vec<f32>,
}

impl Resizer {
    /// A resizer with no buffers yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Resizes `src` to `size` with a separable triangle filter and writes it as planar RGB in
    /// [0, 1] into `dst`, which holds `3 * width * height` values. The triangle is one source pixel
    /// wide when enlarging and widened to the shrink factor when shrinking, so that every source
    /// pixel counts (far, small objects do not alias). Pixel centres map as
    /// [`crate::camera::scale_coordinate`] says, so intrinsics scaled with it stay exact; at the
    /// same size the image is copied unchanged.
    pub fn resize(&mut self, src: &PixelView, size: InputSize, dst: &mut [f32]) {
        let (w, h) = (size.width() as usize, size.height() as usize);
        let (w0, h0) = (src.width, src.height);
        assert_eq!(dst.len(), 3 * w * h, "Resizer::resize: destination length");
        if w0 == 0 || h0 == 0 {
            dst.fill(0.0);
            return;
        }
        if self.made_for != Some([w0, h0, w, h]) {
            self.cols = triangle_taps(w0, w);
            self.rows = triangle_taps(h0, h);
            self.wide.resize(h0 * w * 3, 0.0);
            self.acc.resize(w * 3, 0.0);
            self.made_for = Some([w0, h0, w, h]);
        }
        let [r_at, g_at, b_at] = src.order.offsets();
        for (y, out) in self.wide.chunks_exact_mut(w * 3).enumerate() {
            let row = src.row(y);
            for (x, taps) in self.cols.iter().enumerate() {
                let mut acc = [0.0f32; 3];
                for (k, &weight) in taps.weights.iter().enumerate() {
                    let p = &row[(taps.first + k) * 3..(taps.first + k) * 3 + 3];
                    acc[0] += weight * p[r_at] as f32;
                    acc[1] += weight * p[g_at] as f32;
                    acc[2] += weight * p[b_at] as f32;
                }
                out[x * 3..x * 3 + 3].copy_from_slice(&acc);
            }
        }
        let (r, rest) = dst.split_at_mut(w * h);
        let (g, b) = rest.split_at_mut(w * h);
        for (y, taps) in self.rows.iter().enumerate() {
            self.acc.fill(0.0);
            for (k, &weight) in taps.weights.iter().enumerate() {
                let src_row = &self.wide[(taps.first + k) * w * 3..(taps.first + k + 1) * w * 3];
                for (a, &v) in self.acc.iter_mut().zip(src_row) {
                    *a += weight * v;
                }
            }
            for x in 0..w {
                let i = y * w + x;
                r[i] = (self.acc[3 * x] / 255.0).clamp(0.0, 1.0);
                g[i] = (self.acc[3 * x + 1] / 255.0).clamp(0.0, 1.0);
                b[i] = (self.acc[3 * x + 2] / 255.0).clamp(0.0, 1.0);
            }
        }
    }
}

/// [`Resizer::resize`] of an RGB image, with buffers made for this one call.
pub fn resize_into(src: &RgbImage, size: InputSize, dst: &mut [f32]) {
    Resizer::new().resize(&PixelView::rgb(src), size, dst);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic textured picture: gradients plus a checkerboard, all channels different.
    fn texture(width: u32, height: u32) -> RgbImage {
        RgbImage::from_fn(width, height, |x, y| {
            let check = if (x / 3 + y / 2) % 2 == 0 { 60 } else { 0 };
            image::Rgb([
                (x * 255 / width) as u8,
                (y * 255 / height) as u8 / 2 + check,
                ((x * 7 + y * 13) % 256) as u8,
            ])
        })
    }

    #[test]
    fn resize_agrees_with_the_image_crates_triangle_filter() {
        for (w0, h0, w, h) in [
            (1242, 375, 416, 128),
            (200, 61, 416, 128),
            (100, 40, 96, 32),
        ] {
            let src = texture(w0, h0);
            let size = InputSize::new(w, h).unwrap();
            let mut ours = vec![0.0; 3 * (w * h) as usize];
            resize_into(&src, size, &mut ours);
            let reference =
                image::imageops::resize(&src, w, h, image::imageops::FilterType::Triangle);
            let n = (w * h) as usize;
            let mut worst = 0.0f32;
            let mut total = 0.0f64;
            for (i, p) in reference.pixels().enumerate() {
                for c in 0..3 {
                    let d = (ours[c * n + i] - p.0[c] as f32 / 255.0).abs();
                    worst = worst.max(d);
                    total += d as f64;
                }
            }
            let mean = total / (3 * n) as f64;
            // Same filter; they differ only in edge handling and rounding to u8.
            assert!(mean < 0.004, "{w0}x{h0} -> {w}x{h}: mean difference {mean}");
            assert!(
                worst < 0.2,
                "{w0}x{h0} -> {w}x{h}: worst difference {worst}"
            );
        }
    }

    #[test]
    fn resize_to_the_same_size_copies_and_keeps_flat_fields_flat() {
        let src = texture(64, 32);
        let mut dst = vec![0.0; 3 * 64 * 32];
        resize_into(&src, InputSize::new(64, 32).unwrap(), &mut dst);
        for (i, p) in src.pixels().enumerate() {
            for c in 0..3 {
                assert_eq!(dst[c * 64 * 32 + i], p.0[c] as f32 / 255.0);
            }
        }
        let flat = RgbImage::from_pixel(1242, 375, image::Rgb([51, 102, 204]));
        let mut dst = vec![0.0; 3 * 416 * 128];
        resize_into(&flat, InputSize::new(416, 128).unwrap(), &mut dst);
        for (c, want) in [0.2f32, 0.4, 0.8].into_iter().enumerate() {
            let plane = &dst[c * 416 * 128..(c + 1) * 416 * 128];
            assert!(plane.iter().all(|v| (v - want).abs() < 1e-5), "channel {c}");
        }
    }

    #[test]
    fn resize_maps_pixel_centres_and_input_sizes_are_checked() {
        // Dark left half, bright right half, halved in width: the edge stays in the middle.
        let mut src = RgbImage::new(64, 32);
        for (x, _, p) in src.enumerate_pixels_mut() {
            *p = image::Rgb(if x >= 32 { [255, 255, 255] } else { [0, 0, 0] });
        }
        let size = InputSize::new(32, 32).unwrap();
        let mut dst = vec![0.0; 3 * 32 * 32];
        resize_into(&src, size, &mut dst);
        assert!(dst[0] < 0.01 && dst[31] > 0.99, "{} {}", dst[0], dst[31]);
        assert!(
            (dst[15] + dst[16] - 1.0).abs() < 0.02,
            "symmetric about the middle"
        );
        assert!(InputSize::new(416, 128).is_ok());
        assert!(InputSize::new(400, 128).is_err());
        assert!(InputSize::new(0, 128).is_err());
        assert_eq!(
            "416x128".parse::<InputSize>(),
            InputSize::new(416, 128).map_err(|e| e.to_string())
        );
        assert!("416".parse::<InputSize>().is_err());
    }

    #[test]
    fn views_check_their_buffers_and_bgr_strided_rows_resize_like_rgb() {
        let src = texture(37, 11);
        let size = InputSize::new(32, 32).unwrap();
        let mut want = vec![0.0; 3 * 32 * 32];
        resize_into(&src, size, &mut want);
        // The same picture as BGR with 5 bytes of padding per row.
        let stride = 37 * 3 + 5;
        let mut bgr = vec![0u8; stride * 11];
        for (x, y, p) in src.enumerate_pixels() {
            let at = y as usize * stride + x as usize * 3;
            bgr[at..at + 3].copy_from_slice(&[p.0[2], p.0[1], p.0[0]]);
        }
        let view = PixelView::new(&bgr, 37, 11, stride, ChannelOrder::Bgr).unwrap();
        let mut resizer = Resizer::new();
        let mut got = vec![0.0; 3 * 32 * 32];
        for _ in 0..2 {
            resizer.resize(&view, size, &mut got);
            assert_eq!(got, want);
        }
        // The last row needs no padding after it.
        assert!(PixelView::new(
            &bgr[..stride * 10 + 37 * 3],
            37,
            11,
            stride,
            ChannelOrder::Bgr
        )
        .is_ok());
        assert!(matches!(
            PixelView::new(
                &bgr[..stride * 10 + 37 * 3 - 1],
                37,
                11,
                stride,
                ChannelOrder::Bgr
            ),
            Err(PixelViewError::TooSmall { .. })
        ));
        assert!(matches!(
            PixelView::new(&bgr, 37, 11, 37 * 3 - 1, ChannelOrder::Bgr),
            Err(PixelViewError::Stride { .. })
        ));
        assert!(matches!(
            PixelView::new(&bgr, 0, 11, stride, ChannelOrder::Bgr),
            Err(PixelViewError::Empty { .. })
        ));
        assert!(PixelView::new(&bgr, usize::MAX / 2, 11, usize::MAX, ChannelOrder::Rgb).is_err());
        assert!(PixelView::new(&bgr, 37, usize::MAX, stride, ChannelOrder::Rgb).is_err());
    }
}
