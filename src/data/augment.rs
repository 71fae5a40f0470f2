//! Photometric augmentation (METHOD.md §5), an optional horizontal flip, and resizing to the
//! network input.
//!
//! The photometric changes leave the geometry, and so every distance, alone. The flip keeps
//! every distance too (the mirrored scene is as far away), and the loader mirrors the labels
//! and the projection with it; it is off by default because METHOD.md §5 prescribes
//! photometric changes only. Random scaling and cropping are deliberately absent: the network
//! reads distance from apparent size under fixed intrinsics, so they would teach it wrong
//! distances. Images here are planar RGB f32 in [0, 1], `[3, h, w]`, the layout of one image
//! of a batch tensor.

use image::RgbImage;

use crate::rng::Rng;

/// The largest input side accepted, far beyond any real use, so that a typo cannot allocate
/// gigabytes per batch.
pub const MAX_INPUT_SIDE: u32 = 8192;

/// A network input size: width and height, both positive multiples of 32 (the output stride).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct InputSize {
    width: u32,
    height: u32,
}

/// An input size that is not a positive multiple of 32 or is too large.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("input size {width}x{height}: width and height must be positive multiples of 32, at most {MAX_INPUT_SIDE}")]
pub struct InputSizeError {
    /// The width asked for.
    pub width: u32,
    /// The height asked for.
    pub height: u32,
}

impl InputSize {
    /// Checks and wraps a size.
    pub fn new(width: u32, height: u32) -> Result<InputSize, InputSizeError> {
        let ok = |s: u32| s > 0 && s.is_multiple_of(32) && s <= MAX_INPUT_SIDE;
        if ok(width) && ok(height) {
            Ok(InputSize { width, height })
        } else {
            Err(InputSizeError { width, height })
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
}

impl std::str::FromStr for InputSize {
    type Err = String;

    /// Parses `WIDTHxHEIGHT`, e.g. `416x128`.
    fn from_str(s: &str) -> Result<InputSize, String> {
        let (w, h) = s
            .split_once('x')
            .ok_or_else(|| format!("input size {s:?}: expected WIDTHxHEIGHT, e.g. 416x128"))?;
        let parse = |t: &str| {
            t.trim()
                .parse::<u32>()
                .map_err(|_| format!("input size {s:?}: expected WIDTHxHEIGHT, e.g. 416x128"))
        };
        InputSize::new(parse(w)?, parse(h)?).map_err(|e| e.to_string())
    }
}

/// The source samples and weights of one output sample of a 1-D resampling.
struct Taps {
    /// First source index.
    first: usize,
    /// Weights of source indices `first..first + weights.len()`, summing to 1.
    weights: Vec<f32>,
}

/// Triangle-filter taps for resampling `src_len` samples to `dst_len`. Output `i` is centred on
/// source coordinate `(i + 0.5) / s - 0.5` with `s = dst_len / src_len`, the mapping of
/// [`super::geometry::scale_coordinate`]; the triangle's radius is one source sample when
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

/// Resizes `src` to `size` with a separable triangle filter and writes it as planar RGB in
/// [0, 1] into `dst`, which holds `3 * width * height` values. The triangle is one source pixel
/// wide when enlarging and widened to the shrink factor when shrinking, so that every source
/// pixel counts (far, small objects do not alias). Pixel centres map as
/// [`super::geometry::scale_coordinate`] says, so intrinsics scaled with it stay exact; at the
/// same size the image is copied unchanged.
pub fn resize_into(src: &RgbImage, size: InputSize, dst: &mut [f32]) {
    let (w, h) = (size.width as usize, size.height as usize);
    let (w0, h0) = (src.width() as usize, src.height() as usize);
    assert_eq!(dst.len(), 3 * w * h, "resize_into: destination length");
    if w0 == 0 || h0 == 0 {
        dst.fill(0.0);
        return;
    }
    let (cols, rows) = (triangle_taps(w0, w), triangle_taps(h0, h));
    let pixels = src.as_raw();
    // Horizontal pass: every source row to the output width, interleaved RGB, still 0..255.
    let mut wide = vec![0.0f32; h0 * w * 3];
    for (y, out) in wide.chunks_exact_mut(w * 3).enumerate() {
        let row = &pixels[y * w0 * 3..(y + 1) * w0 * 3];
        for (x, taps) in cols.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (k, &weight) in taps.weights.iter().enumerate() {
                let p = &row[(taps.first + k) * 3..(taps.first + k) * 3 + 3];
                for c in 0..3 {
                    acc[c] += weight * p[c] as f32;
                }
            }
            out[x * 3..x * 3 + 3].copy_from_slice(&acc);
        }
    }
    // Vertical pass into the three planes, scaled to [0, 1].
    let (r, rest) = dst.split_at_mut(w * h);
    let (g, b) = rest.split_at_mut(w * h);
    let mut acc = vec![0.0f32; w * 3];
    for (y, taps) in rows.iter().enumerate() {
        acc.fill(0.0);
        for (k, &weight) in taps.weights.iter().enumerate() {
            let src_row = &wide[(taps.first + k) * w * 3..(taps.first + k + 1) * w * 3];
            for (a, &v) in acc.iter_mut().zip(src_row) {
                *a += weight * v;
            }
        }
        for x in 0..w {
            let i = y * w + x;
            r[i] = (acc[3 * x] / 255.0).clamp(0.0, 1.0);
            g[i] = (acc[3 * x + 1] / 255.0).clamp(0.0, 1.0);
            b[i] = (acc[3 * x + 2] / 255.0).clamp(0.0, 1.0);
        }
    }
}

/// One photometric change: how often it happens and how strong it may be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chance {
    /// Probability of applying it to an image, 0..=1.
    pub probability: f64,
    /// Its strength; the meaning depends on the change (see [`AugmentConfig`]).
    pub strength: f64,
}

/// The photometric augmentation of METHOD.md §5.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AugmentConfig {
    /// Gaussian blur; strength = largest sigma in input pixels, drawn uniformly from
    /// `0..strength`. Default: p 0.1, sigma up to 1.5 (mild: far cars are a few pixels tall).
    pub blur: Chance,
    /// HSV saturation scaling; strength `s` draws a factor log-uniformly in `[1/s, s]`.
    /// Default: p 0.5, s 1.5 (YOLOv2's `saturation=1.5`).
    pub saturation: Chance,
    /// Brightness (HSV value) scaling; strength `s` draws a factor log-uniformly in `[1/s, s]`.
    /// Default: p 0.5, s 1.5 (YOLOv2's `exposure=1.5`).
    pub brightness: Chance,
    /// RGB inversion, `c -> 1 - c`; strength unused. Default: p 0.05 (rare: inverted images
    /// are far from the test distribution, a regulariser rather than a likely condition).
    pub invert: Chance,
    /// Horizontal flip, with the labels and the projection mirrored to match; strength
    /// unused. Default: p 0 (off), METHOD.md §5 being photometric only.
    pub flip: Chance,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig {
            blur: Chance {
                probability: 0.1,
                strength: 1.5,
            },
            saturation: Chance {
                probability: 0.5,
                strength: 1.5,
            },
            brightness: Chance {
                probability: 0.5,
                strength: 1.5,
            },
            invert: Chance {
                probability: 0.05,
                strength: 0.0,
            },
            flip: Chance {
                probability: 0.0,
                strength: 0.0,
            },
        }
    }
}

impl AugmentConfig {
    /// No augmentation at all (validation, evaluation).
    pub fn none() -> Self {
        let off = Chance {
            probability: 0.0,
            strength: 0.0,
        };
        AugmentConfig {
            blur: off,
            saturation: off,
            brightness: off,
            invert: off,
            flip: off,
        }
    }

    /// Draws the changes for one image. Every decision draws the same number of values
    /// whatever its outcome, so that changing one probability does not reshuffle the others.
    pub fn draw(&self, rng: &mut Rng) -> Augmentation {
        let mut decide = |c: &Chance| {
            let hit = rng.uniform() < c.probability;
            let u = rng.uniform();
            (hit, u)
        };
        let log_factor = |s: f64, u: f64| {
            let s = s.max(1.0);
            (s.ln() * (2.0 * u - 1.0)).exp() as f32
        };
        let (blur, ub) = decide(&self.blur);
        let (sat, us) = decide(&self.saturation);
        let (bri, uv) = decide(&self.brightness);
        let (inv, _) = decide(&self.invert);
        let (flip, _) = decide(&self.flip);
        Augmentation {
            blur_sigma: (blur && self.blur.strength > 0.0)
                .then_some((ub * self.blur.strength) as f32),
            saturation: sat.then(|| log_factor(self.saturation.strength, us)),
            brightness: bri.then(|| log_factor(self.brightness.strength, uv)),
            invert: inv,
            flip,
        }
    }
}

/// The changes drawn for one image.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Augmentation {
    /// Gaussian blur with this sigma in pixels.
    pub blur_sigma: Option<f32>,
    /// Saturation factor.
    pub saturation: Option<f32>,
    /// Brightness factor.
    pub brightness: Option<f32>,
    /// Invert the colours.
    pub invert: bool,
    /// Mirror left to right (the caller mirrors the labels and the projection to match).
    pub flip: bool,
}

impl Augmentation {
    /// Applies the changes to a planar `[3, height, width]` image in [0, 1], in the order
    /// saturation, brightness, blur, inversion, flip. The result stays in [0, 1].
    pub fn apply(&self, chw: &mut [f32], width: usize, height: usize) {
        let n = width * height;
        assert_eq!(chw.len(), 3 * n, "Augmentation::apply: image length");
        if self.saturation.is_some() || self.brightness.is_some() {
            let (r, rest) = chw.split_at_mut(n);
            let (g, b) = rest.split_at_mut(n);
            for i in 0..n {
                let mut p = [r[i], g[i], b[i]];
                if let Some(k) = self.saturation {
                    p = scale_saturation(p, k);
                }
                if let Some(k) = self.brightness {
                    p = scale_value(p, k);
                }
                [r[i], g[i], b[i]] = p;
            }
        }
        if let Some(sigma) = self.blur_sigma {
            for plane in chw.chunks_exact_mut(n) {
                gaussian_blur(plane, width, height, sigma);
            }
        }
        if self.invert {
            for x in chw.iter_mut() {
                *x = 1.0 - *x;
            }
        }
        if self.flip && width > 0 {
            for row in chw.chunks_exact_mut(width) {
                row.reverse();
            }
        }
    }
}

/// HSV saturation times `k`, clamped to 1, with hue and value kept. In RGB: every channel moves
/// away from (or towards) the maximum, `c' = v - k' (v - c)`, where `k'` stops at the factor
/// that brings the minimum channel to 0. Exact, and cheaper than a round trip through HSV.
fn scale_saturation(p: [f32; 3], k: f32) -> [f32; 3] {
    let v = p[0].max(p[1]).max(p[2]);
    let min = p[0].min(p[1]).min(p[2]);
    if v <= min {
        return p; // grey: no hue to saturate
    }
    let k = k.min(v / (v - min));
    p.map(|c| (v - k * (v - c)).clamp(0.0, 1.0))
}

/// HSV value times `k`, clamped to 1, with hue and saturation kept: all channels scale by the
/// same factor, limited so that the largest reaches at most 1.
fn scale_value(p: [f32; 3], k: f32) -> [f32; 3] {
    let v = p[0].max(p[1]).max(p[2]);
    let k = if v > 0.0 { k.min(1.0 / v) } else { k };
    p.map(|c| (c * k).clamp(0.0, 1.0))
}

/// Separable Gaussian blur of one plane, radius `ceil(3 sigma)`, edges clamped.
pub fn gaussian_blur(plane: &mut [f32], width: usize, height: usize, sigma: f32) {
    if sigma <= 0.0 || width == 0 || height == 0 {
        return;
    }
    let radius = (3.0 * sigma).ceil().min(64.0) as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let mut tmp = vec![0.0f32; plane.len()];
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    for y in 0..height {
        let row = &plane[y * width..(y + 1) * width];
        for x in 0..width {
            tmp[y * width + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, w)| w * row[clamp(x as isize + k as isize - radius, width)])
                .sum();
        }
    }
    for y in 0..height {
        for x in 0..width {
            plane[y * width + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, w)| w * tmp[clamp(y as isize + k as isize - radius, height) * width + x])
                .sum();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb_to_hsv(p: [f32; 3]) -> [f32; 3] {
        let v = p[0].max(p[1]).max(p[2]);
        let min = p[0].min(p[1]).min(p[2]);
        let c = v - min;
        let s = if v > 0.0 { c / v } else { 0.0 };
        let h = if c == 0.0 {
            0.0
        } else if v == p[0] {
            ((p[1] - p[2]) / c).rem_euclid(6.0)
        } else if v == p[1] {
            (p[2] - p[0]) / c + 2.0
        } else {
            (p[0] - p[1]) / c + 4.0
        };
        [h, s, v]
    }

    #[test]
    fn saturation_and_value_scale_only_their_hsv_component() {
        let mut rng = Rng::new(5);
        for _ in 0..1000 {
            let p = [
                rng.uniform() as f32,
                rng.uniform() as f32,
                rng.uniform() as f32,
            ];
            let k = rng.range(0.5, 2.0) as f32;
            let (a, b) = (rgb_to_hsv(p), rgb_to_hsv(scale_saturation(p, k)));
            assert!(
                (a[0] - b[0]).abs() < 1e-3 && (a[2] - b[2]).abs() < 1e-6,
                "{p:?} {k}"
            );
            assert!(
                (b[1] - (a[1] * k).min(1.0)).abs() < 1e-4,
                "{p:?} {k}: {a:?} {b:?}"
            );
            let c = rgb_to_hsv(scale_value(p, k));
            assert!(
                (a[0] - c[0]).abs() < 1e-3 && (a[1] - c[1]).abs() < 1e-4,
                "{p:?} {k}"
            );
            assert!((c[2] - (a[2] * k).min(1.0)).abs() < 1e-6);
        }
    }

    #[test]
    fn blur_keeps_the_mean_and_spreads_a_point() {
        let (w, h) = (21, 15);
        let mut plane = vec![0.0f32; w * h];
        plane[7 * w + 10] = 1.0;
        gaussian_blur(&mut plane, w, h, 1.0);
        let sum: f32 = plane.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        let centre = plane[7 * w + 10];
        assert!(
            (centre - 1.0 / (2.0 * std::f32::consts::PI)).abs() < 0.01,
            "{centre}"
        );
        assert!(plane[7 * w + 11] < centre && plane[7 * w + 11] > 0.05);
    }

    #[test]
    fn draws_follow_the_probabilities_and_strengths() {
        let cfg = AugmentConfig {
            invert: Chance {
                probability: 0.3,
                strength: 0.0,
            },
            ..AugmentConfig::default()
        };
        let mut rng = Rng::new(9);
        let n = 20_000;
        let draws: Vec<Augmentation> = (0..n).map(|_| cfg.draw(&mut rng)).collect();
        let share = |f: &dyn Fn(&Augmentation) -> bool| {
            draws.iter().filter(|a| f(a)).count() as f64 / n as f64
        };
        assert!((share(&|a| a.invert) - 0.3).abs() < 0.02);
        assert!((share(&|a| a.blur_sigma.is_some()) - 0.1).abs() < 0.01);
        assert!((share(&|a| a.saturation.is_some()) - 0.5).abs() < 0.02);
        assert_eq!(share(&|a| a.flip), 0.0, "off by default");
        for a in &draws {
            assert!(a.saturation.is_none_or(|k| (1.0 / 1.5..=1.5).contains(&k)));
            assert!(a.blur_sigma.is_none_or(|s| (0.0..1.5).contains(&s)));
        }
        let none = AugmentConfig::none();
        assert_eq!(none.draw(&mut rng), Augmentation::default());
    }

    #[test]
    fn apply_inverts_and_stays_in_range() {
        let mut img = vec![0.2f32, 0.9, 0.5, 0.1, 0.4, 0.7];
        Augmentation {
            invert: true,
            brightness: Some(3.0),
            saturation: Some(4.0),
            blur_sigma: Some(0.7),
            flip: false,
        }
        .apply(&mut img, 2, 1);
        assert!(img.iter().all(|x| (0.0..=1.0).contains(x)), "{img:?}");
    }

    #[test]
    fn flip_mirrors_every_row_of_every_plane() {
        // [3, 2, 3]: value = 100 * channel + 10 * row + column.
        let mut img: Vec<f32> = (0..18)
            .map(|i| (100 * (i / 6) + 10 * (i % 6 / 3) + i % 3) as f32)
            .collect();
        let flip = Augmentation {
            flip: true,
            ..Augmentation::default()
        };
        flip.apply(&mut img, 3, 2);
        assert_eq!(&img[..6], &[2.0, 1.0, 0.0, 12.0, 11.0, 10.0]);
        assert_eq!(&img[12..], &[202.0, 201.0, 200.0, 212.0, 211.0, 210.0]);
    }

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
}
