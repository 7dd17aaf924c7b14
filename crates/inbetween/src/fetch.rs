//! `inbetween fetch-mocap`: downloads the public Bandai-Namco research motion sets (CC BY-NC 4.0)
//! from the dataset's GitHub repository into a folder laid out as the dataset specs expect
//! (`<out>/bandai1`, `<out>/bandai2`, gzip-compressed BVH and an `INDEX.tsv` each; `<out>/cmu`,
//! the embedded CMU takes), so that
//! `inbetween dataset --spec datasets/all.toml --mocap-root <out>` builds the all-sources dataset.
//!
//! Every file is checked against the committed SHA-256 list (`datasets/checksums/<set>.sha256`,
//! of the files as the repository serves them); a download cut off is resumed from where it
//! stopped (an HTTP range request on `<take>.bvh.partial`); a file is written, atomically, only once
//! its checksum matches. A failure names the file and its URL; the other files go on, and the
//! command fails at the end with the list.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use sha2::{Digest, Sha256};

/// Options of `inbetween fetch-mocap`.
#[derive(clap::Args)]
pub struct Args {
    /// Folder to fill (`<out>/bandai1`, `<out>/bandai2`, `<out>/cmu`); then build with
    /// `inbetween dataset --spec datasets/all.toml --mocap-root <out>`.
    #[arg(long, default_value = "data/mocap")]
    pub out: PathBuf,
    /// Sets to fetch: bandai1, bandai2 (default both).
    #[arg(long, value_delimiter = ',')]
    pub sets: Vec<String>,
    /// Base URL in place of each set's repository folder: files are fetched from
    /// `<base-url>/<set>/<take>.bvh` (a mirror, or a local server).
    #[arg(long)]
    pub base_url: Option<String>,
    /// A checksum list (`<sha256>  <take>.bvh` per line) in place of the committed one; needs a
    /// single set.
    #[arg(long)]
    pub list: Option<PathBuf>,
    /// At most this many takes per set (the first ones of the list): a quick try.
    #[arg(long)]
    pub max_takes: Option<usize>,
    /// Attempts per file (a cut-off transfer is resumed on the next one).
    #[arg(long, default_value_t = 3)]
    pub attempts: usize,
    /// Seconds a file's transfer may take once the server answers, and (up to 30) that the
    /// server may take to answer: a server that stalls or trickles is cut off, and the file
    /// resumed on the next attempt.
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub timeout: u64,
}

/// One public set: where its files are and their checksums.
struct Set {
    name: &'static str,
    /// Raw-file URL of the folder holding the set's `.bvh` files, pinned to a commit.
    url: &'static str,
    checksums: &'static str,
}

const REPOSITORY: &str =
    "https://raw.githubusercontent.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset";

const SETS: [Set; 2] = [
    Set {
        name: "bandai1",
        url: "3c23012e5022a736046171553a27a592735122c9/dataset/Bandai-Namco-Research-Motiondataset-1/data",
        checksums: include_str!("../../../datasets/checksums/bandai1.sha256"),
    },
    Set {
        name: "bandai2",
        url: "60c0ef1971398d0e62c036b7ebafa536b1152efe/dataset/Bandai-Namco-Research-Motiondataset-2/data/data",
        checksums: include_str!("../../../datasets/checksums/bandai2.sha256"),
    },
];

const LICENSE_NOTE: &str = "Bandai-Namco-Research-Motiondataset (https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset),\n\
fetched by `inbetween fetch-mocap` and stored gzip-compressed. License: Creative Commons\n\
Attribution-NonCommercial 4.0 International (CC BY-NC 4.0). Credit: Kobayashi, Liao, Inoue, Yojima,\n\
Takahashi, \"Motion Capture Dataset for Practical Use of AI-based Motion Editing and Stylization\",\n\
arXiv:2306.08861 (2023). Do not commit these files, or data made from them, to a repository.\n";

/// `(sha256, file name)` of each line of a checksum list.
fn parse_list(text: &str, origin: &str) -> Result<Vec<(String, String)>> {
    let mut entries = Vec::new();
    for (idx, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut fields = line.split_whitespace();
        match (fields.next(), fields.next(), fields.next()) {
            (Some(hash), Some(name), None)
                if hash.len() == 64
                    && hash.bytes().all(|b| b.is_ascii_hexdigit())
                    && name.ends_with(".bvh")
                    && !name.contains('/')
                    && !name.contains('\\')
                    && !name.starts_with('.') =>
            {
                entries.push((hash.to_ascii_lowercase(), name.to_string()))
            }
            _ => bail!(
                "{origin}:{}: expected '<sha256>  <take>.bvh', found '{line}'",
                idx + 1
            ),
        }
    }
    if entries.is_empty() {
        bail!("{origin}: no files listed");
    }
    Ok(entries)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What one attempt at a file ended with.
enum Attempt {
    /// The whole file is in the partial file.
    Complete,
    /// The transfer stopped early (resume on the next attempt).
    Cut(String),
}

/// The most bytes one take may have (the largest listed take is a few MB): a server sending more
/// is not sending a take of the list, and the download stops there instead of filling the disk.
const MAX_TAKE_BYTES: u64 = 64 << 20;

/// Appends the rest of `url` to `partial` (from its current length, by a range request).
fn download_rest(agent: &ureq::Agent, url: &str, partial: &Path) -> Result<Attempt> {
    let have = std::fs::metadata(partial).map(|m| m.len()).unwrap_or(0);
    let mut request = agent.get(url);
    if have > 0 {
        request = request.header("Range", format!("bytes={have}-"));
    }
    let response = match request.call() {
        Ok(response) => response,
        Err(err) => return Ok(Attempt::Cut(format!("request failed: {err}"))),
    };
    let status = response.status().as_u16();
    let append = match status {
        206 => true,
        200 => false,
        // The partial file already holds everything.
        416 if have > 0 => return Ok(Attempt::Complete),
        404 => bail!("not found (HTTP 404)"),
        other => bail!("HTTP {other}"),
    };
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(partial)
        .with_context(|| format!("opening {}", partial.display()))?;
    let mut reader = response.into_body().into_reader();
    let mut buffer = vec![0u8; 1 << 16];
    let mut total = if append { have } else { 0 };
    loop {
        match reader.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) => {
                total += n as u64;
                if total > MAX_TAKE_BYTES {
                    drop(file);
                    let _ = std::fs::remove_file(partial);
                    bail!(
                        "the server sent more than {} MiB for one take (no listed take is near \
                         that); stopped, and the partial file was removed",
                        MAX_TAKE_BYTES >> 20
                    );
                }
                file.write_all(&buffer[..n])
                    .with_context(|| format!("writing {}", partial.display()))?
            }
            Err(err) => {
                file.flush()?;
                return Ok(Attempt::Cut(format!("transfer cut off: {err}")));
            }
        }
    }
    file.flush()?;
    Ok(Attempt::Complete)
}

/// Whether a stored `.bvh.gz` decompresses to bytes with this checksum.
fn stored_matches(path: &Path, expected: &str) -> bool {
    let Ok(file) = std::fs::File::open(path) else {
        return false;
    };
    let mut bytes = Vec::new();
    if flate2::read::MultiGzDecoder::new(file)
        .take(MAX_TAKE_BYTES + 1)
        .read_to_end(&mut bytes)
        .is_err()
        || bytes.len() as u64 > MAX_TAKE_BYTES
    {
        return false;
    }
    hex(&Sha256::digest(&bytes)) == expected
}

/// Fetches one file into `dir` as `<take>.bvh.gz`; `Ok(false)` when it was already there.
fn fetch_file(
    agent: &ureq::Agent,
    url: &str,
    dir: &Path,
    name: &str,
    expected: &str,
    attempts: usize,
) -> Result<bool> {
    let target = dir.join(format!("{name}.gz"));
    if stored_matches(&target, expected) {
        return Ok(false);
    }
    let partial = dir.join(format!("{name}.partial"));
    let mut last_cut = String::new();
    for _ in 0..attempts.max(1) {
        match download_rest(agent, url, &partial)? {
            Attempt::Complete => {
                let bytes = std::fs::read(&partial)
                    .with_context(|| format!("reading {}", partial.display()))?;
                let got = hex(&Sha256::digest(&bytes));
                if got != expected {
                    let _ = std::fs::remove_file(&partial);
                    bail!(
                        "checksum mismatch: expected sha256 {expected}, the download has {got} ({} bytes); the partial file was removed",
                        bytes.len()
                    );
                }
                let mut encoder =
                    flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
                encoder.write_all(&bytes)?;
                makehuman::write_atomically(&target, &encoder.finish()?)?;
                let _ = std::fs::remove_file(&partial);
                return Ok(true);
            }
            Attempt::Cut(reason) => last_cut = reason,
        }
    }
    if partial.exists() {
        bail!(
            "incomplete after {attempts} attempt(s) ({last_cut}); run again to resume from {}",
            partial.display()
        )
    }
    bail!("failed after {attempts} attempt(s) ({last_cut}); run again to retry")
}

/// `take  content  style  id` of the takes present, from the file names
/// (`dataset-N_{content}_{style}_{id}`).
fn index_tsv(names: &[String]) -> String {
    let mut text = String::from("take\tcontent\tstyle\tid\n");
    for name in names {
        let take = name.trim_end_matches(".bvh");
        let parts: Vec<&str> = take.split('_').collect();
        let (content, style, id) = match parts.as_slice() {
            [_, content, style, id] => (*content, *style, *id),
            _ => ("", "", ""),
        };
        text.push_str(&format!("{take}\t{content}\t{style}\t{id}\n"));
    }
    text
}

/// Runs `inbetween fetch-mocap`.
pub fn run(args: Args) -> Result<()> {
    let chosen: Vec<&Set> = if args.sets.is_empty() {
        SETS.iter().collect()
    } else {
        args.sets
            .iter()
            .map(|name| {
                SETS.iter().find(|s| s.name == name).ok_or_else(|| {
                    anyhow::anyhow!("--sets: no set named '{name}' (bandai1, bandai2)")
                })
            })
            .collect::<Result<_>>()?
    };
    if let Some(base) = &args.base_url {
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            bail!("--base-url {base}: only http:// and https:// are fetched from (for files on disk, serve the folder or copy the takes)");
        }
    }
    if args.list.is_some() && chosen.len() != 1 {
        bail!("--list replaces one set's checksums: choose that set with --sets");
    }
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_connect(Some(Duration::from_secs(20)))
        .timeout_send_request(Some(Duration::from_secs(args.timeout.min(30))))
        .timeout_recv_response(Some(Duration::from_secs(args.timeout.min(30))))
        .timeout_recv_body(Some(Duration::from_secs(args.timeout)))
        .user_agent(concat!(
            "morphology-aware-inbetweening/",
            env!("CARGO_PKG_VERSION")
        ))
        .build()
        .into();
    let mut failures = Vec::new();
    let (mut fetched, mut present) = (0usize, 0usize);
    for set in chosen {
        let (text, origin) = match &args.list {
            Some(path) => (
                std::fs::read_to_string(path)
                    .with_context(|| format!("reading the checksum list {}", path.display()))?,
                path.display().to_string(),
            ),
            None => (
                set.checksums.to_string(),
                format!("datasets/checksums/{}.sha256", set.name),
            ),
        };
        let mut entries = parse_list(&text, &origin)?;
        if let Some(max) = args.max_takes {
            entries.truncate(max);
        }
        let base = match &args.base_url {
            Some(base) => format!("{}/{}", base.trim_end_matches('/'), set.name),
            None => format!("{REPOSITORY}/{}", set.url),
        };
        let dir = args.out.join(set.name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("creating the folder {}", dir.display()))?;
        let bar = ProgressBar::new(entries.len() as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>8} [{bar:30}] {pos}/{len} files ETA {eta} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_prefix(set.name);
        let mut stored = Vec::new();
        for (hash, name) in &entries {
            let url = format!("{base}/{name}");
            bar.set_message(name.clone());
            match fetch_file(&agent, &url, &dir, name, hash, args.attempts) {
                Ok(true) => {
                    fetched += 1;
                    stored.push(name.clone());
                }
                Ok(false) => {
                    present += 1;
                    stored.push(name.clone());
                }
                Err(err) => {
                    let line = format!("{} ({url}): {err:#}", dir.join(name).display());
                    bar.println(format!("error: {line}"));
                    failures.push(line);
                }
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        makehuman::write_atomically(&dir.join("INDEX.tsv"), index_tsv(&stored).as_bytes())?;
        makehuman::write_atomically(&dir.join("README.md"), LICENSE_NOTE.as_bytes())?;
    }
    // The all-sources spec also reads a `cmu` folder: the embedded CMU takes (the full CMU subset
    // is not published as BVH).
    let cmu = args.out.join("cmu");
    let embedded = Path::new("fixtures/mocap/cmu");
    if !cmu.exists() && embedded.is_dir() {
        for entry in std::fs::read_dir(embedded)? {
            let entry = entry?;
            let bytes = std::fs::read(entry.path())?;
            makehuman::write_atomically(&cmu.join(entry.file_name()), &bytes)?;
        }
        println!(
            "copied the embedded CMU takes (fixtures/mocap/cmu) to {}",
            cmu.display()
        );
    }
    println!(
        "{fetched} file(s) fetched, {present} already present and checked, {} failed, in {}",
        failures.len(),
        args.out.display()
    );
    if !failures.is_empty() {
        bail!(
            "{} file(s) could not be fetched:\n  {}",
            failures.len(),
            failures.join("\n  ")
        );
    }
    println!(
        "next: inbetween dataset --spec datasets/all.toml --mocap-root {}",
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_lists_parse_and_name_every_take_once() {
        for set in &SETS {
            let entries = parse_list(set.checksums, set.name).unwrap();
            let mut names: Vec<&String> = entries.iter().map(|e| &e.1).collect();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), entries.len(), "{}", set.name);
        }
        assert_eq!(parse_list(SETS[0].checksums, "b1").unwrap().len(), 157);
        assert_eq!(parse_list(SETS[1].checksums, "b2").unwrap().len(), 2670);
    }

    #[test]
    fn a_bad_list_line_is_named_and_paths_are_refused() {
        let good = format!("{}  a.bvh\n", "0".repeat(64));
        assert_eq!(parse_list(&good, "x").unwrap().len(), 1);
        for bad in [
            "abc  a.bvh".to_string(),
            format!("{}  ../a.bvh", "0".repeat(64)),
            format!("{}  a.txt", "0".repeat(64)),
        ] {
            let err = parse_list(&bad, "list.sha256").unwrap_err().to_string();
            assert!(err.contains("list.sha256:1"), "{err}");
        }
    }

    #[test]
    fn the_index_reads_content_and_style_from_the_name() {
        let text = index_tsv(&["dataset-1_walk-back_not-confident_002.bvh".into()]);
        assert_eq!(
            text,
            "take\tcontent\tstyle\tid\ndataset-1_walk-back_not-confident_002\twalk-back\tnot-confident\t002\n"
        );
    }
}
