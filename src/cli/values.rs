//! The numeric values of the command line, each kind checked in one place when the flags are
//! parsed (clap's `value_parser`), so that no command starts on a value it cannot use: a
//! refusal is clap's usage error (exit 2) naming the flag.

use anchordist::config::model::MAX_REFERENCE_FOCAL;
use anchordist::data::augment::{InputSize, MAX_INPUT_SIDE};
use anchordist::data::dataset::DEFAULT_MAX_BAD_FRAMES;
use anchordist::data::geometry::Intrinsics;
use anchordist::data::kitti::KITTI_FOCAL_PER_HEIGHT;

/// The most minutes a time budget may give: far beyond any run (about 19 years), and small
/// enough that its duration in seconds is exact.
pub const MAX_MINUTES: f64 = 1e7;

/// The smallest width multiplier: one filter in the first convolution (32 at full width).
pub const MIN_WIDTH_MULTIPLIER: f32 = 1.0 / 32.0;

/// The largest width multiplier: four times darknet19's width (4096 filters in the deepest
/// layers), beyond which a model's weights alone outgrow any machine the engine runs on.
pub const MAX_WIDTH_MULTIPLIER: f32 = 4.0;

/// The most images per batch.
pub const MAX_BATCH: usize = 1024;

/// The most epochs of a run: far beyond any schedule, and few enough that the steps of a run
/// (epochs times batches) cannot overflow.
pub const MAX_EPOCHS: u64 = 1_000_000;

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

/// A camera's intrinsics, `fx,fy,cx,cy` in pixels: focal lengths finite and positive, the
/// principal point finite.
pub fn intrinsics(s: &str) -> Result<Intrinsics, String> {
    let v: Vec<&str> = s.split(',').collect();
    let [fx, fy, cx, cy] = v[..] else {
        return Err(format!("{s:?} is not fx,fy,cx,cy (four numbers)"));
    };
    Ok(Intrinsics {
        fx: finite_positive_f64(fx)?,
        fy: finite_positive_f64(fy)?,
        cx: finite_f64(cx)?,
        cy: finite_f64(cy)?,
    })
}

/// `MIN..MAX` or one value: a closed range of finite numbers, lowest first.
pub fn range(s: &str) -> Result<[f64; 2], String> {
    let (lo, hi) = match s.split_once("..") {
        Some((lo, hi)) => (finite_f64(lo.trim())?, finite_f64(hi.trim())?),
        None => {
            let v = finite_f64(s.trim())?;
            (v, v)
        }
    };
    if lo > hi {
        return Err(format!(
            "{s:?}: expected MIN..MAX with MIN <= MAX, or one value"
        ));
    }
    Ok([lo, hi])
}

fn number<T: std::str::FromStr>(s: &str) -> Result<T, String> {
    s.trim()
        .parse::<T>()
        .map_err(|_| format!("{s:?} is not a number"))
}

fn finite_f64(s: &str) -> Result<f64, String> {
    let x: f64 = number(s)?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{s} is not a finite number"))
    }
}

/// A finite number greater than 0 (learning rates, scales).
pub fn finite_positive_f64(s: &str) -> Result<f64, String> {
    let x = finite_f64(s)?;
    if x > 0.0 {
        Ok(x)
    } else {
        Err(format!("{s}: must be greater than 0"))
    }
}

/// A finite number greater than 0 that is also a finite, positive `f32` (a learning rate).
pub fn finite_positive_f32(s: &str) -> Result<f32, String> {
    let x = finite_positive_f64(s)? as f32;
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(format!("{s}: out of the range of a 32-bit float"))
    }
}

/// A finite number of at least 0 (loss weights, weight decay).
pub fn finite_non_negative_f64(s: &str) -> Result<f64, String> {
    let x = finite_f64(s)?;
    if x >= 0.0 {
        Ok(x)
    } else {
        Err(format!("{s}: must be at least 0"))
    }
}

/// [`finite_non_negative_f64`] as an `f32` (weight decay).
pub fn finite_non_negative_f32(s: &str) -> Result<f32, String> {
    let x = finite_non_negative_f64(s)? as f32;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{s}: out of the range of a 32-bit float"))
    }
}

/// A fraction or probability in [0, 1] (score and overlap thresholds, `--max-bad-frames`).
pub fn fraction_0_1(s: &str) -> Result<f64, String> {
    let x = finite_f64(s)?;
    if (0.0..=1.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{s}: must be in [0, 1]"))
    }
}

/// Minutes of a time budget: finite, at least 0, at most [`MAX_MINUTES`].
pub fn minutes(s: &str) -> Result<f64, String> {
    let x = finite_non_negative_f64(s)?;
    if x <= MAX_MINUTES {
        Ok(x)
    } else {
        Err(format!("{s}: at most {MAX_MINUTES:e} minutes"))
    }
}

/// A time budget of `minutes` (checked by [`minutes`]) as a duration.
pub fn minutes_duration(minutes: f64) -> std::time::Duration {
    std::time::Duration::from_secs_f64(minutes.clamp(0.0, MAX_MINUTES) * 60.0)
}

/// Worker threads: 1 to [`anchordist::threads::MAX_THREADS`].
pub fn threads(s: &str) -> Result<usize, String> {
    let n: usize = number(s)?;
    let max = anchordist::threads::MAX_THREADS;
    if (1..=max).contains(&n) {
        Ok(n)
    } else {
        Err(format!("{s}: from 1 to {max} threads"))
    }
}

/// Epochs of training: 1 to [`MAX_EPOCHS`].
pub fn epochs(s: &str) -> Result<u64, String> {
    let n: u64 = number(s)?;
    if (1..=MAX_EPOCHS).contains(&n) {
        Ok(n)
    } else {
        Err(format!("{s}: from 1 to {MAX_EPOCHS} epochs"))
    }
}

/// Images per batch: 1 to [`MAX_BATCH`].
pub fn batch(s: &str) -> Result<usize, String> {
    let n: usize = number(s)?;
    if (1..=MAX_BATCH).contains(&n) {
        Ok(n)
    } else {
        Err(format!("{s}: from 1 to {MAX_BATCH} images"))
    }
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

/// `--max-bad-frames`, shared by every command that reads a dataset or a folder of images.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct BadFramesArg {
    /// The fraction of the frames (images for `detect --dir`) that may be bad, skipped and
    /// reported, in [0, 1]; one more, or every frame, fails the command.
    #[arg(long, default_value_t = DEFAULT_MAX_BAD_FRAMES, value_parser = fraction_0_1)]
    pub max_bad_frames: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_outside_their_range_are_refused() {
        for bad in ["nan", "inf", "-inf", "-1", "0", "1e400", "x", ""] {
            assert!(finite_positive_f64(bad).is_err(), "{bad}");
            assert!(finite_positive_f32(bad).is_err(), "{bad}");
        }
        assert!(finite_positive_f32("1e39").is_err());
        assert!(finite_positive_f32("1e-50").is_err());
        assert_eq!(finite_positive_f32("1e-4"), Ok(1e-4));
        assert!(finite_non_negative_f64("-0.1").is_err());
        assert_eq!(finite_non_negative_f64("0"), Ok(0.0));
        for bad in ["-0.01", "1.01", "nan", "inf"] {
            assert!(fraction_0_1(bad).is_err(), "{bad}");
        }
        assert_eq!(fraction_0_1("1"), Ok(1.0));
        for bad in ["-1", "nan", "1e300", "inf", "1e8"] {
            assert!(minutes(bad).is_err(), "{bad}");
        }
        assert_eq!(minutes("0"), Ok(0.0));
        assert_eq!(minutes_duration(MAX_MINUTES).as_secs(), 6e8 as u64);
        for bad in ["0", "257", "-1", "99999999999999999999999"] {
            assert!(threads(bad).is_err(), "{bad}");
        }
        assert_eq!(threads("256"), Ok(256));
        assert!(batch("0").is_err() && batch("1025").is_err());
        assert!(epochs("0").is_err() && epochs("18446744073709551615").is_err());
        assert_eq!(epochs("20"), Ok(20));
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
