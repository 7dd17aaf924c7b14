//! `inbetween fetch-mocap` against a local HTTP server on 127.0.0.1 that serves four files: one
//! whole, one corrupted (a checksum error naming the file), one cut off mid-transfer (resumed by a
//! range request), one missing (a clear error). The first test serves embedded CMU takes under a
//! checksum list it writes; the second, ignored without `../shared`, serves the first Bandai-Namco
//! takes from `../shared/mocap/bandai1` under the committed list.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};

use sha2::{Digest, Sha256};

/// `(path, range header)` of every request the server answered.
type RequestLog = Arc<Mutex<Vec<(String, Option<String>)>>>;

#[derive(Clone, Copy, PartialEq)]
enum Behaviour {
    Whole,
    Corrupted,
    CutOnce,
    Missing,
    /// Headers promising the file, then nothing.
    Stall,
    /// Headers promising 3 GB, then bytes without end.
    Endless,
}

/// Serves `/<set>/<name>` from `files` until the test ends; returns its base URL and the log of
/// `(path, range header)` of every request.
fn serve(files: BTreeMap<String, (Vec<u8>, Behaviour)>) -> (String, RequestLog) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let log = Arc::new(Mutex::new(Vec::new()));
    let requests = log.clone();
    std::thread::spawn(move || {
        let mut cut_done = std::collections::BTreeSet::new();
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut request_line = String::new();
            if reader.read_line(&mut request_line).is_err() {
                continue;
            }
            let path = request_line
                .split_whitespace()
                .nth(1)
                .unwrap_or("/")
                .to_string();
            let mut range = None;
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                    break;
                }
                if let Some(value) = line.to_ascii_lowercase().strip_prefix("range:") {
                    range = Some(value.trim().to_string());
                }
            }
            requests.lock().unwrap().push((path.clone(), range.clone()));
            let name = path.rsplit('/').next().unwrap_or("").to_string();
            let Some((bytes, behaviour)) = files.get(&name) else {
                let _ = stream.write_all(
                    b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                );
                continue;
            };
            if *behaviour == Behaviour::Missing {
                let _ = stream.write_all(
                    b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                );
                continue;
            }
            let mut body = bytes.clone();
            if *behaviour == Behaviour::Corrupted {
                let middle = body.len() / 2;
                body[middle] ^= 0x20;
            }
            let from: usize = range
                .as_deref()
                .and_then(|r| r.strip_prefix("bytes="))
                .and_then(|r| r.trim_end_matches('-').parse().ok())
                .unwrap_or(0);
            let rest = &body[from.min(body.len())..];
            let head = if from > 0 {
                format!(
                    "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {from}-{}/{}\r\nConnection: close\r\n\r\n",
                    rest.len(),
                    body.len() - 1,
                    body.len()
                )
            } else {
                format!(
                    "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                    rest.len()
                )
            };
            if *behaviour == Behaviour::Stall {
                let _ = stream.write_all(head.as_bytes());
                let _ = stream.flush();
                std::thread::spawn(move || {
                    std::thread::sleep(std::time::Duration::from_secs(60));
                    drop(stream);
                });
                continue;
            }
            if *behaviour == Behaviour::Endless {
                std::thread::spawn(move || {
                    let _ = stream.write_all(
                        b"HTTP/1.1 200 OK\r\nContent-Length: 3000000000\r\nConnection: close\r\n\r\n",
                    );
                    let chunk = vec![b'x'; 1 << 16];
                    while stream.write_all(&chunk).is_ok() {}
                });
                continue;
            }
            let _ = stream.write_all(head.as_bytes());
            if *behaviour == Behaviour::CutOnce && from == 0 && cut_done.insert(name.clone()) {
                // Promise the whole file, send a third of it, hang up.
                let _ = stream.write_all(&rest[..rest.len() / 3]);
                let _ = stream.flush();
                let _ = stream.shutdown(std::net::Shutdown::Both);
                continue;
            }
            let _ = stream.write_all(rest);
        }
    });
    (base, log)
}

fn gunzip(path: &Path) -> Vec<u8> {
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(path).unwrap())
        .read_to_end(&mut bytes)
        .unwrap();
    bytes
}

/// Writes a checksum list (`<sha256>  <name>` per line) of these files.
fn write_list(list: &Path, names: &[String], bytes: &[Vec<u8>]) {
    let text: String = names
        .iter()
        .zip(bytes)
        .map(|(n, b)| {
            let hash: String = Sha256::digest(b)
                .iter()
                .map(|x| format!("{x:02x}"))
                .collect();
            format!("{hash}  {n}\n")
        })
        .collect();
    std::fs::write(list, text).unwrap();
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs fetch-mocap on four files (whole, corrupted, cut, missing) and checks what it did.
fn check_four(names: [String; 4], bytes: [Vec<u8>; 4], list: Option<&Path>) {
    let behaviours = [
        Behaviour::Whole,
        Behaviour::Corrupted,
        Behaviour::CutOnce,
        Behaviour::Missing,
    ];
    let files: BTreeMap<String, (Vec<u8>, Behaviour)> = names
        .iter()
        .cloned()
        .zip(bytes.iter().cloned().zip(behaviours))
        .collect();
    let (base, log) = serve(files);
    let out = tempfile::tempdir().unwrap();
    let mut args = vec![
        "fetch-mocap".to_string(),
        "--out".into(),
        out.path().display().to_string(),
        "--sets".into(),
        "bandai1".into(),
        "--base-url".into(),
        base,
        "--max-takes".into(),
        "4".into(),
    ];
    if let Some(list) = list {
        args.extend(["--list".to_string(), list.display().to_string()]);
    }
    let output = Command::new(env!("CARGO_BIN_EXE_inbetween"))
        .args(&args)
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(!output.status.success(), "{stdout}\n{stderr}");
    let dir = out.path().join("bandai1");
    // Whole and cut-then-resumed: stored compressed, byte for byte.
    for k in [0, 2] {
        assert_eq!(
            gunzip(&dir.join(format!("{}.gz", names[k]))),
            bytes[k],
            "{}",
            names[k]
        );
    }
    let requests = log.lock().unwrap().clone();
    assert!(
        requests.iter().any(|(p, r)| p.ends_with(&names[2])
            && r.as_deref().is_some_and(|r| r.starts_with("bytes="))),
        "no range request for the cut file: {requests:?}"
    );
    // Corrupted: named, with the checksum problem; nothing kept.
    assert!(
        stderr.contains(&names[1]) && stderr.contains("checksum mismatch"),
        "{stderr}"
    );
    assert!(!dir.join(format!("{}.gz", names[1])).exists());
    assert!(!dir.join(format!("{}.partial", names[1])).exists());
    // Missing: named, not found.
    assert!(
        stderr.contains(&names[3]) && stderr.contains("404"),
        "{stderr}"
    );
    assert!(!dir.join(format!("{}.gz", names[3])).exists());
    assert!(stdout.contains("2 file(s) fetched"), "{stdout}");
    let index = std::fs::read_to_string(dir.join("INDEX.tsv")).unwrap();
    assert_eq!(index.lines().count(), 1 + 2, "{index}");
    // A second run checks what is there instead of fetching it again.
    let again = Command::new(env!("CARGO_BIN_EXE_inbetween"))
        .args(&args)
        .current_dir(root())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&again.stdout);
    assert!(stdout.contains("2 already present"), "{stdout}");
}

#[test]
fn fetch_checks_resumes_and_names_bad_files_on_a_local_server() {
    let dir = root().join("fixtures/mocap/cmu");
    let takes = ["002_01", "002_02", "005_01", "006_01"];
    let names: [String; 4] = takes.map(|t| format!("{t}.bvh"));
    let bytes: [Vec<u8>; 4] = takes.map(|t| gunzip(&dir.join(format!("{t}.bvh.gz"))));
    let scratch = tempfile::tempdir().unwrap();
    let list = scratch.path().join("list.sha256");
    write_list(&list, &names, &bytes);
    check_four(names, bytes, Some(&list));
}

#[test]
#[ignore = "needs ../shared/mocap/bandai1 (CC BY-NC files, never committed); .ci/run runs it with --ignored"]
fn fetch_with_the_committed_checksums_on_files_from_shared() {
    let dir = root().join("../shared/mocap/bandai1");
    let list = std::fs::read_to_string(root().join("datasets/checksums/bandai1.sha256")).unwrap();
    let first: Vec<String> = list
        .lines()
        .take(4)
        .map(|l| l.split_whitespace().nth(1).unwrap().to_string())
        .collect();
    let names: [String; 4] = [0, 1, 2, 3].map(|k| first[k].clone());
    let bytes: [Vec<u8>; 4] = [0, 1, 2, 3].map(|k| gunzip(&dir.join(format!("{}.gz", first[k]))));
    check_four(names, bytes, None);
}

#[test]
fn a_stalled_or_endless_server_is_cut_off_naming_the_file_and_leaving_nothing() {
    let dir = root().join("fixtures/mocap/cmu");
    let takes = ["002_01", "002_02"];
    let names: Vec<String> = takes.iter().map(|t| format!("{t}.bvh")).collect();
    let bytes: Vec<Vec<u8>> = takes
        .iter()
        .map(|t| gunzip(&dir.join(format!("{t}.bvh.gz"))))
        .collect();
    let files: BTreeMap<String, (Vec<u8>, Behaviour)> = [
        (names[0].clone(), (bytes[0].clone(), Behaviour::Stall)),
        (names[1].clone(), (bytes[1].clone(), Behaviour::Endless)),
    ]
    .into_iter()
    .collect();
    let (base, _) = serve(files);
    let scratch = tempfile::tempdir().unwrap();
    let list = scratch.path().join("list.sha256");
    write_list(&list, &names, &bytes);
    let out = scratch.path().join("out");
    let started = std::time::Instant::now();
    let output = Command::new(env!("CARGO_BIN_EXE_inbetween"))
        .args(["fetch-mocap", "--out"])
        .arg(&out)
        .args([
            "--sets",
            "bandai1",
            "--base-url",
            &base,
            "--attempts",
            "1",
            "--timeout",
            "2",
            "--list",
        ])
        .arg(&list)
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        started.elapsed().as_secs() < 50,
        "took {:?}",
        started.elapsed()
    );
    let set = out.join("bandai1");
    // The stalled file: cut off after the timeout, named, resumable.
    assert!(
        stderr.contains(&names[0]) && stderr.contains("incomplete after 1 attempt"),
        "{stderr}"
    );
    // The endless one: stopped at the bound, named, nothing left of it.
    assert!(
        stderr.contains(&names[1]) && stderr.contains("more than 64 MiB"),
        "{stderr}"
    );
    assert!(!set.join(format!("{}.partial", names[1])).exists());
    let leftovers: Vec<String> = std::fs::read_dir(&set)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp") || n.ends_with(".gz"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn a_base_url_that_is_not_http_is_refused_before_any_request() {
    let out = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_inbetween"))
        .args(["fetch-mocap", "--out"])
        .arg(out.path())
        .args(["--base-url", "file:///etc"])
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(stderr.contains("only http:// and https://"), "{stderr}");
    assert_eq!(std::fs::read_dir(out.path()).unwrap().count(), 0);
}
