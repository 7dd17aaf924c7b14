//! Keeps `docs/RESULTS.md` generated: each command owns a section between markers and rewrites it.

use std::path::Path;

use anyhow::{Context, Result};

/// Replaces (or appends) the section `name` of a Markdown file, between
/// `<!-- BEGIN name -->` and `<!-- END name -->`, atomically.
pub fn update_section(path: &Path, name: &str, body: &str) -> Result<()> {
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
        .with_context(|| format!("updating {}", path.display()))
}
