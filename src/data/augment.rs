//! Photometric augmentation (docs/method.md §5), an optional horizontal flip, and the network's
//! input size (resizing to it is [`super::resize`]).
//!
//! The photometric changes leave the geometry, and so every distance, alone. The flip keeps
//! every distance too (the mirrored scene is as far away), and the loader mirrors the labels
//! and the projection with it; it is off by default because docs/method.md §5 prescribes
//! photometric changes only. Random scaling and cropping are deliberately absent: the network
//! reads distance from apparent size under fixed intrinsics, so they would teach it wrong
//! distances. Images here are planar RGB f32 in [0, 1], `[3, h, w]`, the layout of one image
//! of a batch tensor.

use super::sensor::{self, SensorEffects};
use super::zoom::Zoom;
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

/// One photometric change: how often it happens and how strong it may be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chance {
    /// Probability of applying it to an image, 0..=1.
    pub probability: f64,
    /// Its strength; the meaning depends on the change (see [`AugmentConfig`]).
    pub strength: f64,
}

/// The photometric augmentation of docs/method.md §5.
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
    /// unused. Default: p 0 (off), docs/method.md §5 being photometric only.
    pub flip: Chance,
    /// A camera's effects ([`crate::data::sensor`]), those of `sensor_effects`, each drawn
    /// per image; strength unused. Default: p 0 (off): they are for closing the gap between
    /// synthetic and real frames, beyond the published set.
    pub sensor: Chance,
    /// Which camera effects `sensor` applies.
    pub sensor_effects: SensorEffects,
    /// Zoom ([`crate::data::zoom`]): the image seen through a camera of another focal length,
    /// with the labels and the projection to match; strength = the largest focal length
    /// factor, drawn log-uniformly in `[1/strength, strength]`. Default: p 0 (off): only a
    /// head with canonical distances can learn from it.
    pub zoom: Chance,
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
            sensor: Chance {
                probability: 0.0,
                strength: 0.0,
            },
            sensor_effects: SensorEffects::none(),
            zoom: Chance {
                probability: 0.0,
                strength: 1.0,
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
            sensor: off,
            sensor_effects: SensorEffects::none(),
            zoom: off,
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
        // Drawn only where the camera effects can happen, so that configurations without them
        // draw what they drew before these existed.
        let sensor = if self.sensor.probability > 0.0 && self.sensor_effects.any() {
            let (hit, _) = decide(&self.sensor);
            let seed = rng.next_u64();
            hit.then_some((self.sensor_effects, seed))
        } else {
            None
        };
        // Drawn only where it can happen, as the camera effects.
        let zoom = if self.zoom.probability > 0.0 && self.zoom.strength > 1.0 {
            let hit = rng.uniform() < self.zoom.probability;
            let zoom = Zoom::draw(self.zoom.strength, rng);
            hit.then_some(zoom)
        } else {
            None
        };
        Augmentation {
            blur_sigma: (blur && self.blur.strength > 0.0)
                .then_some((ub * self.blur.strength) as f32),
            saturation: sat.then(|| log_factor(self.saturation.strength, us)),
            brightness: bri.then(|| log_factor(self.brightness.strength, uv)),
            invert: inv,
            flip,
            sensor,
            zoom,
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
    /// Camera effects, drawn from a generator of this seed.
    pub sensor: Option<(SensorEffects, u64)>,
    /// Zoom (the caller moves the labels and the projection to match).
    pub zoom: Option<Zoom>,
}

impl Augmentation {
    /// Applies the changes to a planar `[3, height, width]` image in [0, 1], in the order
    /// zoom, camera effects, saturation, brightness, blur, inversion, flip. The result stays
    /// in [0, 1].
    pub fn apply(&self, chw: &mut [f32], width: usize, height: usize) {
        let n = width * height;
        assert_eq!(chw.len(), 3 * n, "Augmentation::apply: image length");
        if let Some(zoom) = self.zoom {
            let zoomed = zoom.warp(chw, width, height);
            chw.copy_from_slice(&zoomed);
        }
        if let Some((effects, seed)) = self.sensor {
            sensor::apply_planar(chw, width, height, &effects, &mut Rng::new(seed));
        }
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
    fn camera_effects_apply_only_where_asked_and_keep_the_other_draws() {
        let with_sensor = AugmentConfig {
            sensor: Chance {
                probability: 1.0,
                strength: 0.0,
            },
            sensor_effects: SensorEffects::all(),
            ..AugmentConfig::default()
        };
        // Off by default, and then the draws are those of a configuration without them.
        let (mut a, mut b) = (Rng::new(4), Rng::new(4));
        let plain = AugmentConfig::default().draw(&mut a);
        assert_eq!(plain.sensor, None);
        let drawn = with_sensor.draw(&mut b);
        assert_eq!(
            Augmentation {
                sensor: None,
                ..drawn
            },
            plain
        );
        let (w, h) = (24, 16);
        let image: Vec<f32> = (0..3 * w * h).map(|i| (i % 37) as f32 / 40.0).collect();
        let run = |aug: &Augmentation| {
            let mut x = image.clone();
            aug.apply(&mut x, w, h);
            x
        };
        let changed = run(&drawn);
        assert_eq!(changed, run(&drawn), "the same draw gives the same image");
        assert_ne!(changed, run(&plain));
        assert!(changed.iter().all(|v| (0.0..=1.0).contains(v)));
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
    fn zoom_is_drawn_last_and_changes_no_other_draw() {
        let zooming = AugmentConfig {
            zoom: Chance {
                probability: 0.5,
                strength: 1.5,
            },
            ..AugmentConfig::default()
        };
        let mut zooms = 0;
        for seed in 0..400 {
            let plain = AugmentConfig::default().draw(&mut Rng::new(seed));
            let zoomed = zooming.draw(&mut Rng::new(seed));
            assert_eq!(
                Augmentation {
                    zoom: None,
                    ..zoomed
                },
                plain
            );
            zooms += usize::from(zoomed.zoom.is_some());
            let z = zoomed.zoom.map_or(1.0, |z| z.scale);
            assert!((1.0 / 1.5 - 1e-12..=1.5 + 1e-12).contains(&z));
        }
        assert!((150..250).contains(&zooms), "{zooms} of 400 at p = 0.5");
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
            sensor: None,
            zoom: Some(Zoom {
                scale: 1.3,
                along_x: 0.5,
                along_y: 0.5,
            }),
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
}
