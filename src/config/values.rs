//! Typed reading of one cfg section's values, each error naming line, section and key, and
//! the limits on the values a layer takes.

use super::cfg::{Entry, Section};
use super::error::{quote, ConfigError};

/// Most filters of one convolution.
pub const MAX_FILTERS: usize = 32768;
/// Largest kernel or pooling window side.
pub const MAX_KERNEL: usize = 31;
/// Largest stride of one layer.
pub const MAX_STRIDE: usize = 32;
/// Most convolution weights in the whole network (1 GiB of f32; yolov2-voc has 50 million).
pub const MAX_PARAMETERS: u64 = 1 << 28;

pub(crate) fn structure(s: &Section, problem: impl Into<String>) -> ConfigError {
    ConfigError::Structure {
        line: s.line,
        section: s.name.clone(),
        problem: problem.into(),
    }
}

pub(crate) fn bad(s: &Section, e: &Entry, expected: impl Into<String>) -> ConfigError {
    ConfigError::BadValue {
        line: e.line,
        section: s.name.clone(),
        key: e.key.clone(),
        expected: expected.into(),
        got: quote(&e.value),
    }
}

pub(crate) fn missing(s: &Section, key: &str, expected: impl Into<String>) -> ConfigError {
    ConfigError::MissingKey {
        line: s.line,
        section: s.name.clone(),
        key: key.to_string(),
        expected: expected.into(),
    }
}

pub(crate) fn check_keys(s: &Section, allowed: &[&str]) -> Result<(), ConfigError> {
    match s
        .entries
        .iter()
        .find(|e| !allowed.contains(&e.key.as_str()))
    {
        Some(e) => Err(ConfigError::UnknownKey {
            line: e.line,
            section: s.name.clone(),
            key: e.key.clone(),
            expected: if allowed.is_empty() {
                "none (this section takes no keys)".into()
            } else {
                format!("one of {}", allowed.join(", "))
            },
        }),
        None => Ok(()),
    }
}

pub(crate) fn integer_range(min: usize, max: usize) -> String {
    match min {
        0 => format!("an integer from 0 to {max}"),
        1 => format!("a positive integer (at most {max})"),
        _ => format!("an integer from {min} to {max}"),
    }
}

/// `key` as an integer in `min..=max`; `default` when absent, or an error if there is none.
pub(crate) fn integer(
    s: &Section,
    key: &str,
    min: usize,
    max: usize,
    default: Option<usize>,
) -> Result<usize, ConfigError> {
    let expected = integer_range(min, max);
    let Some(e) = s.get(key) else {
        return default.ok_or_else(|| missing(s, key, expected));
    };
    match e.value.parse::<u64>() {
        Ok(v) if v >= min as u64 && v <= max as u64 => Ok(v as usize),
        _ => Err(bad(s, e, expected)),
    }
}

/// Darknet's `groups`, accepted only as 1: grouped convolutions and softmaxes are not
/// supported, and a cfg that asks for them must not silently get ungrouped ones.
pub(crate) fn ungrouped(s: &Section) -> Result<(), ConfigError> {
    match s.get("groups") {
        Some(e) if e.value != "1" => Err(bad(s, e, "1 (groups are not supported)")),
        _ => Ok(()),
    }
}

/// `key` as Darknet's 0/1 flag, `false` when absent.
pub(crate) fn flag(s: &Section, key: &str) -> Result<bool, ConfigError> {
    match s.get(key) {
        None => Ok(false),
        Some(e) if e.value == "0" => Ok(false),
        Some(e) if e.value == "1" => Ok(true),
        Some(e) => Err(bad(s, e, "0 or 1")),
    }
}

/// `key` as one of named `options`; `default` when absent, or an error if there is none.
pub(crate) fn choice<T: Copy>(
    s: &Section,
    key: &str,
    options: &[(&str, T)],
    default: Option<T>,
) -> Result<T, ConfigError> {
    let names: Vec<&str> = options.iter().map(|(n, _)| *n).collect();
    let expected = format!("one of {}", names.join(", "));
    let Some(e) = s.get(key) else {
        return default.ok_or_else(|| missing(s, key, expected));
    };
    options
        .iter()
        .find(|(n, _)| *n == e.value)
        .map(|&(_, v)| v)
        .ok_or_else(|| bad(s, e, expected))
}

/// `key` as exactly `count` comma-separated finite numbers, each accepted by `valid`;
/// `expected` describes them for the message.
pub(crate) fn numbers(
    s: &Section,
    key: &str,
    count: usize,
    expected: &str,
    valid: impl Fn(f64) -> bool,
) -> Result<Vec<f64>, ConfigError> {
    let e = s.get(key).ok_or_else(|| missing(s, key, expected))?;
    // Counting first keeps a huge list from being parsed only to be refused.
    if e.value.split(',').count() != count {
        return Err(bad(s, e, expected));
    }
    e.value
        .split(',')
        .map(|t| match t.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && valid(v) => Ok(v),
            _ => Err(bad(s, e, expected)),
        })
        .collect()
}

pub(crate) fn format_numbers(values: impl IntoIterator<Item = f64>) -> String {
    values
        .into_iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
