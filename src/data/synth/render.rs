//! Rendering a layout into an image and an object-id buffer, the labels measured on that
//! render, and the sensor: exposure, tone curve, blur and noise.

use super::camera::Camera;
use super::car::Car;
use super::mesh::Mesh;
use super::raster::{outside_fraction, Footprint, Frame, Texture};
use super::scene::wrap;
use super::shading::Lighting;
use crate::boxes::{BBox, Dimensions, ObjectClass};
use crate::data::kitti::Object;
use crate::rng::Rng;

/// A car whose visible 2D box is lower than this many pixels of a 375-row image (scaled with
/// the image height) is a `DontCare` region. KITTI's farthest labelled cars (86 m) are about
/// 12 pixels high, so only cars hidden but for a thin strip fall below it.
pub const MIN_BOX_HEIGHT: f64 = 10.0;

/// A car with less than this share of its in-image silhouette visible is a `DontCare`
/// region: a few wheels or a roof corner between other cars, which KITTI does not label.
pub const MIN_VISIBLE_FRACTION: f64 = 0.1;

/// Occlusion levels from the hidden share of the in-image silhouette: up to 5% hidden is
/// level 0 (KITTI's "fully visible"; a lamp post in front does not change it), up to 50%
/// level 1 ("partly occluded"), more level 2 ("largely occluded"). Level 3 ("unknown") never
/// occurs, since the render knows.
pub const OCCLUSION_LEVELS: [f64; 2] = [0.05, 0.5];

/// Samples of the coarsened grid on which the truncation of a car reaching beyond the image is
/// counted; a finer grid changes the fraction by well under 1%.
const TRUNCATION_SAMPLES: usize = 1 << 18;

/// One rendered frame: the image, the nearest car per pixel, and the labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Render {
    /// RGB8, row-major, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
    /// Per pixel, `k + 1` where car `k` of the layout is the nearest surface, 0 elsewhere.
    pub ids: Vec<u16>,
    /// The label lines: `Car`s and `DontCare` regions.
    pub objects: Vec<Object>,
    /// For each label line, the id of its car in [`Render::ids`].
    pub object_ids: Vec<u16>,
}

/// Renders `cars` and `clutter` over `background` (linear RGB per pixel), textured materials
/// with `texture` (none: flat), and measures the labels on the render; `rng` drives the sensor.
pub fn render(
    camera: &Camera,
    lighting: &Lighting,
    background: Vec<[f32; 3]>,
    texture: Option<Texture>,
    clutter: &[Mesh],
    cars: &[Car],
    rng: &mut Rng,
) -> Render {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut frame = Frame::new(w, h, Some(background));
    frame.texture = texture;
    let eye = camera.centre();
    let shade = |m: &Mesh| -> Vec<[f32; 3]> {
        m.triangles.iter().map(|t| lighting.shade(t, eye)).collect()
    };
    for m in clutter {
        frame.draw(&camera.p2, m, 0, Some(&shade(m)));
    }
    let meshes: Vec<Mesh> = cars.iter().map(Car::mesh).collect();
    let footprints: Vec<Footprint> = meshes
        .iter()
        .enumerate()
        .map(|(k, m)| frame.draw(&camera.p2, m, k as u16 + 1, Some(&shade(m))))
        .collect();
    let (objects, object_ids) = labels(camera, &frame.id, cars, &meshes, &footprints);
    let colour = frame.colour.take().unwrap_or_default();
    let rgb = sensor(&colour, w, h, rng);
    Render {
        rgb,
        ids: frame.id,
        objects,
        object_ids,
    }
}

/// Pixels of each car that are visible: their count and their extent in pixel indices.
#[derive(Debug, Clone, Copy)]
struct Visible {
    count: u64,
    lo: [usize; 2],
    hi: [usize; 2],
}

/// The label lines of `cars`, measured on the id buffer `ids`, with the id of each.
fn labels(
    camera: &Camera,
    ids: &[u16],
    cars: &[Car],
    meshes: &[Mesh],
    footprints: &[Footprint],
) -> (Vec<Object>, Vec<u16>) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut visible = vec![
        Visible {
            count: 0,
            lo: [usize::MAX; 2],
            hi: [0; 2],
        };
        cars.len()
    ];
    for (i, &id) in ids.iter().enumerate() {
        if id > 0 {
            let v = &mut visible[id as usize - 1];
            let (u, r) = (i % w, i / w);
            v.count += 1;
            v.lo = [v.lo[0].min(u), v.lo[1].min(r)];
            v.hi = [v.hi[0].max(u), v.hi[1].max(r)];
        }
    }
    let mut objects = Vec::new();
    let mut object_ids = Vec::new();
    let min_height = MIN_BOX_HEIGHT * h as f64 / 375.0;
    for (k, car) in cars.iter().enumerate() {
        let (vis, fp) = (visible[k], footprints[k]);
        let Some(extent) = fp.extent else { continue };
        if vis.count == 0 {
            continue;
        }
        let bbox = visible_box(extent, &vis, w, h);
        let inside = extent[0] >= -0.5
            && extent[1] >= -0.5
            && extent[2] <= w as f64 - 0.5
            && extent[3] <= h as f64 - 0.5;
        let truncated = if inside {
            0.0
        } else {
            outside_fraction(&camera.p2, &meshes[k], extent, w, h, TRUNCATION_SAMPLES)
        };
        let hidden = 1.0 - vis.count as f64 / fp.silhouette_pixels.max(1) as f64;
        let dont_care =
            (bbox.bottom - bbox.top) < min_height as f32 || 1.0 - hidden < MIN_VISIBLE_FRACTION;
        let object = if dont_care {
            dont_care_region(bbox)
        } else {
            let [x, _, z] = car.location;
            Object {
                class: ObjectClass::Car.name().to_string(),
                truncated: truncated as f32,
                occluded: OCCLUSION_LEVELS.iter().filter(|&&t| hidden > t).count() as i32,
                alpha: wrap(car.rotation_y - x.atan2(z)) as f32,
                bbox,
                dimensions: Dimensions {
                    height: car.dimensions[0] as f32,
                    width: car.dimensions[1] as f32,
                    length: car.dimensions[2] as f32,
                },
                location: car.location.map(|c| c as f32),
                rotation_y: car.rotation_y as f32,
                score: None,
            }
        };
        objects.push(object);
        object_ids.push(k as u16 + 1);
    }
    (objects, object_ids)
}

/// The 2D box of a car's visible pixels, clipped to `[0, w - 1] x [0, h - 1]`.
///
/// Where the visible pixels reach to within a pixel of the projection's own extent, that
/// side of the box is the projection's exact sub-pixel edge (the silhouette is visible
/// there); elsewhere (cut by an occluder) it is the outer edge of the last visible pixel.
fn visible_box(extent: [f64; 4], vis: &Visible, w: usize, h: usize) -> BBox {
    let side = |exact: f64, pixel: usize, outwards: f64| {
        let p = pixel as f64;
        if (exact - p) * outwards <= 1.0 {
            exact
        } else {
            p + 0.5 * outwards
        }
    };
    let (mx, my) = (w as f64 - 1.0, h as f64 - 1.0);
    BBox {
        left: side(extent[0], vis.lo[0], -1.0).clamp(0.0, mx) as f32,
        top: side(extent[1], vis.lo[1], -1.0).clamp(0.0, my) as f32,
        right: side(extent[2], vis.hi[0], 1.0).clamp(0.0, mx) as f32,
        bottom: side(extent[3], vis.hi[1], 1.0).clamp(0.0, my) as f32,
    }
}

/// A `DontCare` line over `bbox`, with KITTI's placeholder values in the other fields.
fn dont_care_region(bbox: BBox) -> Object {
    Object {
        class: ObjectClass::DontCare.name().to_string(),
        truncated: -1.0,
        occluded: -1,
        alpha: -10.0,
        bbox,
        dimensions: Dimensions {
            height: -1.0,
            width: -1.0,
            length: -1.0,
        },
        location: [-1000.0; 3],
        rotation_y: -10.0,
        score: None,
    }
}

/// Size of the tone curve's table over linear values `0..TONE_MAX`.
const TONE_STEPS: usize = 4096;

/// Linear values (after exposure) beyond this are white.
const TONE_MAX: f32 = 6.0;

/// The camera's sensor: auto-exposure with a random bias, a soft-shoulder tone curve with
/// sRGB gamma, slightly unequal channel gains, a small separable blur, and bell-shaped noise.
fn sensor(colour: &[[f32; 3]], w: usize, h: usize, rng: &mut Rng) -> Vec<u8> {
    // Exposure from the mean luminance of a sparse grid, as a camera's metering does.
    let (mut sum, mut n) = (0.0f64, 0usize);
    for c in colour.iter().step_by(7) {
        sum += (0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]) as f64;
        n += 1;
    }
    let mean = (sum / n.max(1) as f64).max(1e-6);
    let exposure = (rng.range(0.15, 0.35) / mean) as f32;
    let gains: [f32; 3] = std::array::from_fn(|_| exposure * rng.range(0.95, 1.05) as f32);
    let tone: Vec<f32> = (0..TONE_STEPS)
        .map(|i| {
            let x = i as f32 / (TONE_STEPS - 1) as f32 * TONE_MAX;
            let y = 1.0 - (-1.2 * x).exp();
            let s = if y <= 0.003_130_8 {
                12.92 * y
            } else {
                1.055 * y.powf(1.0 / 2.4) - 0.055
            };
            s * 255.0
        })
        .collect();
    let scale = (TONE_STEPS - 1) as f32 / TONE_MAX;
    let mut display: Vec<f32> = Vec::with_capacity(w * h * 3);
    for c in colour {
        for k in 0..3 {
            let i = ((c[k] * gains[k] * scale) as usize).min(TONE_STEPS - 1);
            display.push(tone[i]);
        }
    }
    let b = rng.range(0.0, 0.2) as f32;
    blur(&mut display, w, h, b);
    let sigma = rng.range(0.8, 3.5) as f32;
    let mut noise = rng.fork();
    let mut out = Vec::with_capacity(display.len());
    for pair in display.chunks(2) {
        let [a, b] = approx_normals(noise.next_u64());
        for (&x, n) in pair.iter().zip([a, b]) {
            out.push((x + sigma * n + 0.5).clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// Blurs an RGB f32 image in place with the separable kernel `[b, 1 - 2b, b]`, edges repeated.
fn blur(img: &mut [f32], w: usize, h: usize, b: f32) {
    let c = 1.0 - 2.0 * b;
    let mut row = vec![0.0f32; w * 3];
    for r in 0..h {
        let line = &mut img[r * w * 3..(r + 1) * w * 3];
        row.copy_from_slice(line);
        for i in 0..w {
            let (l, rr) = (i.saturating_sub(1), (i + 1).min(w - 1));
            for k in 0..3 {
                line[i * 3 + k] = c * row[i * 3 + k] + b * (row[l * 3 + k] + row[rr * 3 + k]);
            }
        }
    }
    let mut above = vec![0.0f32; w * 3];
    let mut current = vec![0.0f32; w * 3];
    for r in 0..h {
        let start = r * w * 3;
        current.copy_from_slice(&img[start..start + w * 3]);
        if r == 0 {
            above.copy_from_slice(&current);
        }
        let below_start = (r + 1).min(h - 1) * w * 3;
        for i in 0..w * 3 {
            let below = img[below_start + i];
            img[start + i] = c * current[i] + b * (above[i] + below);
        }
        std::mem::swap(&mut above, &mut current);
    }
}

/// Two independent bell-shaped values of mean 0 and variance 1 from 64 random bits: each the
/// sum of two 16-bit uniforms, centred and scaled (a triangular distribution), far cheaper
/// than Box-Muller for every pixel and indistinguishable from Gaussian noise at 1-4 levels.
fn approx_normals(bits: u64) -> [f32; 2] {
    let u = |k: u32| ((bits >> (16 * k)) & 0xFFFF) as f32 / 65536.0;
    let scale = 6.0f32.sqrt();
    [(u(0) + u(1) - 1.0) * scale, (u(2) + u(3) - 1.0) * scale]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_a_flat_image_and_noise_has_unit_variance() {
        let mut img = vec![7.0f32; 5 * 4 * 3];
        blur(&mut img, 5, 4, 0.2);
        assert!(img.iter().all(|&x| (x - 7.0).abs() < 1e-5));
        let mut rng = Rng::new(3);
        let n = 100_000;
        let v: Vec<f32> = (0..n / 2)
            .flat_map(|_| approx_normals(rng.next_u64()))
            .collect();
        let mean = v.iter().sum::<f32>() / n as f32;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "{mean} {var}"
        );
    }

    #[test]
    fn visible_box_uses_exact_edges_where_the_silhouette_is_seen() {
        let vis = Visible {
            count: 1,
            lo: [40, 30],
            hi: [59, 40],
        };
        // Left, top and right edges are the silhouette's; the bottom is cut at row 40.
        let b = visible_box([39.7, 29.9, 59.6, 49.5], &vis, 100, 80);
        assert_eq!([b.left, b.top, b.right, b.bottom], [39.7, 29.9, 59.6, 40.5]);
    }
}
