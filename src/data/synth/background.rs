//! What every pixel shows before objects are drawn: the sky, or the flat ground its ray meets
//! (asphalt with lane markings, parking strips, kerbs, pavements, grass), hazed with distance.

use super::camera::Camera;
use super::scene::{Pose, Road};
use super::shading::Lighting;
use super::shadow::Shadows;

/// Ground further than this (metres along the ray) is lost in the haze and painted as sky,
/// which also keeps the texture from aliasing at the horizon.
const FAR: f64 = 600.0;

/// Distance at which haze hides 63% of the ground's own colour, metres.
const HAZE: f64 = 350.0;

/// Half the width of a painted line, metres (KITTI's roads: 12-15 cm lines).
const LINE: f64 = 0.07;

/// Ground albedos of one frame, drawn once so that a frame's asphalt is uniform.
#[derive(Debug, Clone, PartialEq)]
pub struct Ground {
    /// Asphalt of the carriageway.
    pub asphalt: [f32; 3],
    /// Surface of the parking strips.
    pub parking: [f32; 3],
    /// Pavement (urban) or verge (rural).
    pub pavement: [f32; 3],
    /// What lies beyond the pavement: paving in a town, grass or soil in the country.
    pub beyond: [f32; 3],
    /// Seed of the texture noise.
    pub salt: u64,
}

impl Ground {
    /// Draws the albedos for `road`.
    pub fn sample(rng: &mut crate::rng::Rng, road: &Road) -> Ground {
        let grey = |rng: &mut crate::rng::Rng, lo: f64, hi: f64| {
            let g = rng.range(lo, hi) as f32;
            let tint = rng.range(-0.01, 0.01) as f32;
            [g + tint, g, g - tint]
        };
        let asphalt = grey(rng, 0.07, 0.15);
        let parking = grey(rng, 0.08, 0.18);
        let pavement = grey(rng, 0.18, 0.32);
        let beyond = if road.urban {
            grey(rng, 0.15, 0.28)
        } else {
            let g = rng.range(0.6, 1.0) as f32;
            let dry = rng.range(0.0, 1.0) as f32;
            [0.08 + 0.1 * dry, 0.13 + 0.04 * dry, 0.04 + 0.03 * dry].map(|c| c * g)
        };
        Ground {
            asphalt,
            parking,
            pavement,
            beyond,
            salt: rng.next_u64(),
        }
    }

    /// The albedo at road-frame position `(x, z)`.
    fn albedo(&self, road: &Road, x: f64, z: f64) -> [f32; 3] {
        let left = road.left_edge;
        let right = road.right_edge();
        let fine = value_noise(x * 4.0, z * 4.0, self.salt);
        let coarse = value_noise(x * 0.3, z * 0.3, self.salt ^ 1);
        let grain = 0.8 + 0.25 * fine + 0.15 * coarse;
        let (base, marked) = if (left..right).contains(&x) {
            let lane = (x - left) / road.lane_width;
            let boundary = lane.round();
            let near_line = (x - (left + boundary * road.lane_width)).abs() < LINE;
            let edge =
                boundary == 0.0 || boundary as usize == road.oncoming_lanes + road.same_lanes;
            let centre = road.oncoming_lanes > 0 && boundary as usize == road.oncoming_lanes;
            let dashed = modulo(z, road.dash[1]) < road.dash[0];
            (self.asphalt, near_line && (edge || centre || dashed))
        } else if (left - road.parking..right + road.parking).contains(&x) {
            (self.parking, false)
        } else {
            let [outer_left, outer_right] = road.outer_lines();
            let kerb = (x - (left - road.parking)).abs() < 0.15
                || (x - (right + road.parking)).abs() < 0.15;
            if kerb {
                (self.pavement.map(|c| c * 1.4), false)
            } else if (outer_left..outer_right).contains(&x) {
                // Paving slabs: darker joints every 60 cm.
                let joint = modulo(x, 0.6) < 0.02 || modulo(z, 0.6) < 0.02;
                (
                    self.pavement.map(|c| if joint { c * 0.7 } else { c }),
                    false,
                )
            } else {
                let patch = 0.7 + 0.6 * value_noise(x * 0.08, z * 0.08, self.salt ^ 2);
                (self.beyond.map(|c| c * patch), false)
            }
        };
        if marked {
            let worn = 0.75 + 0.25 * fine;
            [0.62 * worn, 0.62 * worn, 0.6 * worn]
        } else {
            base.map(|c| c * grain)
        }
    }
}

/// Linear RGB of every pixel of a `camera.width x camera.height` frame, row-major, with
/// `shadows` on the ground (none: [`Shadows::default`]).
pub fn paint(
    camera: &Camera,
    pose: &Pose,
    road: &Road,
    ground: &Ground,
    lighting: &Lighting,
    shadows: &Shadows,
) -> Vec<[f32; 3]> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let origin = {
        let o = pose.rotate_back(camera.centre());
        [o[0], o[1] - pose.height, o[2]]
    };
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let ray = camera.ray(u as f64, v as f64);
            let r = pose.rotate_back(ray);
            // The ground is the plane y = 0 of the road frame, below the origin (y < 0).
            let t = if r[1] > 0.0 {
                -origin[1] / r[1]
            } else {
                f64::INFINITY
            };
            let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            if t * len > FAR {
                out.push(lighting.sky(ray));
                continue;
            }
            let (x, z) = (origin[0] + t * r[0], origin[2] + t * r[2]);
            let a = ground.albedo(road, x, z);
            let [sky, sun] = shadows.light_at(x, z);
            let e = lighting.shadowed_irradiance(lighting.up, sky, sun);
            let haze = 1.0 - (-(t * len) / HAZE).exp() as f32;
            out.push(std::array::from_fn(|k| {
                a[k] * e[k] * (1.0 - haze) + lighting.horizon[k] * haze
            }));
        }
    }
    out
}

/// Smooth value noise in [0, 1): hashed lattice values, interpolated with a smoothstep.
pub fn value_noise(x: f64, z: f64, salt: u64) -> f32 {
    let (i, j) = (floor(x), floor(z));
    let (fx, fz) = ((x - i as f64) as f32, (z - j as f64) as f32);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sz) = (s(fx), s(fz));
    let a = hash(i, j, salt) + (hash(i + 1, j, salt) - hash(i, j, salt)) * sx;
    let b = hash(i, j + 1, salt) + (hash(i + 1, j + 1, salt) - hash(i, j + 1, salt)) * sx;
    a + (b - a) * sz
}

/// Smooth value noise in [0, 1) over space: [`value_noise`] on the two lattice planes about
/// `p[2]`, interpolated with the same smoothstep.
pub fn value_noise3(p: [f64; 3], salt: u64) -> f32 {
    let k = floor(p[2]);
    let t = (p[2] - k as f64) as f32;
    let t = t * t * (3.0 - 2.0 * t);
    let plane = |k: i64| {
        value_noise(
            p[0],
            p[1],
            salt ^ (k as u64).wrapping_mul(0xA24B_AED4_963E_E407),
        )
    };
    let (a, b) = (plane(k), plane(k + 1));
    a + (b - a) * t
}

/// `floor(x)` as an integer, without the libm call that `f64::floor` is on baseline x86-64
/// (it was a tenth of the frame time); `x` is a ground coordinate, far inside i64's range.
fn floor(x: f64) -> i64 {
    let i = x as i64;
    i - ((i as f64) > x) as i64
}

/// `x` modulo `m > 0`, in `[0, m)`, by [`floor`].
fn modulo(x: f64, m: f64) -> f64 {
    x - m * floor(x / m) as f64
}

/// A lattice value in [0, 1): SplitMix64's finaliser over the coordinates.
fn hash(i: i64, j: i64, salt: u64) -> f32 {
    let mut z = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_and_modulo_agree_with_std() {
        for x in [-2.5, -2.0, -0.1, 0.0, 0.3, 1.0, 7.9, -1e-12] {
            assert_eq!(floor(x), x.floor() as i64, "{x}");
            assert!((modulo(x, 0.6) - x.rem_euclid(0.6)).abs() < 1e-12, "{x}");
        }
    }

    #[test]
    fn noise_is_continuous_and_in_range() {
        for k in 0..1000 {
            let x = k as f64 * 0.137 - 50.0;
            let a = value_noise(x, 2.5 * x, 9);
            let b = value_noise(x + 1e-4, 2.5 * x, 9);
            assert!((0.0..1.0).contains(&a));
            assert!((a - b).abs() < 1e-2, "{a} {b}");
            let p = [x, 0.7 * x, -1.3 * x];
            let c = value_noise3(p, 9);
            let d = value_noise3([p[0], p[1], p[2] + 1e-4], 9);
            assert!((0.0..1.0).contains(&c));
            assert!((c - d).abs() < 1e-2, "{c} {d}");
        }
    }
}
