//! The numeric values of the command line, each kind checked in one place when the flags are
//! parsed (clap's `value_parser`), so that no command starts on a value it cannot use: a
//! refusal is clap's usage error (exit 2) naming the flag. Here the plain numbers; the sizes
//! of a run in [`run`], of a model and its camera in [`model`].

mod model;
mod run;

pub use model::*;
pub use run::*;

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

/// A number of type `T`.
fn number<T: std::str::FromStr>(s: &str) -> Result<T, String> {
    s.trim()
        .parse::<T>()
        .map_err(|_| format!("{s:?} is not a number"))
}

/// A finite number.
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

/// The largest learning rate a run may ask for: Adam's steps are about this size in every
/// weight, so anything above it throws the weights out of any trained range in one step.
pub const MAX_LEARNING_RATE: f32 = 1.0;

/// A learning rate: a positive `f32` (not rounded to 0) of at most [`MAX_LEARNING_RATE`].
pub fn learning_rate(s: &str) -> Result<f32, String> {
    let x = finite_positive_f64(s)?;
    if x > MAX_LEARNING_RATE as f64 {
        return Err(format!(
            "{s}: a learning rate is at most {MAX_LEARNING_RATE}"
        ));
    }
    match x as f32 {
        lr if lr > 0.0 => Ok(lr),
        _ => Err(format!("{s}: too small for a 32-bit float")),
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

/// The largest focal length factor a zoom may draw (`train --zoom`): at 4 a car fills a
/// quarter of the input that it filled before, or the input shows sixteen times the scene.
pub const MAX_ZOOM: f64 = 4.0;

/// A zoom's largest focal length factor, in `[1, MAX_ZOOM]` (1: no zoom).
pub fn zoom_factor(s: &str) -> Result<f64, String> {
    let x = finite_f64(s)?;
    if (1.0..=MAX_ZOOM).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{s}: must be in [1, {MAX_ZOOM}]"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_outside_their_range_are_refused() {
        for bad in ["nan", "inf", "-inf", "-1", "0", "1e400", "x", ""] {
            assert!(finite_positive_f64(bad).is_err(), "{bad}");
            assert!(learning_rate(bad).is_err(), "{bad}");
        }
        for bad in ["1e39", "1e19", "1.001", "1e-50"] {
            assert!(learning_rate(bad).is_err(), "{bad}");
        }
        assert_eq!(learning_rate("1e-4"), Ok(1e-4));
        assert_eq!(learning_rate("1"), Ok(1.0));
        assert!(finite_non_negative_f64("-0.1").is_err());
        assert_eq!(finite_non_negative_f64("0"), Ok(0.0));
        for bad in ["-0.01", "1.01", "nan", "inf"] {
            assert!(fraction_0_1(bad).is_err(), "{bad}");
        }
        assert_eq!(fraction_0_1("1"), Ok(1.0));
        for bad in ["0.99", "4.01", "nan", "inf", "-2"] {
            assert!(zoom_factor(bad).is_err(), "{bad}");
        }
        assert_eq!(zoom_factor("1.5"), Ok(1.5));
    }
}
