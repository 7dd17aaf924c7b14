//! Keeps `docs/RESULTS.md` generated: each command owns a section between markers and rewrites it.

use std::path::Path;

use anyhow::{Context, Result};

/// Replaces (or appends) the section `name` of a Markdown file, between
/// `<!-- BEGIN name -->` and `<!-- END name -->`, atomically. A path of `none` writes nothing
/// (every command's `--results none`); returns whether a file was written.
pub fn update_section(path: &Path, name: &str, body: &str) -> Result<bool> {
    if path.as_os_str() == "none" {
        return Ok(false);
    }
    let begin = format!("<!-- BEGIN {name} (generated: do not edit by hand) -->");
    let end = format!("<!-- END {name} -->");
    let old = std::fs::read_to_string(path).unwrap_or_else(|_| "# Results\n".to_string());
    let block = format!("{begin}\n{}\n{end}", body.trim_end());
    let new = match (old.find(&begin), old.find(&end)) {
        (Some(start), Some(stop)) if stop > start => {
            format!("{}{}{}", &old[..start], block, &old[stop + end.len()..])
        }
        _ => format!("{}\n{}\n", old.trim_end(), block),
    };
    makehuman::write_atomically(path, new.as_bytes())
        .with_context(|| format!("updating {}", path.display()))?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_section_is_replaced_in_place_and_none_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("RESULTS.md");
        std::fs::write(&path, "# Results\n\nhand-written\n").unwrap();
        assert!(update_section(&path, "table", "first").unwrap());
        assert!(update_section(&path, "table", "second").unwrap());
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("hand-written") && text.contains("second"),
            "{text}"
        );
        assert!(!text.contains("first"), "{text}");
        assert_eq!(text.matches("BEGIN table").count(), 1, "{text}");
        // `--results none`: no file of that name appears.
        let cwd = std::env::current_dir().unwrap();
        assert!(!update_section(Path::new("none"), "table", "x").unwrap());
        assert!(!cwd.join("none").exists());
    }
}
