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
    // Only a missing file starts afresh; one that cannot be read as text is left alone.
    let old = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => "# Results\n".to_string(),
        Err(err) => anyhow::bail!(
            "cannot update {}: {err} (it is not a Markdown file this command may rewrite)",
            path.display()
        ),
    };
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
        // A file that is not text is refused and left as it was.
        let binary = dir.path().join("figure.png");
        std::fs::write(&binary, [0x89, b'P', b'N', b'G', 0xff, 0xfe]).unwrap();
        let err = update_section(&binary, "table", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("figure.png"), "{err}");
        assert_eq!(std::fs::read(&binary).unwrap().len(), 6);
        // `--results none`: no file of that name appears.
        let cwd = std::env::current_dir().unwrap();
        assert!(!update_section(Path::new("none"), "table", "x").unwrap());
        assert!(!cwd.join("none").exists());
    }
}
