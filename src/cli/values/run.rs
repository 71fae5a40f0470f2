//! The sizes of a run: threads, epochs, images per batch, time budgets, bad frames, a
//! benchmark's repetitions and seconds.

use anchordist::data::dataset::DEFAULT_MAX_BAD_FRAMES;

use super::{finite_non_negative_f64, fraction_0_1, number};

/// The most minutes a time budget may give: far beyond any run (about 19 years), and small
/// enough that its duration in seconds is exact.
pub const MAX_MINUTES: f64 = 1e7;

/// The most images per batch.
pub const MAX_BATCH: usize = 1024;

/// The most epochs of a run: far beyond any schedule, and few enough that the steps of a run
/// (epochs times batches) cannot overflow.
pub const MAX_EPOCHS: u64 = 1_000_000;

/// The most timed repetitions of a benchmark (`--runs`, `--steps`): far beyond any
/// measurement, and few enough that the times kept of them are a small allocation.
pub const MAX_REPETITIONS: usize = 1_000_000;

/// The most seconds a benchmark may spend timing one row (`bench kernels --seconds`): an hour.
pub const MAX_BENCH_SECONDS: f64 = 3600.0;

/// The most frames a synthetic dataset may have: KITTI's six-digit frame ids.
pub const MAX_SYNTH_FRAMES: usize = 1_000_000;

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

/// A count of `what` from 1 to `max`: the one parser of every whole-number size of a run, so
/// that each refuses 0, a negative or a non-number, and too many, in the same words.
fn count_1_to<T>(s: &str, max: T, what: &str) -> Result<T, String>
where
    T: std::str::FromStr + PartialOrd + From<u8> + std::fmt::Display,
{
    let n: T = number(s)?;
    if n >= T::from(1) && n <= max {
        Ok(n)
    } else {
        Err(format!("{s}: from 1 to {max} {what}"))
    }
}

/// Worker threads: 1 to [`anchordist::threads::MAX_THREADS`].
pub fn threads(s: &str) -> Result<usize, String> {
    count_1_to(s, anchordist::threads::MAX_THREADS, "threads")
}

/// Epochs of training: 1 to [`MAX_EPOCHS`].
pub fn epochs(s: &str) -> Result<u64, String> {
    count_1_to(s, MAX_EPOCHS, "epochs")
}

/// Images per batch: 1 to [`MAX_BATCH`].
pub fn batch(s: &str) -> Result<usize, String> {
    count_1_to(s, MAX_BATCH, "images")
}

/// Timed repetitions of a benchmark: 1 to [`MAX_REPETITIONS`].
pub fn repetitions(s: &str) -> Result<usize, String> {
    count_1_to(s, MAX_REPETITIONS, "repetitions")
}

/// Seconds a benchmark times one row: finite, positive, at most [`MAX_BENCH_SECONDS`].
pub fn bench_seconds(s: &str) -> Result<f64, String> {
    let x = super::finite_positive_f64(s)?;
    if x <= MAX_BENCH_SECONDS {
        Ok(x)
    } else {
        Err(format!("{s}: at most {MAX_BENCH_SECONDS} seconds"))
    }
}

/// Frames of a synthetic dataset: 1 to [`MAX_SYNTH_FRAMES`].
pub fn synth_frames(s: &str) -> Result<usize, String> {
    count_1_to(s, MAX_SYNTH_FRAMES, "frames (six-digit ids)")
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
    fn a_count_is_refused_outside_1_to_its_maximum_in_its_own_words() {
        assert_eq!(count_1_to("3", 3u64, "things"), Ok(3));
        assert_eq!(count_1_to(" 1", 3usize, "things"), Ok(1));
        assert_eq!(
            count_1_to("0", 3usize, "things"),
            Err("0: from 1 to 3 things".into())
        );
        assert_eq!(
            count_1_to("4", 3u64, "things"),
            Err("4: from 1 to 3 things".into())
        );
        assert_eq!(
            count_1_to("-1", 3usize, "things"),
            Err("\"-1\" is not a number".into())
        );
        assert_eq!(
            synth_frames("0"),
            Err("0: from 1 to 1000000 frames (six-digit ids)".into())
        );
    }

    #[test]
    fn sizes_outside_their_range_are_refused() {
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
        for bad in ["0", "-1", "1000001", "99999999999"] {
            assert!(repetitions(bad).is_err(), "{bad}");
        }
        assert_eq!(repetitions("20"), Ok(20));
        for bad in ["0", "nan", "inf", "3601", "1e300"] {
            assert!(bench_seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(bench_seconds("0.3"), Ok(0.3));
        assert!(synth_frames("0").is_err() && synth_frames("1000001").is_err());
        assert_eq!(synth_frames("1000000"), Ok(1_000_000));
    }
}
