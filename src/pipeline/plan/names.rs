//! Which dataset names can become a folder of the output.

/// A dataset name becomes the folder `data/<name>/` of the output and a cell of every audit
/// sheet: it must be one plain path component of ASCII letters, digits, `_`, `-` and `.`,
/// starting with a letter, digit or `_` (so never a spreadsheet formula's `= + - @`), at
/// most 100 bytes, whether it came from the manifest or from `dataset_info.json`.
pub fn safe_name(name: &str) -> std::result::Result<(), String> {
    let why = if name.is_empty() {
        Some("it is empty")
    } else if name == "." || name == ".." {
        Some("it names a folder above or at the output")
    } else if name.contains(['/', '\\']) {
        Some("it contains a path separator")
    } else if name.chars().any(char::is_control) {
        Some("it contains a control character")
    } else if name.starts_with('.') {
        Some("it starts with a dot (hidden, and the tool's own temp files do)")
    } else if name.starts_with(['=', '+', '-', '@']) {
        Some(
            "it starts like a spreadsheet formula (= + - @), and it is a cell of every audit sheet",
        )
    } else if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b))
    {
        Some("it holds a character other than ASCII letters, digits, '_', '-' and '.'")
    } else if name.len() > 100 {
        Some("it is longer than 100 bytes")
    } else {
        None
    };
    match why {
        Some(w) => Err(format!(
            "dataset name {name:?} cannot be a folder of the output: {w}; give the entry a `name:` of letters, digits, '_', '-' or '.'"
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_name_must_be_one_plain_folder() {
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "a/b",
            "a\\b",
            ".hidden",
            "a\0b",
            "tab\tname",
            "=HYPERLINK(\"x\")",
            "+1",
            "-x",
            "@sum",
            "a b",
            "naïve",
            "a,b",
        ] {
            assert!(safe_name(bad).is_err(), "{bad:?}");
        }
        assert!(safe_name(&"x".repeat(101)).is_err());
        for good in [
            "bridge",
            "fractal20220817_data",
            "ds-a.v2",
            "_private",
            "3d_dataset",
            &"x".repeat(100),
        ] {
            assert!(safe_name(good).is_ok(), "{good:?}");
        }
    }
}
