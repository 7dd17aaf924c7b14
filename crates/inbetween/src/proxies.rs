//! `inbetween proxies FILE.glb`: the proxy cylinders of any skinned glTF character.

use std::path::PathBuf;

use anyhow::{Context, Result};

#[derive(clap::Args)]
pub struct Args {
    /// Skinned glTF characters (`.glb` or `.gltf`).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Which skin to use when the file has several.
    #[arg(long)]
    skin: Option<usize>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Draw the paper's Figure 2 (mesh, skeleton and cylinders; front and side) to this PNG
    /// (one file only; use --png-dir for several).
    #[arg(long)]
    png: Option<PathBuf>,
    /// Draw Figure 2 for every file into DIR/<character>_figure2.png.
    #[arg(long)]
    png_dir: Option<PathBuf>,
    /// Print one Markdown table of radii (max / p95, metres) with a column per file.
    #[arg(long)]
    markdown: bool,
    /// Also write that table (and links to the --png-dir figures) into this Markdown file's
    /// `proxies` section (e.g. docs/RESULTS.md).
    #[arg(long)]
    results: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    if args.png.is_some() && args.files.len() > 1 {
        anyhow::bail!("--png takes one input file; use --png-dir DIR for several");
    }
    // No output may replace an input: Figure 2 PNGs and the results file against the GLBs.
    let inputs: Vec<&std::path::Path> = args.files.iter().map(PathBuf::as_path).collect();
    let mut outputs: Vec<(&str, &std::path::Path)> = Vec::new();
    outputs.extend(args.png.as_deref().map(|p| ("--png", p)));
    outputs.extend(args.results.as_deref().map(|p| ("--results", p)));
    crate::outputs::refuse_overwriting_inputs(&outputs, &inputs)?;
    let config = rig_proxy::LoadConfig { skin: args.skin };
    let mut all = Vec::new();
    for file in &args.files {
        let (character, report) = rig_proxy::load_character(file, &config)?;
        if report.weights_normalised > 0 {
            eprintln!(
                "note: {}: {} vertices had weights not summing to 1 and were normalised",
                file.display(),
                report.weights_normalised
            );
        }
        for note in &report.notes {
            eprintln!("note: {}: {note}", file.display());
        }
        let morphology = rig_proxy::fit_proxies(&character);
        if !args.markdown {
            print_one(&args, file, &character, &morphology)?;
        }
        let png = args.png.clone().or_else(|| {
            args.png_dir
                .as_ref()
                .map(|dir| dir.join(format!("{}_figure2.png", character.name)))
        });
        if let Some(png) = png {
            crate::outputs::refuse_overwriting_inputs(&[("--png-dir", &png)], &inputs)?;
            pictures::figure2(&character, &morphology, 700)
                .write_png(&png)
                .with_context(|| format!("drawing {}", png.display()))?;
            eprintln!("wrote {}", png.display());
        }
        all.push(morphology);
    }
    let table = markdown_table(&all);
    if args.markdown {
        print!("{table}");
    }
    if let Some(results) = &args.results {
        let files: Vec<String> = args.files.iter().map(|f| f.display().to_string()).collect();
        let mut body = format!(
            "## Proxy cylinders of the characters\n\nRadius per bone in metres, max (the paper's definition) / \
             robust p95. Made by:\n\n```sh\ncargo inbetween proxies {} --markdown{} --results {}\n```\n\n{table}",
            files.join(" "),
            args.png_dir.as_ref().map(|d| format!(" --png-dir {}", d.display())).unwrap_or_default(),
            results.display()
        );
        if let Some(dir) = &args.png_dir {
            body.push_str(
                "\nFigure 2 for each character (mesh; skeleton and cylinders; front and side):\n\n",
            );
            let base = results.parent().unwrap_or(std::path::Path::new("."));
            for m in &all {
                let png = dir.join(format!("{}_figure2.png", m.character));
                let relative = png
                    .strip_prefix(base)
                    .map(|p| p.to_path_buf())
                    .unwrap_or(png.clone());
                body.push_str(&format!(
                    "- {}: ![{} figure 2]({})\n",
                    m.character,
                    m.character,
                    relative.display()
                ));
            }
        }
        if crate::results::update_section(results, "proxies", &body)? {
            eprintln!("updated {}", results.display());
        }
    }
    Ok(())
}

fn markdown_table(all: &[rig_proxy::Morphology]) -> String {
    let mut out = String::new();
    let header: Vec<String> = all.iter().map(|m| m.character.clone()).collect();
    out.push_str(&format!("| joint | {} |\n", header.join(" | ")));
    out.push_str(&format!("|---|{}\n", "---:|".repeat(all.len())));
    for (joint_idx, proxy) in all[0].joints.iter().enumerate() {
        let cells: Vec<String> = all
            .iter()
            .map(|m| {
                m.joints
                    .get(joint_idx)
                    .map(|p| format!("{:.3} / {:.3}", p.radius_m, p.radius_p95_m))
                    .unwrap_or_default()
            })
            .collect();
        out.push_str(&format!("| {} | {} |\n", proxy.name, cells.join(" | ")));
    }
    let lengths: Vec<String> = all
        .iter()
        .map(|m| format!("{:.3}", m.joints.iter().map(|p| p.length_m).sum::<f32>()))
        .collect();
    out.push_str(&format!(
        "| *sum of bone lengths (m)* | {} |\n",
        lengths.join(" | ")
    ));
    out
}

fn print_one(
    args: &Args,
    file: &std::path::Path,
    character: &makehuman::Character,
    morphology: &rig_proxy::Morphology,
) -> Result<()> {
    if args.json {
        let joints: Vec<serde_json::Value> = morphology
            .joints
            .iter()
            .map(|p| {
                serde_json::json!({
                    "name": p.name, "parent": p.parent, "depth": p.depth, "length_m": p.length_m,
                    "radius_m": p.radius_m, "radius_p95_m": p.radius_p95_m, "vertices": p.vertices,
                    "no_vertices": p.no_vertices,
                })
            })
            .collect();
        let out = serde_json::json!({"character": morphology.character, "joints": joints});
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{}: {} joints, {} vertices",
            file.display(),
            character.skeleton.len(),
            character.mesh.positions.len()
        );
        println!(
            "{:<16} {:<16} {:>5} {:>9} {:>9} {:>12} {:>8}",
            "joint", "parent", "depth", "length_m", "radius_m", "radius_p95_m", "vertices"
        );
        for p in &morphology.joints {
            println!(
                "{:<16} {:<16} {:>5} {:>9.4} {:>9.4} {:>12.4} {:>8}{}",
                p.name,
                p.parent.as_deref().unwrap_or("-"),
                p.depth,
                p.length_m,
                p.radius_m,
                p.radius_p95_m,
                p.vertices,
                if p.no_vertices {
                    "  (no vertices: radius 0)"
                } else {
                    ""
                }
            );
        }
    }
    Ok(())
}
