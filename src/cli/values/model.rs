//! The values of a model and its camera: width multipliers, input sizes, intrinsics and the
//! canonical camera of a model's distances.

use anchordist::camera::Intrinsics;
use anchordist::camera::KITTI_FOCAL_PER_HEIGHT;
use anchordist::config::model::MAX_REFERENCE_FOCAL;
use anchordist::data::augment::{InputSize, MAX_INPUT_SIDE};

use super::{finite_f64, finite_positive_f64, number};

/// The smallest width multiplier: one filter in the first convolution (32 at full width).
pub const MIN_WIDTH_MULTIPLIER: f32 = 1.0 / 32.0;

/// The largest width multiplier: four times darknet19's width (4096 filters in the deepest
/// layers), beyond which a model's weights alone outgrow any machine the engine runs on.
pub const MAX_WIDTH_MULTIPLIER: f32 = 4.0;

/// The canonical camera of a model's distances, as a focal length per image height; `None`:
/// metric distances whatever the camera (see `HeadConfig::distance_scale`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceFocal(pub Option<f64>);

/// `kitti` (KITTI's camera), `none`, or a focal length per image height (`fy / height`) in
/// (0, 100].
pub fn reference_focal(s: &str) -> Result<ReferenceFocal, String> {
    match s.trim() {
        "kitti" => Ok(ReferenceFocal(Some(KITTI_FOCAL_PER_HEIGHT))),
        "none" => Ok(ReferenceFocal(None)),
        _ => {
            let x = finite_positive_f64(s)?;
            if x > MAX_REFERENCE_FOCAL {
                return Err(format!(
                    "{s}: at most {MAX_REFERENCE_FOCAL} (fy / image height)"
                ));
            }
            Ok(ReferenceFocal(Some(x)))
        }
    }
}

/// A camera's intrinsics, `fx,fy,cx,cy` in pixels, as [`Intrinsics::checked`] allows them.
pub fn intrinsics(s: &str) -> Result<Intrinsics, String> {
    let v: Vec<&str> = s.split(',').collect();
    let [fx, fy, cx, cy] = v[..] else {
        return Err(format!("{s:?} is not fx,fy,cx,cy (four numbers)"));
    };
    Intrinsics {
        fx: finite_positive_f64(fx)?,
        fy: finite_positive_f64(fy)?,
        cx: finite_f64(cx)?,
        cy: finite_f64(cy)?,
    }
    .checked()
    .map_err(|e| format!("{s}: {e}"))
}

/// A width multiplier of every layer, in [[`MIN_WIDTH_MULTIPLIER`], [`MAX_WIDTH_MULTIPLIER`]].
pub fn width_multiplier(s: &str) -> Result<f32, String> {
    let x = finite_f64(s)? as f32;
    if (MIN_WIDTH_MULTIPLIER..=MAX_WIDTH_MULTIPLIER).contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "{s}: a width multiplier from 1/32 (one filter in the first layer) to {MAX_WIDTH_MULTIPLIER}"
        ))
    }
}

/// One side of a network input: a positive multiple of 32, at most
/// [`MAX_INPUT_SIDE`].
pub fn input_side(s: &str) -> Result<usize, String> {
    let n: u32 = number(s)?;
    InputSize::new(n, 32).map_err(|_| {
        format!("{s}: an input side must be a positive multiple of 32, at most {MAX_INPUT_SIDE}")
    })?;
    Ok(n as usize)
}

/// A network input size `WIDTHxHEIGHT`, e.g. `416x128` (see [`InputSize`] for its limits).
pub fn input_size(s: &str) -> Result<InputSize, String> {
    s.parse::<InputSize>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_values_outside_their_range_are_refused() {
        for bad in ["0", "nan", "-0.25", "0.01", "5", "inf"] {
            assert!(width_multiplier(bad).is_err(), "{bad}");
        }
        assert_eq!(width_multiplier("0.125"), Ok(0.125));
        for bad in ["0", "31", "100", "8224", "-32"] {
            assert!(input_side(bad).is_err(), "{bad}");
        }
        assert_eq!(input_side("416"), Ok(416));
        assert!(input_size("416x100").is_err());
    }
}
