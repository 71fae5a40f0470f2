//! KITTI `label_2` files: one object per line, parsed and validated field by field.

use std::fmt::Write as _;
use std::path::Path;

use super::{io_error, read_text, shorten, DataError};
use crate::boxes::{BBox, Dimensions, ObjectClass};

/// One line of a KITTI `label_2` file: 15 fields, plus a 16th (score) in result files.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Field 1, `type`: `Car`, `Van`, `Truck`, `Pedestrian`, `Person_sitting`, `Cyclist`,
    /// `Tram`, `Misc` or `DontCare`.
    pub class: String,
    /// Field 2: fraction of the object outside the image, 0..1 (-1 for DontCare).
    pub truncated: f32,
    /// Field 3: 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (-1 for DontCare).
    pub occluded: i32,
    /// Field 4: observation angle in radians, -pi..pi.
    pub alpha: f32,
    /// Fields 5-8: 2D box in pixels of the left colour image.
    pub bbox: BBox,
    /// Fields 9-11: height, width, length in metres.
    pub dimensions: Dimensions,
    /// Fields 12-14: bottom centre of the 3D box in rectified camera coordinates, metres.
    pub location: [f32; 3],
    /// Field 15: rotation around the camera's y axis, -pi..pi.
    pub rotation_y: f32,
    /// Field 16, only in result files: detection confidence.
    pub score: Option<f32>,
}

impl Object {
    /// The class, parsed from [`Object::class`]; `None` for a name KITTI does not define
    /// (never the case for an object returned by [`parse_label_line`]).
    pub fn object_class(&self) -> Option<ObjectClass> {
        ObjectClass::parse(&self.class)
    }

    /// Whether this line marks an unlabelled region rather than an object.
    pub fn is_dont_care(&self) -> bool {
        self.class == ObjectClass::DontCare.name()
    }
}

/// Names of the 16 label fields, 1-based in messages as in KITTI's devkit documentation.
const FIELD_NAMES: [&str; 16] = [
    "type",
    "truncated",
    "occluded",
    "alpha",
    "left",
    "top",
    "right",
    "bottom",
    "height",
    "width",
    "length",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
];

/// What is wrong with one label line; [`DataError::Label`] adds the file and line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LabelFieldError {
    /// Not 15 or 16 whitespace-separated fields.
    #[error("expected 15 fields (16 with a score), found {found}")]
    FieldCount {
        /// The number of fields on the line.
        found: usize,
    },
    /// Field 1 is not one of KITTI's class names.
    #[error("field 1 (type) is not a KITTI class: {text:?} (expected one of Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc, DontCare)")]
    UnknownClass {
        /// The text of the field.
        text: String,
    },
    /// A numeric field does not parse.
    #[error("field {field} ({name}) is not a number: {text:?}")]
    NotANumber {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// The occlusion field is not an integer.
    #[error("field {field} ({name}) is not an integer: {text:?}")]
    NotAnInteger {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// A field parses to NaN or an infinity.
    #[error("field {field} ({name}) is not finite: {text:?}")]
    NotFinite {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// A dimension of an object (not DontCare) is negative.
    #[error("field {field} ({name}) is negative: {value}")]
    Negative {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The value.
        value: f32,
    },
    /// A field of an object (not DontCare) is outside its documented range.
    #[error("field {field} ({name}) is {value}, outside {expected}")]
    OutOfRange {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The value, as written.
        value: String,
        /// The allowed range, in words.
        expected: &'static str,
    },
    /// `right < left` or `bottom < top`.
    #[error(
        "field {field} ({name}) is {value}, less than field {other_field} ({other_name}) {other}"
    )]
    InvertedBox {
        /// 1-based number of the right or bottom field.
        field: usize,
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f32,
        /// 1-based number of the left or top field.
        other_field: usize,
        /// Its name.
        other_name: &'static str,
        /// Its value.
        other: f32,
    },
}

fn parse_f32(fields: &[&str], i: usize) -> Result<f32, LabelFieldError> {
    let text = fields[i];
    let (field, name) = (i + 1, FIELD_NAMES[i]);
    let value: f32 = text.parse().map_err(|_| LabelFieldError::NotANumber {
        field,
        name,
        text: shorten(text),
    })?;
    if !value.is_finite() {
        return Err(LabelFieldError::NotFinite {
            field,
            name,
            text: shorten(text),
        });
    }
    Ok(value)
}

/// Parses one label line (15 fields, or 16 with a score) and validates it.
///
/// Checks on every line: field count, class name, numbers finite, `right >= left`,
/// `bottom >= top`. On objects other than DontCare (whose 3D fields are KITTI's -1 / -1000 /
/// -10 placeholders) also: dimensions >= 0, truncation in 0..=1, occlusion in 0..=3.
pub fn parse_label_line(line: &str) -> Result<Object, LabelFieldError> {
    let fields: Vec<&str> = line.split_ascii_whitespace().take(17).collect();
    if fields.len() != 15 && fields.len() != 16 {
        return Err(LabelFieldError::FieldCount {
            found: line.split_ascii_whitespace().count(),
        });
    }
    let class = ObjectClass::parse(fields[0]).ok_or_else(|| LabelFieldError::UnknownClass {
        text: shorten(fields[0]),
    })?;
    let mut v = [0.0f32; 16];
    for i in (1..fields.len()).filter(|&i| i != 2) {
        v[i] = parse_f32(&fields, i)?;
    }
    let occluded: i32 = fields[2]
        .parse()
        .map_err(|_| LabelFieldError::NotAnInteger {
            field: 3,
            name: FIELD_NAMES[2],
            text: shorten(fields[2]),
        })?;
    for (hi, lo) in [(6, 4), (7, 5)] {
        if v[hi] < v[lo] {
            return Err(LabelFieldError::InvertedBox {
                field: hi + 1,
                name: FIELD_NAMES[hi],
                value: v[hi],
                other_field: lo + 1,
                other_name: FIELD_NAMES[lo],
                other: v[lo],
            });
        }
    }
    if class != ObjectClass::DontCare {
        for i in 8..11 {
            if v[i] < 0.0 {
                return Err(LabelFieldError::Negative {
                    field: i + 1,
                    name: FIELD_NAMES[i],
                    value: v[i],
                });
            }
        }
        if !(0.0..=1.0).contains(&v[1]) {
            return Err(LabelFieldError::OutOfRange {
                field: 2,
                name: FIELD_NAMES[1],
                value: fields[1].to_string(),
                expected: "0..=1",
            });
        }
        if !(0..=3).contains(&occluded) {
            return Err(LabelFieldError::OutOfRange {
                field: 3,
                name: FIELD_NAMES[2],
                value: fields[2].to_string(),
                expected: "0..=3",
            });
        }
    }
    Ok(Object {
        class: class.name().to_string(),
        truncated: v[1],
        occluded,
        alpha: v[3],
        bbox: BBox {
            left: v[4],
            top: v[5],
            right: v[6],
            bottom: v[7],
        },
        dimensions: Dimensions {
            height: v[8],
            width: v[9],
            length: v[10],
        },
        location: [v[11], v[12], v[13]],
        rotation_y: v[14],
        score: (fields.len() == 16).then_some(v[15]),
    })
}

/// Writes one label line without a newline. `{}` of an f32 is its shortest representation that
/// parses back to the same bits, so [`parse_label_line`] returns `object` exactly.
pub fn format_label_line(object: &Object) -> String {
    let o = object;
    let mut s = format!(
        "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
        o.class,
        o.truncated,
        o.occluded,
        o.alpha,
        o.bbox.left,
        o.bbox.top,
        o.bbox.right,
        o.bbox.bottom,
        o.dimensions.height,
        o.dimensions.width,
        o.dimensions.length,
        o.location[0],
        o.location[1],
        o.location[2],
        o.rotation_y
    );
    if let Some(score) = o.score {
        let _ = write!(s, " {score}");
    }
    s
}

/// Parses the text of a label file; `path` is only used in errors. Blank lines are skipped
/// (some tools end files with one); line numbers in errors count them.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<Object>, DataError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            parse_label_line(l).map_err(|source| DataError::Label {
                file: path.to_path_buf(),
                line: i + 1,
                error: source,
            })
        })
        .collect()
}

/// Reads a `label_2` file (an empty file is a frame without objects).
pub fn read_labels(path: impl AsRef<Path>) -> Result<Vec<Object>, DataError> {
    let path = path.as_ref();
    parse_labels(&read_text(path, "label file")?, path)
}

/// Writes a `label_2` file, one line per object, each ending in a newline.
pub fn write_labels(path: impl AsRef<Path>, objects: &[Object]) -> Result<(), DataError> {
    let path = path.as_ref();
    let mut text = String::new();
    for o in objects {
        text.push_str(&format_label_line(o));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| io_error(path, "label file", e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CAR: &str =
        "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57";

    fn err(line: &str) -> String {
        parse_label_line(line).unwrap_err().to_string()
    }

    /// Replaces field `i` (1-based) of `CAR`.
    fn with_field(i: usize, text: &str) -> String {
        let mut f: Vec<&str> = CAR.split(' ').collect();
        f[i - 1] = text;
        f.join(" ")
    }

    #[test]
    fn parses_kitti_two_decimal_lines_and_dont_care() {
        let o = parse_label_line(CAR).unwrap();
        assert_eq!(o.object_class(), Some(ObjectClass::Car));
        assert_eq!(o.bbox.right, 423.81);
        assert_eq!(o.dimensions.length, 3.69);
        assert_eq!(o.location, [-16.53, 2.39, 58.49]);
        assert_eq!(o.score, None);
        let d = parse_label_line(
            "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10",
        )
        .unwrap();
        assert!(d.is_dont_care());
        assert_eq!(d.occluded, -1);
        let scored = parse_label_line(&format!("{CAR} 0.93\r")).unwrap();
        assert_eq!(scored.score, Some(0.93));
    }

    #[test]
    fn each_malformed_field_is_named() {
        assert_eq!(
            err("Car 0 0 1"),
            "expected 15 fields (16 with a score), found 4"
        );
        assert!(err(&format!("{CAR} 1 2")).contains("found 17"));
        assert!(
            err(&with_field(1, "Cra")).starts_with("field 1 (type) is not a KITTI class: \"Cra\"")
        );
        // (field, its text, the error)
        let cases = [
            (5, "3x", "field 5 (left) is not a number: \"3x\""),
            (13, "NaN", "field 13 (y) is not finite: \"NaN\""),
            (4, "inf", "field 4 (alpha) is not finite: \"inf\""),
            (9, "-1.5", "field 9 (height) is negative: -1.5"),
            (11, "-0.1", "field 11 (length) is negative: -0.1"),
            (
                7,
                "300",
                "field 7 (right) is 300, less than field 5 (left) 387.63",
            ),
            (
                8,
                "100",
                "field 8 (bottom) is 100, less than field 6 (top) 181.54",
            ),
            (3, "0.5", "field 3 (occluded) is not an integer: \"0.5\""),
            (3, "4", "field 3 (occluded) is 4, outside 0..=3"),
            (2, "1.2", "field 2 (truncated) is 1.2, outside 0..=1"),
        ];
        for (field, text, expected) in cases {
            assert_eq!(err(&with_field(field, text)), expected, "field {field}");
        }
        assert_eq!(
            err(&format!("{CAR} x")),
            "field 16 (score) is not a number: \"x\""
        );
    }

    #[test]
    fn file_errors_name_file_line_and_field() {
        let text = format!("{CAR}\n\n{}\n", with_field(9, "-1.5"));
        let e = parse_labels(&text, Path::new("label_2/000123.txt")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "label_2/000123.txt:3: field 9 (height) is negative: -1.5"
        );
        let e = read_labels("/nonexistent/label_2/000007.txt").unwrap_err();
        assert_eq!(
            e.to_string(),
            "/nonexistent/label_2/000007.txt: label file not found"
        );
    }

    #[test]
    fn garbage_never_panics() {
        for line in [
            "",
            " ",
            "\u{0}\u{1}",
            "Car",
            "ÄÖÜ 1 2 3 4 5 6 7 8 9 10 11 12 13 14",
        ] {
            assert!(parse_label_line(line).is_err());
        }
        let long = "1 ".repeat(100_000);
        assert!(err(&long).contains("found 100000"));
    }

    fn finite() -> impl Strategy<Value = f32> {
        prop_oneof![
            any::<f32>().prop_filter("finite", |x| x.is_finite()),
            (-20000i32..20000).prop_map(|x| x as f32 / 100.0),
        ]
    }

    fn any_object() -> impl Strategy<Value = Object> {
        let class = prop::sample::select(ObjectClass::ALL.to_vec());
        (
            class,
            0.0f32..=1.0,
            0..=3i32,
            finite(),
            (finite(), finite(), 0.0f32..2000.0, 0.0f32..2000.0),
            (0.0f32..50.0, 0.0f32..50.0, 0.0f32..50.0),
            [finite(), finite(), finite()],
            finite(),
            proptest::option::of(finite()),
        )
            .prop_map(
                |(c, truncated, occluded, alpha, b, d, location, ry, score)| Object {
                    class: c.name().to_string(),
                    truncated,
                    occluded,
                    alpha,
                    // right and bottom are left and top plus a non-negative size; an infinite sum
                    // would not be a valid label, so clamp it.
                    bbox: BBox {
                        left: b.0,
                        top: b.1,
                        right: (b.0 + b.2).min(f32::MAX).max(b.0),
                        bottom: (b.1 + b.3).min(f32::MAX).max(b.1),
                    },
                    dimensions: Dimensions {
                        height: d.0,
                        width: d.1,
                        length: d.2,
                    },
                    location,
                    rotation_y: ry,
                    score,
                },
            )
    }

    proptest! {
        #[test]
        fn label_write_then_read_is_bit_exact(objects in prop::collection::vec(any_object(), 0..8)) {
            let text: String = objects.iter().map(|o| format_label_line(o) + "\n").collect();
            let back = parse_labels(&text, Path::new("x.txt")).unwrap();
            prop_assert_eq!(back.len(), objects.len());
            // `Debug` writes each f32 as the shortest text that reads back to its bits (`-0.0`
            // apart from `0.0`), so for these finite objects equal texts are equal bits.
            for (a, b) in objects.iter().zip(&back) {
                prop_assert_eq!(format!("{a:?}"), format!("{b:?}"));
            }
        }

        #[test]
        fn arbitrary_lines_never_panic(line in ".{0,200}") {
            let _ = parse_label_line(&line);
        }
    }
}
