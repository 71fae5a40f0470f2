//! The one error type of configuration parsing: every variant names the line, and where there
//! is one the section and the key, and says what was expected, so that the file can be fixed
//! from the message alone.

/// A configuration text that cannot be read or does not describe a valid model.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The input is larger than [`crate::config::cfg::MAX_CFG_BYTES`].
    #[error("the cfg text is {size} bytes, more than the {limit} accepted; a model configuration is a few kilobytes")]
    TooLarge {
        /// Size of the input in bytes.
        size: usize,
        /// The limit.
        limit: usize,
    },
    /// The input is not UTF-8.
    #[error("line {line}: the cfg text is not valid UTF-8")]
    NotUtf8 {
        /// The line holding the first invalid byte.
        line: usize,
    },
    /// A line that is neither a `[section]` header, a `key=value` pair, a comment nor blank.
    #[error("line {line}: expected a [section] header, key=value, a # or ; comment, or a blank line, got {text:?}")]
    Syntax {
        /// The line.
        line: usize,
        /// Its text (shortened when long).
        text: String,
    },
    /// A `key=value` line before the first section header.
    #[error("line {line}: key {key:?} comes before any [section] header; the first section must be [net]")]
    KeyOutsideSection {
        /// The line.
        line: usize,
        /// The key.
        key: String,
    },
    /// A key given twice in one section.
    #[error(
        "line {line}, [{section}] key {key:?}: given twice (first on line {first}); remove one"
    )]
    DuplicateKey {
        /// The line of the second occurrence.
        line: usize,
        /// The section's name.
        section: String,
        /// The key.
        key: String,
        /// The line of the first occurrence.
        first: usize,
    },
    /// A section name this engine does not know.
    #[error("line {line}: unknown section [{section}]; expected one of {expected}")]
    UnknownSection {
        /// The header's line.
        line: usize,
        /// The section's name.
        section: String,
        /// The sections accepted.
        expected: String,
    },
    /// A key the section does not take (a typo must not silently change a model).
    #[error("line {line}, [{section}] key {key:?}: unknown key; expected {expected}")]
    UnknownKey {
        /// The key's line.
        line: usize,
        /// The section's name.
        section: String,
        /// The key.
        key: String,
        /// The keys the section takes.
        expected: String,
    },
    /// A key the section needs is absent.
    #[error("line {line}, [{section}]: missing key {key:?}, expected {expected}")]
    MissingKey {
        /// The section header's line.
        line: usize,
        /// The section's name.
        section: String,
        /// The key.
        key: String,
        /// What its value should be.
        expected: String,
    },
    /// A value that does not parse or is out of range.
    #[error("line {line}, [{section}] key {key:?}: expected {expected}, got {got:?}")]
    BadValue {
        /// The key's line.
        line: usize,
        /// The section's name.
        section: String,
        /// The key.
        key: String,
        /// What was expected.
        expected: String,
        /// The value given (shortened when long).
        got: String,
    },
    /// A section that is well-formed alone but wrong where it stands (order, count, a route
    /// to a later layer, a model whose parts disagree).
    #[error("line {line}, [{section}]: {problem}")]
    Structure {
        /// The section header's line (0 for a configuration not read from text).
        line: usize,
        /// The section's name.
        section: String,
        /// What is wrong and how to fix it.
        problem: String,
    },
}

/// Values quoted in messages are cut to this many characters, so that a megabyte-long line
/// does not become a megabyte-long message.
const QUOTE_LIMIT: usize = 80;

/// `text`, shortened to [`QUOTE_LIMIT`] characters with an ellipsis.
pub(crate) fn quote(text: &str) -> String {
    match text.char_indices().nth(QUOTE_LIMIT) {
        Some((end, _)) => format!("{}...", &text[..end]),
        None => text.to_string(),
    }
}
