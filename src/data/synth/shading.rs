//! Lighting of a frame and the flat shading of triangles under it.

use super::mesh::{dot, normalize, scale, sub, Surface, Triangle};
use crate::rng::Rng;

/// The light of one frame, in linear RGB of arbitrary scale (the sensor's exposure maps it).
#[derive(Debug, Clone, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the sun, camera coordinates.
    pub sun_direction: [f64; 3],
    /// Direct sunlight on a surface facing the sun.
    pub sun: [f32; 3],
    /// Light from the whole sky on a surface facing up.
    pub ambient: [f32; 3],
    /// Sky colour at the zenith.
    pub zenith: [f32; 3],
    /// Sky colour at the horizon.
    pub horizon: [f32; 3],
    /// Unit vector pointing up from the road, camera coordinates.
    pub up: [f64; 3],
}

impl Lighting {
    /// Draws sunny to overcast weather, with the sun anywhere above the horizon; `up` is the
    /// road's upward normal in camera coordinates.
    pub fn sample(rng: &mut Rng, up: [f64; 3]) -> Lighting {
        let overcast = rng.uniform() < 0.3;
        let elevation = rng.range(0.2, 1.1);
        let azimuth = rng.range(0.0, std::f64::consts::TAU);
        // A horizontal basis orthogonal to `up`: camera x and z are nearly horizontal.
        let east = normalize(sub([1.0, 0.0, 0.0], scale(up, up[0])));
        let north = normalize(sub([0.0, 0.0, 1.0], scale(up, up[2])));
        let (se, ce) = elevation.sin_cos();
        let (sa, ca) = azimuth.sin_cos();
        let sun_direction = normalize(std::array::from_fn(|k| {
            up[k] * se + ce * (east[k] * ca + north[k] * sa)
        }));
        let warm = rng.range(0.0, 0.12) as f32;
        let (sun_level, ambient_level) = if overcast {
            (rng.range(0.0, 0.4), rng.range(0.8, 1.1))
        } else {
            (rng.range(1.6, 2.4), rng.range(0.45, 0.7))
        };
        let sun = [1.0 + warm, 1.0, 1.0 - warm].map(|c| c * sun_level as f32);
        let sky_blue = if overcast {
            0.05
        } else {
            rng.range(0.2, 0.45) as f32
        };
        let ambient =
            [1.0 - sky_blue * 0.5, 1.0 - sky_blue * 0.2, 1.0].map(|c| c * ambient_level as f32);
        let brightness = rng.range(1.1, 1.6) as f32;
        let zenith =
            [1.0 - 1.6 * sky_blue, 1.0 - 0.9 * sky_blue, 1.0].map(|c| c * brightness * 0.8);
        let horizon = [1.0 - 0.3 * sky_blue, 1.0 - 0.1 * sky_blue, 1.0].map(|c| c * brightness);
        Lighting {
            sun_direction,
            sun,
            ambient,
            zenith,
            horizon,
            up,
        }
    }

    /// The sky's colour in direction `direction` (any length).
    pub fn sky(&self, direction: [f64; 3]) -> [f32; 3] {
        let e = (dot(normalize(direction), self.up).max(0.0) as f32).sqrt();
        std::array::from_fn(|k| self.horizon[k] + (self.zenith[k] - self.horizon[k]) * e)
    }

    /// Light arriving on a surface with unit normal `normal` (sun and sky), before albedo.
    pub fn irradiance(&self, normal: [f64; 3]) -> [f32; 3] {
        self.shadowed_irradiance(normal, 1.0, 1.0)
    }

    /// [`Lighting::irradiance`] with the sky's light scaled by `sky_visible` and the sun's by
    /// `sun_visible` (both 0..=1: shadows).
    pub fn shadowed_irradiance(
        &self,
        normal: [f64; 3],
        sky_visible: f32,
        sun_visible: f32,
    ) -> [f32; 3] {
        let sun = dot(normal, self.sun_direction).max(0.0) as f32 * sun_visible;
        let sky = (0.6 + 0.4 * dot(normal, self.up)) as f32 * sky_visible;
        std::array::from_fn(|k| self.ambient[k] * sky + self.sun[k] * sun)
    }

    /// The flat colour of triangle `t` seen from `eye`.
    pub fn shade(&self, t: &Triangle, eye: [f64; 3]) -> [f32; 3] {
        let n = t.normal();
        let centre: [f64; 3] = std::array::from_fn(|k| (t.v[0][k] + t.v[1][k] + t.v[2][k]) / 3.0);
        let view = normalize(sub(eye, centre));
        let a = t.material.albedo;
        let e = self.irradiance(n);
        // Mirror direction of the view ray, for reflections of sun and sky.
        let nv = dot(n, view);
        let mirror: [f64; 3] = std::array::from_fn(|k| 2.0 * nv * n[k] - view[k]);
        match t.material.surface {
            Surface::Matte => std::array::from_fn(|k| a[k] * e[k]),
            Surface::Paint => {
                let sky = self.sky(mirror);
                let spec = dot(mirror, self.sun_direction).max(0.0).powi(24) as f32 * 0.35;
                std::array::from_fn(|k| a[k] * e[k] + 0.05 * sky[k] + spec * self.sun[k])
            }
            Surface::Glass => {
                let sky = self.sky(mirror);
                let fresnel = (0.08 + 0.6 * (1.0 - nv.abs()).powi(3)) as f32;
                // Downward reflections see the dark road and the car's interior. A ramp rather
                // than a step: flat-shaded halves of one pane would differ where it spans the
                // camera's height.
                let up = (0.5 + 2.0 * dot(mirror, self.up)).clamp(0.0, 1.0) as f32;
                std::array::from_fn(|k| a[k] * e[k] * 0.3 + fresnel * sky[k] * (0.25 + 0.75 * up))
            }
            Surface::Lamp => std::array::from_fn(|k| a[k] * (0.6 + 0.4 * e[k])),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::mesh::Material;
    use super::*;

    #[test]
    fn sun_is_above_the_road_and_lit_faces_are_brighter() {
        let up = [0.0, -1.0, 0.0];
        let mut rng = Rng::new(1);
        for _ in 0..100 {
            let l = Lighting::sample(&mut rng, up);
            assert!(dot(l.sun_direction, up) > 0.19);
            assert!((dot(l.sun_direction, l.sun_direction) - 1.0).abs() < 1e-12);
            let towards = l.irradiance(l.sun_direction)[1];
            let away = l.irradiance(l.sun_direction.map(|x| -x))[1];
            assert!(towards >= away);
        }
        let l = Lighting::sample(&mut Rng::new(2), up);
        let t = Triangle {
            v: [[0.0, 0.0, 5.0], [0.0, 1.0, 5.0], [1.0, 0.0, 5.0]],
            material: Material::matte([0.5; 3]),
        };
        let c = l.shade(&t, [0.0; 3]);
        assert!(c.iter().all(|&x| x > 0.0 && x.is_finite()));
    }
}
