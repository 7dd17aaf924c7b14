//! Outputs of a command never replace its inputs.

use std::path::Path;

use anyhow::Result;

/// Refuses to run when an output (flag, path) would replace one of the command's inputs (the same
/// file, through any path).
pub fn refuse_overwriting_inputs(outputs: &[(&str, &Path)], inputs: &[&Path]) -> Result<()> {
    let resolved = |p: &Path| std::fs::canonicalize(p).ok();
    for (flag, output) in outputs {
        let Some(out) = resolved(output) else {
            continue; // does not exist yet: replaces nothing
        };
        if let Some(input) = inputs.iter().find(|i| resolved(i).as_ref() == Some(&out)) {
            anyhow::bail!(
                "{flag} {} is one of this command's inputs ({}); choose another output path",
                output.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// Refuses to run when two outputs (flag, path) name one file (through any spelling): the
/// second would replace the first.
pub fn refuse_shared_outputs(outputs: &[(&str, &Path)]) -> Result<()> {
    for (i, (flag, path)) in outputs.iter().enumerate() {
        if let Some((other, _)) = outputs[..i]
            .iter()
            .find(|(_, earlier)| contract::comparable(earlier) == contract::comparable(path))
        {
            anyhow::bail!(
                "{flag} {} is also {other}: two outputs cannot share a file",
                path.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_outputs_naming_one_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (glb, other) = (dir.path().join("p.glb"), dir.path().join("./p.glb"));
        let err = refuse_shared_outputs(&[("--out", &glb), ("--bvh", &other)])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("--bvh") && err.contains("is also --out"),
            "{err}"
        );
        assert!(
            refuse_shared_outputs(&[("--out", &glb), ("--bvh", &dir.path().join("p.bvh"))]).is_ok()
        );
    }

    #[test]
    fn an_output_that_is_an_input_is_refused_through_any_path() {
        let dir = tempfile::tempdir().unwrap();
        // An output that is an input is refused, through any path.
        let input = dir.path().join("in.glb");
        std::fs::write(&input, b"glb").unwrap();
        let same = dir.path().join(".").join("in.glb");
        let err = refuse_overwriting_inputs(&[("--out", &same)], &[&input])
            .unwrap_err()
            .to_string();
        assert!(err.contains("--out") && err.contains("in.glb"), "{err}");
        assert!(
            refuse_overwriting_inputs(&[("--out", &dir.path().join("new.glb"))], &[&input]).is_ok()
        );
    }
}
