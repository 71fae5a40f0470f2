//! KITTI `calib` files: the cameras' projection matrices and the rectifying and sensor
//! transforms, each key checked.

use std::fmt::Write as _;
use std::path::Path;

use super::{io_error, read_text, shorten, DataError};
use crate::camera::{Intrinsics, IntrinsicsError, Mount};

/// A KITTI `calib/NNNNNN.txt` file. Matrices are row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// `P0`..`P3`: 3x4 projection matrices of the four cameras after rectification; `P2` is the
    /// left colour camera of `image_2`.
    pub p: [[f64; 12]; 4],
    /// `R0_rect`: 3x3 rectifying rotation of the reference camera.
    pub r0_rect: [f64; 9],
    /// `Tr_velo_to_cam`: 3x4 rigid transform from the Velodyne to the reference camera.
    pub tr_velo_to_cam: [f64; 12],
    /// `Tr_imu_to_velo`: 3x4 rigid transform from the IMU to the Velodyne.
    pub tr_imu_to_velo: [f64; 12],
    /// Where the camera is mounted, for files that say (`camera_height`, in metres, and
    /// `camera_pitch`, in radians, positive looking down: the synthetic generator writes them
    /// for mounts other than KITTI's; a file with one of them has KITTI's value for the
    /// other). `None` in KITTI's files.
    pub mount: Option<Mount>,
}

/// What is wrong with a calibration file; [`DataError::Calib`] adds the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CalibFieldError {
    /// One of the seven keys is absent.
    #[error("missing key {key}:")]
    MissingKey {
        /// The key, without its colon.
        key: &'static str,
    },
    /// A key appears twice.
    #[error("line {line}: key {key}: appears a second time")]
    DuplicateKey {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
    },
    /// A non-empty line has no `key:` prefix.
    #[error("line {line}: expected `KEY: values`, found {text:?}")]
    NoKey {
        /// 1-based line number.
        line: usize,
        /// The line, shortened.
        text: String,
    },
    /// A matrix has the wrong number of values.
    #[error("line {line}: key {key}: expected {expected} values, found {found}")]
    ValueCount {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
        /// Values required (12 for 3x4, 9 for 3x3).
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A matrix entry does not parse, or is NaN or infinite.
    #[error("line {line}: key {key}: value {index} is not a finite number: {text:?}")]
    NotANumber {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
        /// 1-based position of the value on the line.
        index: usize,
        /// The text of the value.
        text: String,
    },
    /// A mount key's value is outside what a camera can be mounted at.
    #[error("line {line}: key {key}: {value} is outside {range}")]
    Mount {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
        /// The value.
        value: f64,
        /// The values allowed, in words.
        range: &'static str,
    },
    /// `P2`'s intrinsics cannot be a camera's ([`Intrinsics::checked`]: values 1 and 6 are
    /// its focal lengths, 3 and 7 its principal point).
    #[error("line {line}: key P2: {error}")]
    Camera {
        /// 1-based line number.
        line: usize,
        /// What is wrong with the intrinsics.
        error: IntrinsicsError,
    },
}

/// The `expected` finite numbers after `key:` on line `line`.
fn parse_values(
    rest: &str,
    line: usize,
    key: &'static str,
    expected: usize,
) -> Result<Vec<f64>, CalibFieldError> {
    let tokens: Vec<&str> = rest.split_ascii_whitespace().take(expected + 1).collect();
    if tokens.len() != expected {
        return Err(CalibFieldError::ValueCount {
            line,
            key,
            expected,
            found: rest.split_ascii_whitespace().count(),
        });
    }
    tokens
        .iter()
        .enumerate()
        .map(|(j, t)| match t.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(CalibFieldError::NotANumber {
                line,
                key,
                index: j + 1,
                text: shorten(t),
            }),
        })
        .collect()
}

/// The keys of a calib file in KITTI's order, with the matrix size of each.
const CALIB_KEYS: [(&str, usize); 7] = [
    ("P0", 12),
    ("P1", 12),
    ("P2", 12),
    ("P3", 12),
    ("R0_rect", 9),
    ("Tr_velo_to_cam", 12),
    ("Tr_imu_to_velo", 12),
];

/// The mount's keys, each with one value, and the values each allows (a height over the
/// ground above 0 and below 100 m, a pitch short of looking straight up or down), in words.
const MOUNT_KEYS: [(&str, std::ops::Range<f64>, &str); 2] = [
    ("camera_height", f64::MIN_POSITIVE..100.0, "(0, 100) metres"),
    (
        "camera_pitch",
        -std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2,
        "(-pi/2, pi/2) radians",
    ),
];

/// Names under which KITTI's tracking and raw calib files write the same matrices.
const CALIB_ALIASES: [(&str, &str); 3] = [
    ("R_rect", "R0_rect"),
    ("Tr_velo_cam", "Tr_velo_to_cam"),
    ("Tr_imu_velo", "Tr_imu_to_velo"),
];

impl Calib {
    /// Parses the text of a calib file; `path` is only used in errors. Unknown keys are
    /// ignored (derived datasets add their own); each of the seven keys must appear once.
    /// The aliases of KITTI's tracking files (`R_rect`, `Tr_velo_cam`, `Tr_imu_velo`) are read.
    pub fn parse(text: &str, path: &Path) -> Result<Calib, DataError> {
        let err = |source| DataError::Calib {
            file: path.to_path_buf(),
            error: source,
        };
        let mut values: [Option<Vec<f64>>; 7] = Default::default();
        let mut mount: [Option<f64>; 2] = [None; 2];
        let mut p2_line = 0;
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                continue;
            }
            let Some((key, rest)) = line.split_once(':') else {
                return Err(err(CalibFieldError::NoKey {
                    line: line_no,
                    text: shorten(line),
                }));
            };
            let key = key.trim();
            let key = CALIB_ALIASES
                .iter()
                .find(|(alias, _)| *alias == key)
                .map_or(key, |(_, k)| k);
            if let Some(m) = MOUNT_KEYS.iter().position(|(name, ..)| *name == key) {
                let (name, allowed, range) = &MOUNT_KEYS[m];
                if mount[m].is_some() {
                    return Err(err(CalibFieldError::DuplicateKey {
                        line: line_no,
                        key: name,
                    }));
                }
                let value = parse_values(rest, line_no, name, 1).map_err(err)?[0];
                if !allowed.contains(&value) {
                    return Err(err(CalibFieldError::Mount {
                        line: line_no,
                        key: name,
                        value,
                        range,
                    }));
                }
                mount[m] = Some(value);
                continue;
            }
            let Some(k) = CALIB_KEYS.iter().position(|(name, _)| *name == key) else {
                continue;
            };
            let (name, expected) = CALIB_KEYS[k];
            if values[k].is_some() {
                return Err(err(CalibFieldError::DuplicateKey {
                    line: line_no,
                    key: name,
                }));
            }
            let row = parse_values(rest, line_no, name, expected).map_err(err)?;
            if name == "P2" {
                p2_line = line_no;
            }
            values[k] = Some(row);
        }
        if let Some(p2) = &values[2] {
            let p2: &[f64; 12] = p2.as_slice().try_into().expect("length checked above");
            if let Err(error) = Intrinsics::from_projection(p2).checked() {
                return Err(err(CalibFieldError::Camera {
                    line: p2_line,
                    error,
                }));
            }
        }
        let mut take = |k: usize| {
            values[k].take().ok_or_else(|| {
                err(CalibFieldError::MissingKey {
                    key: CALIB_KEYS[k].0,
                })
            })
        };
        let p12 = |v: Vec<f64>| -> [f64; 12] { v.try_into().expect("length checked above") };
        Ok(Calib {
            p: [p12(take(0)?), p12(take(1)?), p12(take(2)?), p12(take(3)?)],
            r0_rect: take(4)?.try_into().expect("length checked above"),
            tr_velo_to_cam: p12(take(5)?),
            tr_imu_to_velo: p12(take(6)?),
            mount: (mount != [None; 2]).then(|| Mount {
                height: mount[0].unwrap_or(Mount::KITTI.height),
                pitch: mount[1].unwrap_or(Mount::KITTI.pitch),
            }),
        })
    }

    /// The text of a calib file in KITTI's key order, each value in its shortest round-trip
    /// form, so that [`Calib::parse`] returns this calibration exactly.
    pub fn to_text(&self) -> String {
        let rows: [&[f64]; 7] = [
            &self.p[0],
            &self.p[1],
            &self.p[2],
            &self.p[3],
            &self.r0_rect,
            &self.tr_velo_to_cam,
            &self.tr_imu_to_velo,
        ];
        let mut s = String::new();
        for ((key, _), row) in CALIB_KEYS.iter().zip(rows) {
            s.push_str(key);
            s.push(':');
            for x in row {
                let _ = write!(s, " {x}");
            }
            s.push('\n');
        }
        if let Some(m) = &self.mount {
            let _ = writeln!(s, "camera_height: {}\ncamera_pitch: {}", m.height, m.pitch);
        }
        s
    }

    /// `P2`, the projection of the left colour camera (`image_2`).
    pub fn p2(&self) -> &[f64; 12] {
        &self.p[2]
    }
}

/// Reads a `calib` file.
pub fn read_calib(path: impl AsRef<Path>) -> Result<Calib, DataError> {
    let path = path.as_ref();
    Calib::parse(&read_text(path, "calib file")?, path)
}

/// Writes a `calib` file.
pub fn write_calib(path: impl AsRef<Path>, calib: &Calib) -> Result<(), DataError> {
    let path = path.as_ref();
    std::fs::write(path, calib.to_text()).map_err(|e| io_error(path, "calib file", e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{MAX_FOCAL_PIXELS, MAX_PRINCIPAL_POINT_PIXELS};
    use proptest::prelude::*;

    fn calib_text() -> String {
        let mut s = String::new();
        for (k, n) in CALIB_KEYS {
            s.push_str(k);
            s.push(':');
            for i in 0..n {
                // A positive focal length first, as every projection has.
                if i == 0 {
                    s.push_str(" 7.215000000000e+02");
                } else {
                    let _ = write!(s, " {}.000000000000e+00", i);
                }
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn a_mount_is_read_round_tripped_and_refused_out_of_range() {
        let p = Path::new("calib/000002.txt");
        assert_eq!(Calib::parse(&calib_text(), p).unwrap().mount, None);
        let mounted = format!("{}camera_height: 2.2\ncamera_pitch: -0.05\n", calib_text());
        let c = Calib::parse(&mounted, p).unwrap();
        let mount = Mount {
            height: 2.2,
            pitch: -0.05,
        };
        assert_eq!(c.mount, Some(mount));
        assert_eq!(Calib::parse(&c.to_text(), p).unwrap(), c);
        // One key alone: KITTI's value for the other.
        let height_only = format!("camera_height: 0.5\n{}", calib_text());
        let m = Calib::parse(&height_only, p).unwrap().mount.unwrap();
        assert_eq!((m.height, m.pitch), (0.5, 0.0));
        for (line, message) in [
            (
                "camera_height: 0",
                "calib/000002.txt: line 8: key camera_height: 0 is outside (0, 100) metres",
            ),
            (
                "camera_pitch: 2",
                "calib/000002.txt: line 8: key camera_pitch: 2 is outside (-pi/2, pi/2) radians",
            ),
            (
                "camera_height: nan",
                "calib/000002.txt: line 8: key camera_height: value 1 is not a finite number: \"nan\"",
            ),
            (
                "camera_pitch: 0 1",
                "calib/000002.txt: line 8: key camera_pitch: expected 1 values, found 2",
            ),
        ] {
            let text = format!("{}{line}\n", calib_text());
            assert_eq!(Calib::parse(&text, p).unwrap_err().to_string(), message);
        }
        let twice = format!("{mounted}camera_pitch: 0.1\n");
        assert!(Calib::parse(&twice, p)
            .unwrap_err()
            .to_string()
            .ends_with("line 10: key camera_pitch: appears a second time"));
    }

    #[test]
    fn calib_errors_name_file_and_key() {
        let p = Path::new("calib/000001.txt");
        let c = Calib::parse(&calib_text(), p).unwrap();
        assert_eq!(c.p2()[3], 3.0);
        let missing = calib_text().replace("Tr_imu_to_velo", "Other");
        assert_eq!(
            Calib::parse(&missing, p).unwrap_err().to_string(),
            "calib/000001.txt: missing key Tr_imu_to_velo:"
        );
        let short = calib_text().replace(" 11.000000000000e+00\nP3", "\nP3");
        assert_eq!(
            Calib::parse(&short, p).unwrap_err().to_string(),
            "calib/000001.txt: line 3: key P2: expected 12 values, found 11"
        );
        let nan = calib_text().replacen("5.000000000000e+00", "nan", 1);
        assert_eq!(
            Calib::parse(&nan, p).unwrap_err().to_string(),
            "calib/000001.txt: line 1: key P0: value 6 is not a finite number: \"nan\""
        );
        let dup = format!("{}P0: 1 2 3 4 5 6 7 8 9 10 11 12\n", calib_text());
        assert!(Calib::parse(&dup, p)
            .unwrap_err()
            .to_string()
            .contains("line 8: key P0: appears a second time"));
        assert!(Calib::parse("garbage\n", p)
            .unwrap_err()
            .to_string()
            .contains("line 1: expected `KEY: values`"));
        let aliased = calib_text().replace("R0_rect", "R_rect");
        assert_eq!(Calib::parse(&aliased, p).unwrap(), c);
        for (from, to) in [
            ("P2: 7.215000000000e+02", "P2: 0"),
            ("P2: 7.215000000000e+02", "P2: -721.5"),
            ("P2: 7.215000000000e+02", "P2: 1e308"),
            (
                "P2: 7.215000000000e+02 1.000000000000e+00 2.000000000000e+00 3.000000000000e+00 4.000000000000e+00 5.000000000000e+00",
                "P2: 721.5 1 2 3 4 -0",
            ),
        ] {
            let text = calib_text().replacen(from, to, 1);
            assert_ne!(text, calib_text());
            let e = Calib::parse(&text, p).unwrap_err().to_string();
            assert!(
                e.starts_with("calib/000001.txt: line 3: key P2: focal lengths fx"),
                "{e}"
            );
        }
        let far = calib_text().replacen(
            "P2: 7.215000000000e+02 1.000000000000e+00 2.000000000000e+00",
            "P2: 7.215000000000e+02 1.000000000000e+00 2e9",
            1,
        );
        let e = Calib::parse(&far, p).unwrap_err().to_string();
        assert!(
            e.starts_with("calib/000001.txt: line 3: key P2: principal point (2000000000.0, "),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn calib_write_then_read_is_bit_exact(v in prop::collection::vec(
            any::<f64>().prop_filter("finite", |x| x.is_finite()), 81)) {
            let p12 = |o: usize| -> [f64; 12] { v[o..o + 12].try_into().unwrap() };
            // The camera's intrinsics as parsing requires them: focal lengths in
            // (0, MAX_FOCAL_PIXELS], the principal point within MAX_PRINCIPAL_POINT_PIXELS.
            let focal = |x: f64| match x.abs() % MAX_FOCAL_PIXELS {
                0.0 => 1.0,
                f => f,
            };
            let mut p2 = p12(24);
            p2[0] = focal(p2[0]);
            p2[5] = focal(p2[5]);
            p2[2] %= MAX_PRINCIPAL_POINT_PIXELS;
            p2[6] %= MAX_PRINCIPAL_POINT_PIXELS;
            let c = Calib {
                p: [p12(0), p12(12), p2, p12(36)],
                r0_rect: v[48..57].try_into().unwrap(),
                tr_velo_to_cam: p12(57),
                tr_imu_to_velo: p12(69),
                mount: None,
            };
            let back = Calib::parse(&c.to_text(), Path::new("c.txt")).unwrap();
            let bits = |c: &Calib| c.to_text(); // Display is injective on f64 bits, -0 included
            prop_assert_eq!(bits(&back), bits(&c));
            prop_assert_eq!(back, c);
        }

        #[test]
        fn arbitrary_text_never_panics(text in ".{0,200}") {
            let _ = Calib::parse(&text, Path::new("c.txt"));
        }
    }
}
