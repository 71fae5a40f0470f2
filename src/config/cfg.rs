//! Darknet's `.cfg` syntax, without meaning: `[section]` headers, `key=value` lines, full-line
//! `#` and `;` comments, blank lines. The reader keeps every section's and key's line number for
//! the messages of [`crate::config::model`]; the writer produces the canonical text that the
//! reader reads back to the same sections.
//!
//! As in Darknet, a comment is a whole line whose first non-blank character is `#` or `;`;
//! text after a value is part of the value (so `filters=32 # wide` is an error naming the key,
//! not a silent 32). Keys and values are trimmed of surrounding whitespace; a key given twice in
//! one section is an error.

use super::error::{quote, ConfigError};

/// Largest input accepted, in bytes: a model configuration is a few kilobytes, and the limit
/// bounds the parser's time and memory on untrusted input.
pub const MAX_CFG_BYTES: usize = 1 << 20;

/// Most sections in one text (Darknet's largest networks have a few hundred).
pub const MAX_SECTIONS: usize = 4096;

/// Most keys in one section (Darknet's busiest sections have about forty).
pub const MAX_KEYS_PER_SECTION: usize = 256;

/// One `key=value` line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    /// The key, trimmed.
    pub key: String,
    /// The value, trimmed; never empty.
    pub value: String,
    /// 1-based line number (0 for an entry not read from text).
    pub line: usize,
}

/// A `[name]` header and the entries under it, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Section {
    /// The name between the brackets, trimmed.
    pub name: String,
    /// 1-based line number of the header (0 for a section not read from text).
    pub line: usize,
    /// The entries, in the order given.
    pub entries: Vec<Entry>,
}

impl Section {
    /// An empty section to be written (line 0).
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            line: 0,
            entries: Vec::new(),
        }
    }

    /// Appends `key=value` (line 0); for building sections to write.
    pub fn push(&mut self, key: &str, value: impl ToString) {
        self.entries.push(Entry {
            key: key.to_string(),
            value: value.to_string(),
            line: 0,
        });
    }

    /// The entry of `key`, if given.
    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.key == key)
    }
}

/// Keys and section names: ASCII letters, digits and `_`, as in every Darknet cfg.
fn is_name(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

/// Reads cfg bytes: checks the size limit and UTF-8, then [`parse`].
pub fn parse_bytes(bytes: &[u8]) -> Result<Vec<Section>, ConfigError> {
    check_size(bytes.len())?;
    let text = std::str::from_utf8(bytes).map_err(|e| ConfigError::NotUtf8 {
        line: 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count(),
    })?;
    parse(text)
}

fn check_size(size: usize) -> Result<(), ConfigError> {
    if size > MAX_CFG_BYTES {
        return Err(ConfigError::TooLarge {
            size,
            limit: MAX_CFG_BYTES,
        });
    }
    Ok(())
}

/// Reads cfg text into its sections, checking syntax, the limits and duplicate keys.
pub fn parse(text: &str) -> Result<Vec<Section>, ConfigError> {
    check_size(text.len())?;
    let mut sections: Vec<Section> = Vec::new();
    for (index, raw) in text.split('\n').enumerate() {
        let line = index + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') || trimmed.starts_with(';') {
            continue;
        }
        let syntax = || ConfigError::Syntax {
            line,
            text: quote(trimmed),
        };
        if let Some(inner) = trimmed.strip_prefix('[') {
            let name = inner.strip_suffix(']').ok_or_else(syntax)?.trim();
            if !is_name(name) {
                return Err(syntax());
            }
            if sections.len() == MAX_SECTIONS {
                return Err(ConfigError::Structure {
                    line,
                    section: name.to_string(),
                    problem: format!("more than {MAX_SECTIONS} sections; no model needs that many"),
                });
            }
            sections.push(Section {
                name: name.to_string(),
                line,
                entries: Vec::new(),
            });
            continue;
        }
        let (key, value) = trimmed.split_once('=').ok_or_else(syntax)?;
        let (key, value) = (key.trim(), value.trim());
        if !is_name(key) {
            return Err(syntax());
        }
        let Some(section) = sections.last_mut() else {
            return Err(ConfigError::KeyOutsideSection {
                line,
                key: key.to_string(),
            });
        };
        if value.is_empty() {
            return Err(ConfigError::BadValue {
                line,
                section: section.name.clone(),
                key: key.to_string(),
                expected: "a value after '='".into(),
                got: String::new(),
            });
        }
        if let Some(first) = section.get(key) {
            return Err(ConfigError::DuplicateKey {
                line,
                section: section.name.clone(),
                key: key.to_string(),
                first: first.line,
            });
        }
        if section.entries.len() == MAX_KEYS_PER_SECTION {
            return Err(ConfigError::Structure {
                line: section.line,
                section: section.name.clone(),
                problem: format!("more than {MAX_KEYS_PER_SECTION} keys in one section"),
            });
        }
        section.entries.push(Entry {
            key: key.to_string(),
            value: value.to_string(),
            line,
        });
    }
    Ok(sections)
}

/// Appends `section` in canonical form to `out`: a blank line if `out` is not empty, then
/// `# comment` if given, the header, and one `key=value` line per entry. Names and values
/// must be as [`parse`] produces them (trimmed, non-empty, one line), so that the text reads
/// back to the same section.
pub fn write_section(out: &mut String, section: &Section, comment: Option<&str>) {
    if !out.is_empty() {
        out.push('\n');
    }
    if let Some(comment) = comment {
        out.push_str("# ");
        out.push_str(comment);
        out.push('\n');
    }
    out.push('[');
    out.push_str(&section.name);
    out.push_str("]\n");
    for e in &section.entries {
        out.push_str(&e.key);
        out.push('=');
        out.push_str(&e.value);
        out.push('\n');
    }
}

/// The canonical text of `sections` (see [`write_section`]); line numbers are not written.
pub fn write(sections: &[Section]) -> String {
    let mut out = String::new();
    for s in sections {
        write_section(&mut out, s, None);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strip_lines(mut sections: Vec<Section>) -> Vec<Section> {
        for s in &mut sections {
            s.line = 0;
            for e in &mut s.entries {
                e.line = 0;
            }
        }
        sections
    }

    #[test]
    fn keeps_lines_and_tolerates_whitespace_comments_and_crlf() {
        let text =
            "# top\r\n[net]\r\n  width = 416 \r\n; semi\n\n\t[ convolutional ]\nfilters=32\n";
        let s = parse(text).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].name.as_str(), s[0].line), ("net", 2));
        assert_eq!(s[0].entries[0].key, "width");
        assert_eq!(s[0].entries[0].value, "416");
        assert_eq!(s[0].entries[0].line, 3);
        assert_eq!((s[1].name.as_str(), s[1].line), ("convolutional", 6));
        assert_eq!(s[1].entries[0].line, 7);
    }

    #[test]
    fn written_text_reads_back_and_is_a_fixed_point() {
        let text = "[net]\nwidth=416\nsteps = 1, 2\n\n[region]\nanchors = 1.3, 2.4\n";
        let first = parse(text).unwrap();
        let canonical = write(&first);
        assert_eq!(
            canonical,
            "[net]\nwidth=416\nsteps=1, 2\n\n[region]\nanchors=1.3, 2.4\n"
        );
        let again = parse(&canonical).unwrap();
        assert_eq!(strip_lines(again.clone()), strip_lines(first));
        assert_eq!(write(&again), canonical);
    }

    #[test]
    fn syntax_errors_name_the_line() {
        let e = parse("[net]\nwidth 416\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 2: expected a [section] header, key=value, a # or ; comment, or a blank line, got \"width 416\""
        );
        assert!(matches!(
            parse("[net\n"),
            Err(ConfigError::Syntax { line: 1, .. })
        ));
        assert!(matches!(
            parse("[]\n"),
            Err(ConfigError::Syntax { line: 1, .. })
        ));
        assert!(matches!(
            parse("[net]\n=3\n"),
            Err(ConfigError::Syntax { line: 2, .. })
        ));
        let e = parse("width=3\n").unwrap_err();
        assert!(e
            .to_string()
            .starts_with("line 1: key \"width\" comes before any [section]"));
        let e = parse("[net]\nwidth=\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 2, [net] key \"width\": expected a value after '=', got \"\""
        );
    }

    #[test]
    fn duplicate_keys_name_both_lines() {
        let e = parse("[convolutional]\nsize=3\n\nsize=1\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 4, [convolutional] key \"size\": given twice (first on line 2); remove one"
        );
    }

    #[test]
    fn limits_are_errors() {
        let big = "#".repeat(MAX_CFG_BYTES + 1);
        assert!(matches!(parse(&big), Err(ConfigError::TooLarge { .. })));
        assert!(matches!(
            parse_bytes(big.as_bytes()),
            Err(ConfigError::TooLarge { .. })
        ));
        let many: String = (0..=MAX_SECTIONS).map(|_| "[a]\n").collect();
        assert!(parse(&many).unwrap_err().to_string().contains("sections"));
        let keys: String = (0..=MAX_KEYS_PER_SECTION)
            .map(|i| format!("k{i}=1\n"))
            .collect();
        assert!(parse(&format!("[a]\n{keys}"))
            .unwrap_err()
            .to_string()
            .contains("keys in one section"));
        let e = parse_bytes(b"[net]\nwidth=4\xff16\n").unwrap_err();
        assert_eq!(e.to_string(), "line 2: the cfg text is not valid UTF-8");
    }

    #[test]
    fn long_lines_are_quoted_short() {
        let long = "x".repeat(10_000);
        let msg = parse(&long).unwrap_err().to_string();
        assert!(msg.len() < 300, "{msg}");
        assert!(msg.ends_with("...\""));
    }
}
