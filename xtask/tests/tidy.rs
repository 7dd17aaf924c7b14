//! ARCHITECTURE.md's dependency rules hold: every `## crates/<name>` section's line
//! "Direct dependencies include none of: `a`, `b`." is checked against `cargo metadata` (the
//! crate's normal, non-optional dependencies as its Cargo.toml declares them).

use std::collections::BTreeMap;
use std::path::Path;

/// Crate name -> the names its section forbids.
fn rules(architecture: &str) -> BTreeMap<String, Vec<String>> {
    let mut rules = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in architecture.lines() {
        if let Some(name) = line.strip_prefix("## crates/") {
            current = Some(name.trim().to_string());
        } else if line.starts_with("## ") {
            current = None;
        } else if let (Some(name), Some(list)) = (
            &current,
            line.strip_prefix("Direct dependencies include none of: "),
        ) {
            let names: Vec<String> = list
                .split('`')
                .skip(1)
                .step_by(2)
                .map(str::to_string)
                .collect();
            rules.insert(name.clone(), names);
        }
    }
    rules
}

#[test]
fn no_crate_depends_on_what_its_architecture_section_forbids() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let architecture = std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap();
    let rules = rules(&architecture);
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let output = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let metadata: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let packages = metadata["packages"].as_array().unwrap();
    let crates_dir = root.join("crates").canonicalize().unwrap();
    let mut checked = Vec::new();
    let mut violations = Vec::new();
    for package in packages {
        let name = package["name"].as_str().unwrap();
        let manifest = Path::new(package["manifest_path"].as_str().unwrap());
        if !manifest.starts_with(&crates_dir) {
            continue;
        }
        // Every library crate has a section with a rule: a new crate needs one too.
        let Some(forbidden) = rules.get(name) else {
            violations.push(format!(
                "crates/{name} has no dependency rule in ARCHITECTURE.md"
            ));
            continue;
        };
        for dep in package["dependencies"].as_array().unwrap() {
            let dep_name = dep["name"].as_str().unwrap();
            let normal = dep["kind"].is_null();
            let optional = dep["optional"].as_bool().unwrap_or(false);
            if normal && !optional && forbidden.iter().any(|f| f == dep_name) {
                violations.push(format!("{name} depends on {dep_name}"));
            }
        }
        checked.push(name.to_string());
    }
    assert!(violations.is_empty(), "{violations:#?}");
    assert!(checked.len() >= 7, "checked only {checked:?}");
}

#[test]
fn the_rule_reader_finds_a_forbidden_dependency() {
    let text = "## crates/a\n\nDirect dependencies include none of: `b`, `c` (x).\n\n## xtask\n\nDirect dependencies include none of: `d`.\n";
    let rules = rules(text);
    assert_eq!(rules.len(), 1);
    assert_eq!(rules["a"], vec!["b".to_string(), "c".to_string()]);
}

/// The project's text files: sources, docs, specs and scripts (build outputs and fetched
/// packages left out), as (path relative to the root, contents).
fn text_files(root: &Path) -> Vec<(String, String)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        let mut entries: Vec<_> = entries.flatten().map(|e| e.path()).collect();
        entries.sort();
        for path in entries {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if path.is_dir() {
                if !matches!(
                    name,
                    "target" | "node_modules" | "dist" | "corpus" | "artifacts"
                ) {
                    walk(root, &path, out);
                }
            } else if [".rs", ".md", ".toml", ".js", ".mjs", ".sh"]
                .iter()
                .any(|ext| name.ends_with(ext))
                || name == "run"
            {
                if let Ok(text) = std::fs::read_to_string(&path) {
                    let relative = path.strip_prefix(root).unwrap_or(&path);
                    out.push((relative.display().to_string(), text));
                }
            }
        }
    }
    let mut out = Vec::new();
    for top in [
        "crates", "xtask", "docs", "viewer", "models", "datasets", ".ci", "fuzz", "tools",
    ] {
        walk(root, &root.join(top), &mut out);
    }
    for file in ["README.md", "ARCHITECTURE.md"] {
        if let Ok(text) = std::fs::read_to_string(root.join(file)) {
            out.push((file.to_string(), text));
        }
    }
    out
}

/// What a line says about the project's own history that a reader cannot see: an issue or item
/// number, an ordinal of a past work period, a dated heading.
fn history_marks(line: &str) -> Vec<String> {
    let lower = line.to_lowercase();
    let mut marks = Vec::new();
    for word in ["issue ", "issue #", "item ", "items "] {
        let mut from = 0;
        while let Some(at) = lower[from..].find(word) {
            let start = from + at;
            let after = &lower[start + word.len()..];
            let boundary = start == 0 || !lower.as_bytes()[start - 1].is_ascii_alphanumeric();
            if boundary && after.starts_with(|c: char| c.is_ascii_digit()) {
                marks.push(format!(
                    "'{}'",
                    line[start..].chars().take(12).collect::<String>()
                ));
            }
            from = start + word.len();
        }
    }
    const ORDINALS: [&str; 14] = [
        "first",
        "second",
        "third",
        "fourth",
        "fifth",
        "sixth",
        "seventh",
        "eighth",
        "ninth",
        "tenth",
        "eleventh",
        "twelfth",
        "thirteenth",
        "fourteenth",
    ];
    for ordinal in ORDINALS {
        for period in ["session", "work period", "round of work"] {
            if lower.contains(&format!("{ordinal} {period}")) {
                marks.push(format!("'{ordinal} {period}'"));
            }
        }
    }
    let heading = lower.trim_start_matches('#');
    if lower.starts_with('#')
        && heading.trim_start().len() > 10
        && heading.trim_start().as_bytes()[..4]
            .iter()
            .all(u8::is_ascii_digit)
        && heading.trim_start().as_bytes()[4] == b'-'
    {
        marks.push("a dated heading".into());
    }
    marks
}

#[test]
fn the_history_check_finds_what_it_is_meant_to_find() {
    assert_eq!(history_marks("as issue 14 asked").len(), 1);
    assert_eq!(history_marks("(Item 1's runs)").len(), 1);
    assert!(history_marks("each item of the list; an issue 'foo'").is_empty());
    assert_eq!(history_marks("(items 4 and 6)").len(), 1);
    // Assembled here, so that this file does not itself carry the phrase it checks for.
    let period = format!("the {} {} found", "seventh", "session");
    assert_eq!(history_marks(&period).len(), 1);
    assert_eq!(history_marks("## 2026-12-14: speed").len(), 1);
    assert!(
        history_marks("a tissue 3 cm thick; a tenth of the loss; split over sittings").is_empty()
    );
}

#[test]
fn no_code_or_doc_speaks_of_issue_numbers_or_past_work_periods() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut found = Vec::new();
    let files = text_files(&root);
    assert!(files.len() > 50, "found only {} files", files.len());
    for (path, text) in &files {
        if path.ends_with("tidy.rs") {
            continue; // this file names what it looks for
        }
        for (n, line) in text.lines().enumerate() {
            for mark in history_marks(line) {
                found.push(format!("{path}:{}: {mark}", n + 1));
            }
        }
    }
    assert!(found.is_empty(), "history belongs in git: {found:#?}");
}

#[test]
fn the_sources_stay_small_enough_to_read() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut xtask_lines = 0;
    let mut too_long = Vec::new();
    for (path, text) in text_files(&root) {
        if !path.ends_with(".rs") {
            continue;
        }
        let lines = text.lines().count();
        if path.starts_with("xtask/src") {
            xtask_lines += lines;
        }
        if lines > 900 {
            too_long.push(format!("{path}: {lines} lines"));
        }
    }
    assert!(
        too_long.is_empty(),
        "no source file over 900 lines: {too_long:#?}"
    );
    assert!(
        xtask_lines <= 1500,
        "xtask/src has {xtask_lines} lines: the developer's task runner holds no application logic"
    );
}

/// The functions of Rust source `text` longer than `limit` lines, as (name, first line, lines,
/// whether the comment above it says why it is kept whole: a line with "Kept whole:"). Braces
/// inside strings, character literals and comments are not counted.
fn long_functions(text: &str, limit: usize) -> Vec<(String, usize, usize, bool)> {
    // Each character's line, and whether it is code (not in a string, character or comment).
    let chars: Vec<char> = text.chars().collect();
    let mut code = vec![true; chars.len()];
    let mut i = 0;
    while i < chars.len() {
        let rest = &chars[i..];
        let skip = match rest {
            ['/', '/', ..] => rest.iter().position(|&c| c == '\n').unwrap_or(rest.len()),
            ['/', '*', ..] => {
                let (mut depth, mut j) = (0usize, 0);
                while j < rest.len() {
                    match (rest[j], rest.get(j + 1)) {
                        ('/', Some('*')) => (depth, j) = (depth + 1, j + 2),
                        ('*', Some('/')) => {
                            (depth, j) = (depth - 1, j + 2);
                            if depth == 0 {
                                break;
                            }
                        }
                        _ => j += 1,
                    }
                }
                j
            }
            ['r', '#', ..] | ['r', '"', ..]
                if i == 0 || !(chars[i - 1].is_alphanumeric() || chars[i - 1] == '_') =>
            {
                let hashes = rest[1..].iter().take_while(|&&c| c == '#').count();
                if rest.get(1 + hashes) != Some(&'"') {
                    1
                } else {
                    let close: String = std::iter::once('"')
                        .chain(std::iter::repeat_n('#', hashes))
                        .collect();
                    let body: String = rest[2 + hashes..].iter().collect();
                    2 + hashes + body.find(&close).map_or(body.len(), |k| k + close.len())
                }
            }
            ['"', ..] => {
                let mut j = 1;
                while j < rest.len() && rest[j] != '"' {
                    j += if rest[j] == '\\' { 2 } else { 1 };
                }
                j + 1
            }
            ['\'', '\\', ..] => 2 + rest[2..].iter().position(|&c| c == '\'').unwrap_or(0) + 1,
            ['\'', _, '\'', ..] => 3,
            _ => 0,
        };
        if skip == 0 {
            i += 1;
        } else {
            let end = (i + skip).min(chars.len());
            code[i..end].iter_mut().for_each(|c| *c = false);
            i = end;
        }
    }
    let mut line_of = Vec::with_capacity(chars.len());
    let mut line = 1;
    for &c in &chars {
        line_of.push(line);
        if c == '\n' {
            line += 1;
        }
    }
    let lines: Vec<&str> = text.lines().collect();
    let word = |k: usize| chars[k].is_alphanumeric() || chars[k] == '_';
    let mut found = Vec::new();
    for k in 0..chars.len().saturating_sub(3) {
        if !(code[k] && chars[k] == 'f' && chars[k + 1] == 'n' && chars[k + 2] == ' ')
            || (k > 0 && word(k - 1))
        {
            continue;
        }
        let name: String = chars[k + 3..]
            .iter()
            .take_while(|c| c.is_alphanumeric() || **c == '_')
            .collect();
        let Some(open) = (k..chars.len()).find(|&j| code[j] && matches!(chars[j], '{' | ';'))
        else {
            continue;
        };
        if chars[open] == ';' {
            continue;
        }
        let mut depth = 0i32;
        let Some(close) = (open..chars.len()).find(|&j| {
            if code[j] {
                depth += match chars[j] {
                    '{' => 1,
                    '}' => -1,
                    _ => 0,
                };
            }
            depth == 0
        }) else {
            continue;
        };
        let (first, last) = (line_of[k], line_of[close]);
        if last - first + 1 > limit {
            let reason = lines[..first - 1]
                .iter()
                .rev()
                .map(|l| l.trim())
                .take_while(|l| l.starts_with("//") || l.starts_with("#["))
                .any(|l| l.contains("Kept whole:"));
            found.push((name, first, last - first + 1, reason));
        }
    }
    found
}

#[test]
fn the_function_reader_measures_what_it_is_meant_to() {
    let body = "    let _ = \"}}}\";\n    let _ = '}';\n    // }\n".repeat(60);
    let text = format!(
        "fn short() {{}}\n/// Kept whole: one parser.\nfn long() {{\n{body}}}\nfn after(x: &'static str) {{\n{body}    let _ = r#\"{{\"#;\n}}\ntrait T {{ fn declared(); }}\n"
    );
    let found = long_functions(&text, 150);
    assert_eq!(
        found,
        vec![
            ("long".to_string(), 3, 182, true),
            ("after".to_string(), 185, 183, false)
        ]
    );
}

#[test]
fn no_function_is_longer_than_150_lines_without_a_reason_beside_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut unexplained = Vec::new();
    for (path, text) in text_files(&root) {
        if !path.ends_with(".rs") || path.contains("/tests/") || path.ends_with("tests.rs") {
            continue;
        }
        for (name, line, lines, reason) in long_functions(&text, 150) {
            if !reason {
                unexplained.push(format!("{path}:{line} fn {name}: {lines} lines"));
            }
        }
    }
    assert!(
        unexplained.is_empty(),
        "split these, or say above each why it is kept whole (a comment line with \"Kept whole:\"): {unexplained:#?}"
    );
}
