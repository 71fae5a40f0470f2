//! A camera's optics, sensor and processing applied to an RGB image: what a photograph has and
//! a clean render lacks. Each effect is switched on by name ([`SensorEffects`]) and drawn at
//! random per image within ranges typical of automotive cameras; the synthetic generator
//! applies them to its frames (domain randomisation of the sensor) and training can apply them
//! as augmentation. Labels are unchanged by all of them: none moves the scene.
//!
//! The pipeline runs in linear light, in the order a camera applies it: lens (vignetting,
//! chromatic shift, blur, motion blur), sensor (exposure, white balance, shot and read noise),
//! then processing (tone curve and sRGB encoding, JPEG-like block compression).

use image::RgbImage;

use super::augment::gaussian_blur;
use crate::rng::Rng;

/// One effect of [`apply`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Effect {
    /// Brightness falling towards the corners (cos^4-like, up to 45% at the corner).
    Vignetting,
    /// Red and blue magnified against green about the image centre (lateral chromatic
    /// aberration), up to 0.3%.
    Chromatic,
    /// Gaussian defocus, sigma up to 1.2 pixels.
    Blur,
    /// A straight motion streak, up to 6 pixels long, at any angle.
    MotionBlur,
    /// Exposure off by up to 1.2 stops under or 0.8 over (auto-exposure errs to protect
    /// highlights).
    Exposure,
    /// Per-channel gains of an imperfect white balance, +-15%.
    WhiteBalance,
    /// Shot noise (variance proportional to the signal) and read noise.
    Noise,
    /// A tone curve between a plain gamma and a filmic shoulder.
    ToneCurve,
    /// 8x8 DCT blocks quantised as a JPEG encoder at quality 30-95 would, chroma halved.
    Jpeg,
}

impl Effect {
    /// Every effect, in the order [`apply`] applies them.
    pub const ALL: [Effect; 9] = [
        Effect::Vignetting,
        Effect::Chromatic,
        Effect::Blur,
        Effect::MotionBlur,
        Effect::Exposure,
        Effect::WhiteBalance,
        Effect::Noise,
        Effect::ToneCurve,
        Effect::Jpeg,
    ];

    /// The name lists use.
    pub fn name(self) -> &'static str {
        match self {
            Effect::Vignetting => "vignetting",
            Effect::Chromatic => "chromatic",
            Effect::Blur => "blur",
            Effect::MotionBlur => "motion-blur",
            Effect::Exposure => "exposure",
            Effect::WhiteBalance => "white-balance",
            Effect::Noise => "noise",
            Effect::ToneCurve => "tone-curve",
            Effect::Jpeg => "jpeg",
        }
    }
}

/// Which effects are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorEffects {
    on: [bool; Effect::ALL.len()],
}

impl SensorEffects {
    /// No effect: [`apply`] leaves the image as it is.
    pub fn none() -> Self {
        Self::default()
    }

    /// Every effect.
    pub fn all() -> Self {
        Self {
            on: [true; Effect::ALL.len()],
        }
    }

    /// Whether `effect` is on.
    pub fn has(&self, effect: Effect) -> bool {
        self.on[effect as usize]
    }

    /// Whether any effect is on.
    pub fn any(&self) -> bool {
        self.on.iter().any(|&on| on)
    }

    /// These effects with `effect` on or off.
    pub fn with(mut self, effect: Effect, on: bool) -> Self {
        self.on[effect as usize] = on;
        self
    }

    /// A comma-separated list of effect names, or `all`, or `none`.
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut effects = Self::none();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "all" => effects = Self::all(),
                "none" => effects = Self::none(),
                _ => {
                    let effect = Effect::ALL.into_iter().find(|e| e.name() == name);
                    let Some(effect) = effect else {
                        let names: Vec<&str> = Effect::ALL.iter().map(|e| e.name()).collect();
                        return Err(format!(
                            "{name:?} is no sensor effect (all, none, {})",
                            names.join(", ")
                        ));
                    };
                    effects = effects.with(effect, true);
                }
            }
        }
        Ok(effects)
    }

    /// The names of the effects that are on, comma-separated (`none` for none).
    pub fn names(&self) -> String {
        switch_list(
            Effect::ALL
                .iter()
                .filter(|&&e| self.has(e))
                .map(|e| e.name()),
        )
    }
}

/// A list of switches that are on as its flags spell it: the names comma-separated, `none`
/// for none (the form [`SensorEffects::parse`] and the scene details' parser read back).
pub(crate) fn switch_list<'a>(on: impl Iterator<Item = &'a str>) -> String {
    let on: Vec<&str> = on.collect();
    if on.is_empty() {
        "none".to_string()
    } else {
        on.join(",")
    }
}

impl std::str::FromStr for SensorEffects {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::parse(s)
    }
}

/// An image in linear light, planar: `[channel][y][x]`.
struct Linear {
    width: usize,
    height: usize,
    planes: [Vec<f32>; 3],
}

fn srgb_to_linear(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

impl Linear {
    /// From planar sRGB values in 0..=1.
    fn from_srgb(chw: &[f32], width: usize, height: usize) -> Self {
        let planes = [0, 1, 2].map(|c| {
            chw[c * width * height..(c + 1) * width * height]
                .iter()
                .map(|&v| srgb_to_linear(v))
                .collect()
        });
        Self {
            width,
            height,
            planes,
        }
    }

    /// Bilinear sample of `plane` at `(x, y)`, clamped to the edges.
    fn sample(&self, plane: &[f32], x: f32, y: f32) -> f32 {
        let (w, h) = (self.width as f32 - 1.0, self.height as f32 - 1.0);
        let (x, y) = (x.clamp(0.0, w), y.clamp(0.0, h));
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let at = |xx: usize, yy: usize| plane[yy * self.width + xx];
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// Applies the `effects` that are on to `image`, each drawn from `rng`. The same effects,
/// image and generator state give the same result.
pub fn apply(image: &mut RgbImage, effects: &SensorEffects, rng: &mut Rng) {
    if !effects.any() {
        return;
    }
    let (width, height) = (image.width() as usize, image.height() as usize);
    let n = width * height;
    let mut chw = vec![0.0f32; 3 * n];
    for (i, p) in image.pixels().enumerate() {
        for (c, &v) in p.0.iter().enumerate() {
            chw[c * n + i] = v as f32 / 255.0;
        }
    }
    apply_planar(&mut chw, width, height, effects, rng);
    for (i, p) in image.pixels_mut().enumerate() {
        for (c, v) in p.0.iter_mut().enumerate() {
            *v = (chw[c * n + i] * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// [`apply`] on a planar `[3, height, width]` sRGB image with values in 0..=1 (a network
/// input), which stays in 0..=1.
pub fn apply_planar(
    chw: &mut [f32],
    width: usize,
    height: usize,
    effects: &SensorEffects,
    rng: &mut Rng,
) {
    assert_eq!(
        chw.len(),
        3 * width * height,
        "sensor::apply_planar: image length"
    );
    if !effects.any() || width == 0 || height == 0 {
        return;
    }
    let mut img = Linear::from_srgb(chw, width, height);
    // Every effect draws its parameters whether it is on or not, so that switching one off
    // leaves the others' draws as they were (each measured on its own).
    let vignetting = rng.range(0.0, 0.45) as f32;
    let chromatic = [rng.range(-0.003, 0.003), rng.range(-0.003, 0.003)];
    let sigma = rng.range(0.3, 1.2) as f32;
    let (streak, angle) = (
        rng.range(1.0, 6.0) as f32,
        rng.range(0.0, std::f64::consts::PI) as f32,
    );
    let exposure = 2f32.powf(rng.range(-1.2, 0.8) as f32);
    let gains = [(); 3].map(|_| rng.range(0.85, 1.15) as f32);
    let (shot, read) = (
        rng.range(0.0005, 0.01) as f32,
        rng.range(0.001, 0.01) as f32,
    );
    let filmic = rng.uniform() as f32;
    let quality = rng.range(30.0, 95.0) as f32;
    let mut noise = rng.fork();
    let on = |e| effects.has(e);
    if on(Effect::Vignetting) {
        vignette(&mut img, vignetting);
    }
    if on(Effect::Chromatic) {
        chromatic_shift(&mut img, chromatic.map(|c| c as f32));
    }
    if on(Effect::Blur) {
        for plane in &mut img.planes {
            gaussian_blur(plane, img.width, img.height, sigma);
        }
    }
    if on(Effect::MotionBlur) {
        motion_blur(&mut img, streak, angle);
    }
    let exposure = if on(Effect::Exposure) { exposure } else { 1.0 };
    for (c, plane) in img.planes.iter_mut().enumerate() {
        let gain = exposure
            * if on(Effect::WhiteBalance) {
                gains[c]
            } else {
                1.0
            };
        for v in plane.iter_mut() {
            *v *= gain;
        }
    }
    if on(Effect::Noise) {
        for plane in &mut img.planes {
            for v in plane.iter_mut() {
                let sd = (shot * v.max(0.0) + read * read).sqrt();
                *v += sd * noise.normal() as f32;
            }
        }
    }
    let tone = |c: f32| {
        if on(Effect::ToneCurve) {
            // A filmic shoulder x / (x + k) normalised to pass (1, 1), blended with the plain
            // clip by `filmic`: highlights roll off instead of clipping.
            let c = c.max(0.0);
            let k = 0.25f32;
            let shoulder = c * (1.0 + k) / (c + k);
            linear_to_srgb(filmic * shoulder + (1.0 - filmic) * c)
        } else {
            linear_to_srgb(c)
        }
    };
    let mut encoded: [Vec<f32>; 3] = img.planes.map(|p| p.into_iter().map(tone).collect());
    if on(Effect::Jpeg) {
        jpeg_blocks(&mut encoded, img.width, img.height, quality);
    }
    for (out, plane) in chw.chunks_exact_mut(width * height).zip(&encoded) {
        for (o, &v) in out.iter_mut().zip(plane) {
            *o = v.clamp(0.0, 1.0);
        }
    }
}

fn vignette(img: &mut Linear, strength: f32) {
    let (cx, cy) = (img.width as f32 / 2.0, img.height as f32 / 2.0);
    let radius2 = cx * cx + cy * cy;
    for plane in &mut img.planes {
        for (i, v) in plane.iter_mut().enumerate() {
            let (x, y) = (
                (i % img.width) as f32 + 0.5 - cx,
                (i / img.width) as f32 + 0.5 - cy,
            );
            let r2 = (x * x + y * y) / radius2;
            // cos^4 of a field angle whose tangent grows with r: 1 at the centre, 1 - strength
            // at the corner.
            let falloff = 1.0 / (1.0 + r2 * ((1.0 - strength).powf(-0.5) - 1.0)).powi(2);
            *v *= falloff;
        }
    }
}

fn chromatic_shift(img: &mut Linear, scales: [f32; 2]) {
    let (cx, cy) = (
        (img.width as f32 - 1.0) / 2.0,
        (img.height as f32 - 1.0) / 2.0,
    );
    for (plane, scale) in [0usize, 2].into_iter().zip(scales) {
        let source = img.planes[plane].clone();
        let out: Vec<f32> = (0..img.width * img.height)
            .map(|i| {
                let (x, y) = ((i % img.width) as f32, (i / img.width) as f32);
                let m = 1.0 / (1.0 + scale);
                img.sample(&source, cx + (x - cx) * m, cy + (y - cy) * m)
            })
            .collect();
        img.planes[plane] = out;
    }
}

/// The mean along a streak of `length` pixels at `angle`, centred on each pixel.
fn motion_blur(img: &mut Linear, length: f32, angle: f32) {
    let taps = (length.ceil() as usize).max(1) + 1;
    let (dx, dy) = (angle.cos(), angle.sin());
    for plane in 0..3 {
        let source = img.planes[plane].clone();
        let out: Vec<f32> = (0..img.width * img.height)
            .map(|i| {
                let (x, y) = ((i % img.width) as f32, (i / img.width) as f32);
                (0..taps)
                    .map(|t| {
                        let s = (t as f32 / (taps - 1) as f32 - 0.5) * length;
                        img.sample(&source, x + s * dx, y + s * dy)
                    })
                    .sum::<f32>()
                    / taps as f32
            })
            .collect();
        img.planes[plane] = out;
    }
}

/// The 2D DCT of an 8x8 block with the orthonormal `basis` (`basis[u][x]`), `B X B^T`, or
/// its inverse `B^T X B`.
fn separable(basis: &[[f32; 8]; 8], block: &[[f32; 8]; 8], inverse: bool) -> [[f32; 8]; 8] {
    let m = |i: usize, j: usize| if inverse { basis[j][i] } else { basis[i][j] };
    let mut rows = [[0.0f32; 8]; 8];
    for (r, out) in rows.iter_mut().enumerate() {
        for (u, o) in out.iter_mut().enumerate() {
            *o = (0..8).map(|x| m(u, x) * block[r][x]).sum();
        }
    }
    std::array::from_fn(|v| std::array::from_fn(|u| (0..8).map(|y| m(v, y) * rows[y][u]).sum()))
}

/// JPEG's luminance and chrominance quantisation tables (ITU T.81, Annex K).
const LUMA_TABLE: [f32; 64] = [
    16., 11., 10., 16., 24., 40., 51., 61., 12., 12., 14., 19., 26., 58., 60., 55., 14., 13., 16.,
    24., 40., 57., 69., 56., 14., 17., 22., 29., 51., 87., 80., 62., 18., 22., 37., 56., 68., 109.,
    103., 77., 24., 35., 55., 64., 81., 104., 113., 92., 49., 64., 78., 87., 103., 121., 120.,
    101., 72., 92., 95., 98., 112., 100., 103., 99.,
];
const CHROMA_TABLE: [f32; 64] = [
    17., 18., 24., 47., 99., 99., 99., 99., 18., 21., 26., 66., 99., 99., 99., 99., 24., 26., 56.,
    99., 99., 99., 99., 99., 47., 66., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99.,
    99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99., 99.,
    99., 99., 99., 99., 99., 99., 99.,
];

/// The sRGB planes (values in 0..1) as a JPEG encoder and decoder at `quality` would leave
/// them: YCbCr, chroma averaged over 2x2 pixels, each 8x8 block's DCT quantised with the
/// standard tables scaled as libjpeg scales them.
fn jpeg_blocks(planes: &mut [Vec<f32>; 3], width: usize, height: usize, quality: f32) {
    let scale = if quality < 50.0 {
        50.0 / quality
    } else {
        2.0 - quality / 50.0
    };
    let table = |t: &[f32; 64]| t.map(|q| (q * scale).clamp(1.0, 255.0));
    let (luma_q, chroma_q) = (table(&LUMA_TABLE), table(&CHROMA_TABLE));
    let n = width * height;
    let mut ycc = [vec![0.0f32; n], vec![0.0; n], vec![0.0; n]];
    for i in 0..n {
        let (r, g, b) = (
            planes[0][i] * 255.0,
            planes[1][i] * 255.0,
            planes[2][i] * 255.0,
        );
        ycc[0][i] = 0.299 * r + 0.587 * g + 0.114 * b;
        ycc[1][i] = -0.168_736 * r - 0.331_264 * g + 0.5 * b;
        ycc[2][i] = 0.5 * r - 0.418_688 * g - 0.081_312 * b;
    }
    for chroma in &mut ycc[1..] {
        for y in (0..height).step_by(2) {
            for x in (0..width).step_by(2) {
                let cells: Vec<usize> = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .filter(|(dx, dy)| x + dx < width && y + dy < height)
                    .map(|(dx, dy)| (y + dy) * width + x + dx)
                    .collect();
                let mean = cells.iter().map(|&i| chroma[i]).sum::<f32>() / cells.len() as f32;
                for i in cells {
                    chroma[i] = mean;
                }
            }
        }
    }
    let basis: [[f32; 8]; 8] = std::array::from_fn(|u| {
        std::array::from_fn(|x| {
            let c = if u == 0 { (0.125f32).sqrt() } else { 0.5 };
            c * ((2 * x + 1) as f32 * u as f32 * std::f32::consts::PI / 16.0).cos()
        })
    });
    for (plane, q) in ycc.iter_mut().zip([&luma_q, &chroma_q, &chroma_q]) {
        let offset = if std::ptr::eq(q, &luma_q) { 128.0 } else { 0.0 };
        for by in (0..height).step_by(8) {
            for bx in (0..width).step_by(8) {
                // The block, its edges repeated past the image as an encoder pads.
                let block: [[f32; 8]; 8] = std::array::from_fn(|y| {
                    std::array::from_fn(|x| {
                        let (yy, xx) = ((by + y).min(height - 1), (bx + x).min(width - 1));
                        plane[yy * width + xx] - offset
                    })
                });
                let mut coefficients = separable(&basis, &block, false);
                for (v, row) in coefficients.iter_mut().enumerate() {
                    for (u, c) in row.iter_mut().enumerate() {
                        let step = q[v * 8 + u];
                        *c = (*c / step).round() * step;
                    }
                }
                let decoded = separable(&basis, &coefficients, true);
                for (y, row) in decoded.iter().enumerate().take(8.min(height - by)) {
                    for (x, &v) in row.iter().enumerate().take(8.min(width - bx)) {
                        plane[(by + y) * width + bx + x] = v + offset;
                    }
                }
            }
        }
    }
    for i in 0..n {
        let (y, cb, cr) = (ycc[0][i], ycc[1][i], ycc[2][i]);
        planes[0][i] = (y + 1.402 * cr) / 255.0;
        planes[1][i] = (y - 0.344_136 * cb - 0.714_136 * cr) / 255.0;
        planes[2][i] = (y + 1.772 * cb) / 255.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scene-like test image: a sky gradient over a darker textured ground, with a bright
    /// box and sharp edges.
    fn scene(width: u32, height: u32) -> RgbImage {
        RgbImage::from_fn(width, height, |x, y| {
            let sky = y < height / 2;
            let base = if sky {
                [120 + (y * 60 / height) as u8, 160, 220]
            } else {
                let t = ((x * 7 + y * 13) % 23) as u8;
                [70 + t, 70 + t, 75 + t]
            };
            if (20..40).contains(&x) && (height / 2..height / 2 + 10).contains(&y) {
                [240, 30, 30].into()
            } else {
                base.into()
            }
        })
    }

    fn mean(image: &RgbImage) -> f64 {
        image.as_raw().iter().map(|&v| v as f64).sum::<f64>() / image.as_raw().len() as f64
    }

    fn mean_abs_diff(a: &RgbImage, b: &RgbImage) -> f64 {
        a.as_raw()
            .iter()
            .zip(b.as_raw())
            .map(|(&p, &q)| (p as f64 - q as f64).abs())
            .sum::<f64>()
            / a.as_raw().len() as f64
    }

    #[test]
    fn no_effect_leaves_the_image_as_it_is() {
        let original = scene(61, 37);
        let mut image = original.clone();
        apply(&mut image, &SensorEffects::none(), &mut Rng::new(1));
        assert_eq!(image, original);
    }

    #[test]
    fn every_effect_changes_the_image_and_is_deterministic() {
        let original = scene(61, 37);
        for effect in Effect::ALL {
            let effects = SensorEffects::none().with(effect, true);
            let run = |seed| {
                let mut image = original.clone();
                apply(&mut image, &effects, &mut Rng::new(seed));
                image
            };
            let (a, b) = (run(7), run(7));
            assert_eq!(a, b, "{} is deterministic", effect.name());
            let changed = mean_abs_diff(&a, &original);
            assert!(
                changed > 0.05,
                "{} changed the image by {changed}",
                effect.name()
            );
            assert!(
                changed < 60.0,
                "{} changed the image by {changed}",
                effect.name()
            );
        }
    }

    #[test]
    fn effects_do_what_they_say() {
        let original = scene(64, 40);
        let with = |effect, seed| {
            let mut image = original.clone();
            apply(
                &mut image,
                &SensorEffects::none().with(effect, true),
                &mut Rng::new(seed),
            );
            image
        };
        // Vignetting darkens the corners more than the centre.
        let v = with(Effect::Vignetting, 3);
        let drop =
            |x: u32, y: u32| original.get_pixel(x, y)[2] as i32 - v.get_pixel(x, y)[2] as i32;
        assert!(
            drop(0, 0) > drop(32, 10),
            "corner {} centre {}",
            drop(0, 0),
            drop(32, 10)
        );
        // Blur keeps the mean (within rounding) and softens the box's edge.
        let b = with(Effect::Blur, 3);
        assert!((mean(&b) - mean(&original)).abs() < 1.5);
        let edge = |img: &RgbImage| {
            (img.get_pixel(19, 25)[0] as i32 - img.get_pixel(20, 25)[0] as i32).abs()
        };
        assert!(edge(&b) < edge(&original));
        // Exposure scales brightness: some seed gives a darker and another a brighter image.
        let means: Vec<f64> = (0..8).map(|s| mean(&with(Effect::Exposure, s))).collect();
        assert!(means.iter().any(|&m| m < mean(&original) - 5.0));
        assert!(means.iter().any(|&m| m > mean(&original) + 5.0));
        // Noise adds variation where the image is flat, and little bias.
        let n = with(Effect::Noise, 3);
        assert!((mean(&n) - mean(&original)).abs() < 2.0);
        // A JPEG at the qualities drawn stays close to the image, but not equal.
        let j = with(Effect::Jpeg, 3);
        let err = mean_abs_diff(&j, &original);
        assert!(err > 0.1 && err < 12.0, "jpeg error {err}");
    }

    #[test]
    fn jpeg_at_full_quality_is_nearly_lossless() {
        let original = scene(29, 17);
        let mut planes: [Vec<f32>; 3] =
            [0, 1, 2].map(|c| original.pixels().map(|p| p.0[c] as f32 / 255.0).collect());
        // Quality 100: every step 1, so only the chroma averaging and rounding remain.
        jpeg_blocks(&mut planes, 29, 17, 100.0);
        let luma = |p: [f32; 3]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
        for (i, px) in original.pixels().enumerate() {
            let got = luma([planes[0][i], planes[1][i], planes[2][i]]) * 255.0;
            let want = luma(px.0.map(|v| v as f32));
            assert!((got - want).abs() < 1.5, "pixel {i}: {got} against {want}");
        }
    }

    #[test]
    fn effect_lists_parse_and_print() {
        assert_eq!(SensorEffects::parse("all").unwrap(), SensorEffects::all());
        assert_eq!(SensorEffects::parse("none").unwrap(), SensorEffects::none());
        let two = SensorEffects::parse("blur, jpeg").unwrap();
        assert!(two.has(Effect::Blur) && two.has(Effect::Jpeg) && !two.has(Effect::Noise));
        assert_eq!(two.names(), "blur,jpeg");
        assert_eq!(SensorEffects::none().names(), "none");
        let err = SensorEffects::parse("blur,sepia").unwrap_err();
        assert!(
            err.contains("\"sepia\"") && err.contains("motion-blur"),
            "{err}"
        );
    }
}
