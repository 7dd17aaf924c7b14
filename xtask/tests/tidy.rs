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
