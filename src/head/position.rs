//! The 3D centre of a detection from its box centre and distance (docs/method.md §3): the ray
//! through the box centre is computed, not learned.

use crate::camera::{ray_through_pixel, DistanceTo, Intrinsics};

/// The 3D box centre, camera coordinates (x right, y down, z forward), of an object whose 2D
/// box centre is pixel `(u, v)` and whose distance is `distance`, measured as `to` says;
/// `height` is the class's mean 3D height (used only for [`DistanceTo::BottomCentre`]).
///
/// For the 3D centre, `X = d r`. For the bottom centre (the published distance), `X = s r`
/// with s the positive root of `|s r + (0, h/2, 0)| = d`, so that the bottom point below the
/// centre lies at distance d: `d r` itself would put near cars 1-4% too far.
pub fn centre_from_ray(
    intrinsics: &Intrinsics,
    u: f64,
    v: f64,
    distance: f64,
    to: DistanceTo,
    height: f64,
) -> [f64; 3] {
    let r = ray_through_pixel(intrinsics, u, v);
    let s = match to {
        DistanceTo::Centre => distance,
        DistanceTo::BottomCentre => {
            // s^2 + s h r_y + h^2 / 4 - d^2 = 0
            let (b, c) = (height * r[1], height * height / 4.0 - distance * distance);
            let disc = (b * b - 4.0 * c).max(0.0);
            ((-b + disc.sqrt()) / 2.0).max(0.0)
        }
    };
    r.map(|x| x * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{centre, object_distance};

    #[test]
    fn recovers_the_centre_of_a_projected_box_for_both_distance_definitions() {
        let k = Intrinsics {
            fx: 721.5,
            fy: 721.5,
            cx: 609.6,
            cy: 172.9,
        };
        for location in [[-3.2, 1.6, 5.5], [2.0, 1.7, 14.0], [8.0, 1.5, 60.0]] {
            let h = 1.5;
            let c = centre(location, h);
            let [u, v] = k.project(c).unwrap();
            for to in [DistanceTo::Centre, DistanceTo::BottomCentre] {
                let d = object_distance(location, h, to);
                let got = centre_from_ray(&k, u, v, d, to, h);
                for i in 0..3 {
                    assert!(
                        (got[i] - c[i]).abs() < 1e-9,
                        "{to:?} {location:?}: {got:?} vs {c:?}"
                    );
                }
            }
            // Taking the bottom distance as if it were to the centre is off by more.
            let naive = centre_from_ray(
                &k,
                u,
                v,
                object_distance(location, h, DistanceTo::BottomCentre),
                DistanceTo::Centre,
                h,
            );
            assert!((naive[2] - c[2]).abs() > 1e-3);
        }
    }
}
