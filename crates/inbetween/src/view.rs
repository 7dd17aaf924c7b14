//! `inbetween view FILE.glb`: serves the browser viewer (`viewer/`, three.js bundled by esbuild)
//! and one GLB on 127.0.0.1. The server answers only its own files (the built `viewer/dist`, listed
//! once at start), the GLB, its `.view.json` sidecar and a small `info.json`; nothing else on disk.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::SystemTime;

use anyhow::{bail, Context, Result};

#[derive(clap::Args)]
pub struct Args {
    /// The `.glb` to play: a `predict` output (its `.view.json` sidecar beside it adds the errors,
    /// the penetration and the proxies) or an `export-clip` output.
    pub file: PathBuf,
    /// Port on 127.0.0.1 (0: any free port; the URL is printed).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Do not open a browser; only print the URL.
    #[arg(long)]
    pub no_open: bool,
    /// A built viewer folder (default: `viewer/dist` of this checkout, built with npm when missing
    /// or older than its sources).
    #[arg(long)]
    pub viewer_dir: Option<PathBuf>,
}

/// The viewer's sources in this checkout.
fn viewer_root() -> PathBuf {
    crate::source_tree().join("viewer")
}

fn modified(path: &Path) -> Option<SystemTime> {
    fs::metadata(path).and_then(|m| m.modified()).ok()
}

/// Builds `viewer/dist` with npm when it is missing or older than a source file.
fn ensure_built(root: &Path) -> Result<PathBuf> {
    let dist = root.join("dist");
    let built = modified(&dist.join("viewer.js"));
    let mut sources = vec![root.join("build.mjs"), root.join("package-lock.json")];
    if let Ok(entries) = fs::read_dir(root.join("src")) {
        sources.extend(entries.flatten().map(|e| e.path()));
    }
    let newest = sources.iter().filter_map(|p| modified(p)).max();
    let stale = match (built, newest) {
        (Some(b), Some(n)) => n > b,
        (None, _) => true,
        _ => false,
    };
    if !stale {
        return Ok(dist);
    }
    eprintln!(
        "building the viewer in {} (npm ci, then esbuild; once)",
        root.display()
    );
    let npm = |args: &[&str]| -> Result<()> {
        let status = Command::new("npm")
            .args(args)
            .current_dir(root)
            .status()
            .with_context(|| {
                format!(
                    "the viewer is not built and npm could not be run; install Node.js with npm, \
                     or build it by hand: cd {} && npm ci && npm run build",
                    root.display()
                )
            })?;
        if !status.success() {
            bail!(
                "`npm {}` in {} failed ({status})",
                args.join(" "),
                root.display()
            );
        }
        Ok(())
    };
    if !root.join("node_modules/three").is_dir() {
        npm(&["ci", "--no-audit", "--no-fund"])?;
    }
    npm(&["run", "build", "--silent"])?;
    Ok(dist)
}

/// What the server answers.
pub struct Site {
    /// The built viewer's files (name, bytes), read once.
    assets: Vec<(String, Vec<u8>)>,
    /// The GLB (read at every request, so a new `predict` shows on reload).
    glb: PathBuf,
    /// Its sidecar.
    sidecar: PathBuf,
}

pub use pipeline::http::Reply;

fn content_type(name: &str) -> &'static str {
    match name.rsplit('.').next().unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" => "application/json",
        "glb" => "model/gltf-binary",
        _ => "text/plain; charset=utf-8",
    }
}

use pipeline::http::text;

impl Site {
    /// Reads the built viewer in `dist` (plain files directly inside it; `index.html` required).
    pub fn new(dist: &Path, glb: &Path) -> Result<Self> {
        let mut assets = Vec::new();
        for entry in fs::read_dir(dist)
            .with_context(|| format!("reading the built viewer {}", dist.display()))?
        {
            let entry = entry?;
            if !entry.file_type()?.is_file() {
                continue;
            }
            let name = entry.file_name().to_string_lossy().into_owned();
            let bytes = fs::read(entry.path())
                .with_context(|| format!("reading {}", entry.path().display()))?;
            assets.push((name, bytes));
        }
        if !assets.iter().any(|(n, _)| n == "index.html") {
            bail!(
                "{} holds no index.html: not a built viewer (build it with `npm ci && npm run build` in viewer/)",
                dist.display()
            );
        }
        assets.sort();
        Ok(Self {
            assets,
            glb: glb.to_path_buf(),
            sidecar: pipeline::view::sidecar_path(glb),
        })
    }

    fn name_of(path: &Path) -> String {
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string())
    }

    /// Answers one request (`url` as sent: path and optional query).
    pub fn answer(&self, method: &str, url: &str) -> Reply {
        if method != "GET" && method != "HEAD" {
            return text(405, format!("{method} is not served here"));
        }
        let path = url.split(['?', '#']).next().unwrap_or("");
        let name = match path {
            "/" => "index.html",
            p => p.strip_prefix('/').unwrap_or(p),
        };
        match name {
            "info.json" => {
                let info = serde_json::json!({
                    "name": Self::name_of(&self.glb),
                    "sidecar": self.sidecar.is_file(),
                    "sidecar_name": Self::name_of(&self.sidecar),
                });
                Reply {
                    status: 200,
                    content_type: "application/json",
                    body: info.to_string().into_bytes(),
                }
            }
            "clip.glb" => self.file(&self.glb, "model/gltf-binary"),
            "clip.view.json" => self.file(&self.sidecar, "application/json"),
            _ => match self.assets.iter().find(|(n, _)| n == name) {
                Some((n, bytes)) => Reply {
                    status: 200,
                    content_type: content_type(n),
                    body: bytes.clone(),
                },
                None => text(404, format!("{path} is not served here")),
            },
        }
    }

    fn file(&self, path: &Path, content_type: &'static str) -> Reply {
        if !path.exists() {
            return text(404, format!("{} does not exist", path.display()));
        }
        // A regular file only: a FIFO given as the GLB would block every client.
        match contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES) {
            Ok(body) => Reply {
                status: 200,
                content_type,
                body,
            },
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
                text(404, format!("{} does not exist", path.display()))
            }
            Err(err) => text(500, format!("reading {}: {err}", path.display())),
        }
    }
}

/// Whether a request's `Host` header names this viewer (`127.0.0.1`, `localhost` or `[::1]` on its
/// port): a page on another site that rebinds its DNS name to 127.0.0.1 sends its own name, and
/// gets nothing.
pub fn allowed_host(host: Option<&str>, port: u16) -> bool {
    let Some(host) = host else {
        return false;
    };
    ["127.0.0.1", "localhost", "[::1]"]
        .iter()
        .any(|name| host.eq_ignore_ascii_case(&format!("{name}:{port}")))
}

/// Runs `inbetween view`.
pub fn run(args: Args) -> Result<()> {
    let dist = match &args.viewer_dir {
        Some(dir) => dir.clone(),
        None => ensure_built(&viewer_root())?,
    };
    let site = Site::new(&dist, &args.file)?;
    if !args.file.is_file() {
        eprintln!(
            "note: {} does not exist (yet); the page says so until it does",
            args.file.display()
        );
    }
    let listener = std::net::TcpListener::bind(("127.0.0.1", args.port))
        .with_context(|| format!("listening on 127.0.0.1:{}", args.port))?;
    let port = listener
        .local_addr()
        .context("the server has no address")?
        .port();
    let url = format!("http://127.0.0.1:{port}/");
    println!(
        "viewer: {url} (playing {}; Ctrl-C to stop)",
        args.file.display()
    );
    std::io::stdout().flush()?;
    if !args.no_open {
        let opener = if cfg!(target_os = "macos") {
            "open"
        } else {
            "xdg-open"
        };
        if Command::new(opener).arg(&url).spawn().is_err() {
            eprintln!("note: could not start {opener}; open {url} in a browser");
        }
    }
    pipeline::http::serve(listener, move |request| {
        if allowed_host(request.host.as_deref(), port) {
            site.answer(&request.method, &request.url)
        } else {
            text(
                421,
                format!(
                    "this viewer answers requests to 127.0.0.1:{port} or localhost:{port} only, not to {}",
                    request.host.as_deref().unwrap_or("a request without Host")
                ),
            )
        }
    })
    .context("serving the viewer")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> (tempfile::TempDir, Site) {
        let dir = tempfile::tempdir().unwrap();
        let dist = dir.path().join("dist");
        fs::create_dir(&dist).unwrap();
        fs::write(dist.join("index.html"), "<html>viewer</html>").unwrap();
        fs::write(dist.join("viewer.js"), "1").unwrap();
        fs::create_dir(dist.join("sub")).unwrap();
        fs::write(dist.join("sub/secret.txt"), "no").unwrap();
        fs::write(dir.path().join("secret.txt"), "no").unwrap();
        fs::write(dir.path().join("a.glb"), b"glTF....").unwrap();
        let site = Site::new(&dist, &dir.path().join("a.glb")).unwrap();
        (dir, site)
    }

    #[test]
    fn serves_its_own_files_the_glb_and_nothing_else() {
        let (dir, site) = site();
        let index = site.answer("GET", "/");
        assert_eq!(
            (index.status, index.body.as_slice()),
            (200, &b"<html>viewer</html>"[..])
        );
        assert_eq!(index.content_type, "text/html; charset=utf-8");
        assert_eq!(site.answer("GET", "/viewer.js?v=2").status, 200);
        assert_eq!(site.answer("GET", "/clip.glb").body, b"glTF....");
        let info: serde_json::Value =
            serde_json::from_slice(&site.answer("GET", "/info.json").body).unwrap();
        assert_eq!(info["name"], "a.glb");
        assert_eq!(info["sidecar"], false);
        assert_eq!(site.answer("GET", "/clip.view.json").status, 404);
        fs::write(dir.path().join("a.view.json"), "{}").unwrap();
        assert_eq!(site.answer("GET", "/clip.view.json").body, b"{}");
        for path in [
            "/../secret.txt",
            "/sub/secret.txt",
            "/%2e%2e/secret.txt",
            "/a.glb",
            "//etc/passwd",
            "/sub",
            "",
        ] {
            assert_eq!(site.answer("GET", path).status, 404, "{path}");
        }
        assert_eq!(site.answer("POST", "/").status, 405);
        assert_eq!(site.answer("PUT", "/clip.glb").status, 405);
    }

    #[test]
    fn only_requests_to_the_viewers_own_host_are_answered_and_a_fifo_is_not_read() {
        assert!(allowed_host(Some("127.0.0.1:8080"), 8080));
        assert!(allowed_host(Some("LOCALHOST:8080"), 8080));
        assert!(allowed_host(Some("[::1]:8080"), 8080));
        for host in [
            Some("127.0.0.1:8081"),
            Some("evil.example:8080"),
            Some("127.0.0.1"),
            Some("127.0.0.1:8080.evil.example"),
            None,
        ] {
            assert!(!allowed_host(host, 8080), "{host:?}");
        }
        let (dir, site) = site();
        let fifo = dir.path().join("a.view.json");
        assert!(Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let reply = site.answer("GET", "/clip.view.json");
        assert_eq!(reply.status, 500);
        assert!(String::from_utf8_lossy(&reply.body).contains("not a regular file"));
    }

    #[test]
    fn a_folder_without_index_is_not_a_viewer() {
        let dir = tempfile::tempdir().unwrap();
        let err = Site::new(dir.path(), Path::new("a.glb")).err().unwrap();
        assert!(err.to_string().contains("no index.html"), "{err}");
    }
}
