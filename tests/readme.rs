//! The README's library example is the crate root's, which `cargo test` compiles as a doctest:
//! this keeps the README's copy from going stale.

/// The lines of the first code block after `start` in `text`, each with `prefix` removed.
fn code_block(text: &str, start: &str, prefix: &str) -> Vec<String> {
    let lines: Vec<&str> = text.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.trim_end().starts_with(start))
        .unwrap_or_else(|| panic!("no {start:?}"));
    lines[at + 1..]
        .iter()
        .map(|l| {
            l.strip_prefix(prefix)
                .unwrap_or(l.trim_start_matches(prefix.trim_end()))
                .to_string()
        })
        .take_while(|l| !l.starts_with("```"))
        .collect()
}

#[test]
fn readme_library_example_is_the_crate_doc_example() {
    let readme = include_str!("../README.md");
    let lib = include_str!("../src/lib.rs");
    let in_readme = code_block(readme, "```rust,no_run", "");
    let in_lib = code_block(lib, "//! ```no_run", "//! ");
    assert!(!in_readme.is_empty());
    assert_eq!(
        in_readme, in_lib,
        "README.md's library example differs from src/lib.rs's doctest: keep them the same"
    );
}
