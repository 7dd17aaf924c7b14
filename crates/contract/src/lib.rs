//! What every crate agrees on, in one place: the 40-frame window and its masked gap, the Euler
//! convention of every stored angle, atomic file writes, and the seeded generator (SplitMix64).
//!
//! **Invariant:** depends on glam and thiserror only; every other crate of the workspace may
//! depend on it.

use std::path::{Path, PathBuf};

use glam::{EulerRot, Quat};

/// Frames per window.
pub const WINDOW: usize = 40;
/// The last observed frame before the gap.
pub const LAST_OBSERVED: usize = 9;
/// The first masked frame.
pub const FIRST_MASKED: usize = 10;
/// One past the last masked frame, and the first observed frame after the gap: frames
/// `FIRST_MASKED..END_MASKED` (20 frames) are masked.
pub const END_MASKED: usize = 30;
/// Frames per second of every window: clips are resampled to it before windows are cut.
pub const WINDOW_FPS: f32 = 30.0;
/// A frame counts as penetrating when the deepest limb-body penetration beyond the rest pose
/// exceeds this (metres): the evaluation's penetration share and the viewer's red frames.
pub const PENETRATION_THRESHOLD_M: f32 = 1e-3;

/// Whether frame `frame_idx` of a window is masked (hidden from the model).
pub fn is_masked(frame_idx: usize) -> bool {
    (FIRST_MASKED..END_MASKED).contains(&frame_idx)
}

/// The masked frames of a window.
pub fn masked_frames() -> std::ops::Range<usize> {
    FIRST_MASKED..END_MASKED
}

/// The cubic Hermite basis `[h00, h10, h01, h11]` at `t`: the curve through `p0` (t = 0) and `p1`
/// (t = 1) with tangents `m0`, `m1` is `h00 p0 + h10 m0 + h01 p1 + h11 m1`. The cubic base of the
/// model and eval's cubic baseline both use it.
pub fn hermite_basis(t: f32) -> [f32; 4] {
    let (t2, t3) = (t * t, t * t * t);
    [
        2.0 * t3 - 3.0 * t2 + 1.0,
        t3 - 2.0 * t2 + t,
        -2.0 * t3 + 3.0 * t2,
        t3 - t2,
    ]
}

/// The Euler convention of every stored angle triple `e`: `q = Ry(e[0]) * Rx(e[1]) * Rz(e[2])`.
pub const EULER: EulerRot = EulerRot::YXZ;

/// The rotation of an angle triple in [`EULER`] order (radians).
pub fn euler_to_quat(e: &[f32]) -> Quat {
    Quat::from_euler(EULER, e[0], e[1], e[2])
}

/// The angle triple of a rotation in [`EULER`] order (radians; glam's principal branch).
pub fn quat_to_euler(q: Quat) -> [f32; 3] {
    let (a, b, c) = q.to_euler(EULER);
    [a, b, c]
}

/// The topology of a skeleton, the one skeleton type of the measures: each joint's parent (parents
/// before children, one root) and its depth (edges from the root). Characters
/// (`makehuman::Skeleton::topology`) and datasets (`eval::topology_of`) both give one.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topology {
    /// Parent of each joint (`None` for the root).
    pub parents: Vec<Option<usize>>,
    /// Edges from the root.
    pub depths: Vec<usize>,
}

impl Topology {
    /// The topology of a parents list; a parent that does not come before its child counts as
    /// none (depth 0).
    pub fn from_parents(parents: &[Option<usize>]) -> Topology {
        let mut depths = vec![0usize; parents.len()];
        for (j, parent) in parents.iter().enumerate() {
            if let Some(p) = parent.filter(|&p| p < j) {
                depths[j] = depths[p] + 1;
            }
        }
        Topology {
            parents: parents.to_vec(),
            depths,
        }
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    /// Whether there are no joints.
    pub fn is_empty(&self) -> bool {
        self.parents.is_empty()
    }
}

/// Forward kinematics, the one implementation every crate uses: world rotations and positions of
/// one frame of a skeleton given as `parents` (parents before children, one root), each joint's
/// rest offset from its parent in the parent's frame (`offset(j)`; identity rest orientations),
/// its local rotation (`local(j)`) and the root's position.
pub fn forward_kinematics(
    parents: &[Option<usize>],
    offset: impl Fn(usize) -> glam::Vec3,
    local: impl Fn(usize) -> Quat,
    root_position: glam::Vec3,
) -> (Vec<Quat>, Vec<glam::Vec3>) {
    let n = parents.len();
    let mut rotations = vec![Quat::IDENTITY; n];
    let mut positions = vec![glam::Vec3::ZERO; n];
    for (j, parent) in parents.iter().enumerate() {
        match *parent {
            Some(p) => {
                rotations[j] = rotations[p] * local(j);
                positions[j] = positions[p] + rotations[p] * offset(j);
            }
            None => {
                rotations[j] = local(j);
                positions[j] = root_position;
            }
        }
    }
    (rotations, positions)
}

/// A file that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct WriteError {
    /// The file.
    pub path: PathBuf,
    /// Why.
    #[source]
    pub source: std::io::Error,
}

/// Writes a file atomically: a temporary file in the same folder (created if needed), then a
/// rename, so a reader sees the old file or the new one, never a part; on failure the temporary
/// file is removed and the old file is untouched.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let temp = write_temporary(path, bytes)?;
    replace_with(path, &temp)
}

/// Writes several files as one set: every file to a temporary beside its target first, then,
/// under an advisory lock beside the first target, every rename. A failure before the renames
/// (a target that is a folder or a device, a full disk) leaves every old file as it was and no
/// temporary behind; two processes writing the same set at once each replace the whole set, so
/// the files never come from two runs. Two entries naming one file (through any path) are refused.
pub fn write_set_atomically(files: &[(&Path, &[u8])]) -> Result<(), WriteError> {
    let mut seen: Vec<(PathBuf, &Path)> = Vec::new();
    for (path, _) in files {
        let key = comparable(path);
        if let Some((_, first)) = seen.iter().find(|(k, _)| *k == key) {
            return Err(WriteError {
                path: path.to_path_buf(),
                source: std::io::Error::other(format!(
                    "it is also {} of the same outputs: two outputs cannot share a file",
                    first.display()
                )),
            });
        }
        seen.push((key, path));
    }
    let mut temps: Vec<PathBuf> = Vec::with_capacity(files.len());
    for (path, bytes) in files {
        match write_temporary(path, bytes) {
            Ok(temp) => temps.push(temp),
            Err(err) => {
                for temp in &temps {
                    let _ = std::fs::remove_file(temp);
                }
                return Err(err);
            }
        }
    }
    let _lock = match files.first() {
        Some((first, _)) => lock_beside(first).inspect_err(|_| {
            for temp in &temps {
                let _ = std::fs::remove_file(temp);
            }
        })?,
        None => return Ok(()),
    };
    for (index, ((path, _), temp)) in files.iter().zip(&temps).enumerate() {
        if let Err(err) = replace_with(path, temp) {
            for temp in &temps[index + 1..] {
                let _ = std::fs::remove_file(temp);
            }
            return Err(err);
        }
    }
    Ok(())
}

/// A path's folder made absolute (links resolved) with its file name: two spellings of one output
/// compare equal, whether or not the file exists yet.
pub fn comparable(path: &Path) -> PathBuf {
    let dir = folder_of(path);
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    dir.join(path.file_name().unwrap_or_default())
}

fn folder_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// An exclusive advisory lock on `.NAME.lock` beside `path`, held until the file is dropped.
fn lock_beside(path: &Path) -> Result<std::fs::File, WriteError> {
    let lock_err = |source| WriteError {
        path: path.to_path_buf(),
        source,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let lock_path = folder_of(path).join(format!(".{name}.lock"));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(lock_err)?;
    file.lock().map_err(lock_err)?;
    Ok(file)
}

/// Checks that `path` may be replaced and writes `bytes` to a fresh temporary file beside it
/// (the folder created if needed); returns the temporary's path. On failure nothing is left.
fn write_temporary(path: &Path, bytes: &[u8]) -> Result<PathBuf, WriteError> {
    static TEMP_COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let write_err = |source| WriteError {
        path: path.to_path_buf(),
        source,
    };
    let dir = folder_of(path);
    std::fs::create_dir_all(dir).map_err(write_err)?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // Only a regular file (or a link, which the rename replaces, not its target) is replaced: a
    // device node, FIFO, socket or folder named as an output is refused, never swapped for a file.
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        let kind = meta.file_type();
        if !(kind.is_file() || kind.is_symlink()) {
            return Err(write_err(std::io::Error::other(
                "it exists and is not a regular file (a folder, device, FIFO or socket); not replaced",
            )));
        }
    }
    let temp = dir.join(format!(
        ".{file_name}.{}.{}.tmp",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    if let Err(err) = std::fs::write(&temp, bytes) {
        let _ = std::fs::remove_file(&temp);
        return Err(write_err(err));
    }
    Ok(temp)
}

/// Renames the temporary `temp` over `path` (removing the temporary if that fails).
fn replace_with(path: &Path, temp: &Path) -> Result<(), WriteError> {
    std::fs::rename(temp, path).map_err(|err| {
        let _ = std::fs::remove_file(temp);
        WriteError {
            path: path.to_path_buf(),
            source: err,
        }
    })
}

/// Reads a whole input file, which must be a regular file (a link to one is followed) of at most
/// `max_bytes`: a FIFO, a device (`/dev/zero`), a socket or a folder is refused at once instead of
/// blocking or filling memory. The FIFO is opened without blocking, then checked, so a named pipe
/// with no writer cannot hang the reader.
pub fn read_regular_file(path: &Path, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // O_NONBLOCK: opening a FIFO returns at once; a regular file ignores the flag.
        options.custom_flags(0o4000);
    }
    let file = options.open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(std::io::Error::other(
            "not a regular file (a folder, FIFO, device or socket); give a file",
        ));
    }
    if meta.len() > max_bytes {
        return Err(std::io::Error::other(format!(
            "{} bytes, more than the {} MiB an input may have",
            meta.len(),
            max_bytes >> 20
        )));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(std::io::Error::other(format!(
            "grew past the {} MiB an input may have while being read",
            max_bytes >> 20
        )));
    }
    Ok(bytes)
}

/// A binary glTF (GLB) container of a JSON chunk and a binary chunk: the JSON padded with spaces
/// and the binary with zeros to 4-byte boundaries, as the glTF 2.0 specification requires.
pub fn glb_container(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let json_len = json.len().next_multiple_of(4);
    let bin_len = bin.len().next_multiple_of(4);
    let total = 12 + 8 + json_len + 8 + bin_len;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_len as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(json);
    out.resize(20 + json_len, b' ');
    out.extend_from_slice(&(bin_len as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out.resize(total, 0);
    out
}

/// Limits on what the readers accept, checked before anything is allocated for it: a file past one
/// is refused with its name and the limit, never read into memory it cannot hold.
pub mod limits {
    /// Frames in one motion file (about 9 hours at 30 fps, 2.3 hours at 120 fps).
    pub const MAX_FRAMES: usize = 1_000_000;
    /// Joints in one skeleton (BVH hierarchy or glTF skin).
    pub const MAX_JOINTS: usize = 4096;
    /// Frame rates a motion file may state, frames per second.
    pub const FPS_RANGE: std::ops::RangeInclusive<f64> = 1.0..=1000.0;
    /// Seconds of motion in one file (10 hours): a take is resampled to 30 fps, so this bounds
    /// the frames any rate can produce.
    pub const MAX_DURATION_S: f64 = 36_000.0;
    /// Bytes of one external glTF buffer file.
    pub const MAX_BUFFER_BYTES: u64 = 1 << 30;
    /// Bytes a compressed file may inflate to.
    pub const MAX_DECOMPRESSED_BYTES: u64 = 512 << 20;
    /// Bytes of one input file read whole (a motion file, a character, a mapping).
    pub const MAX_INPUT_BYTES: u64 = 1 << 30;
    /// Largest magnitude of a coordinate or an angle in a motion file (in the file's units; a
    /// kilometre in centimetres is 1e5).
    pub const MAX_ABS_VALUE: f64 = 1e6;
}

/// SplitMix64's increment (the golden ratio in 64 bits).
pub const SPLITMIX_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function of a state.
#[inline]
pub fn splitmix_mix(state: u64) -> u64 {
    let mut z = state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64: advances `state` and returns the next draw. A small fixed generator, so that splits
/// and initialisations never depend on a library's version.
#[inline]
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(SPLITMIX_GAMMA);
    splitmix_mix(*state)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_topology_counts_depths_from_the_root() {
        let t = super::Topology::from_parents(&[None, Some(0), Some(1), Some(0), Some(3)]);
        assert_eq!(t.depths, vec![0, 1, 2, 1, 2]);
        assert_eq!(t.len(), 5);
    }

    #[test]
    fn a_glb_container_pads_both_chunks_and_states_the_lengths() {
        let out = super::glb_container(b"{}", &[1, 2, 3, 4, 5]);
        assert_eq!(&out[0..4], b"glTF");
        assert_eq!(
            u32::from_le_bytes(out[8..12].try_into().unwrap()) as usize,
            out.len()
        );
        assert_eq!(out.len(), 12 + 8 + 4 + 8 + 8);
        assert_eq!(&out[12..24], b"\x04\0\0\0JSON{}  ");
        assert_eq!(&out[24..32], b"\x08\0\0\0BIN\0");
        assert_eq!(&out[32..], &[1, 2, 3, 4, 5, 0, 0, 0]);
    }

    use super::*;

    #[test]
    fn the_gap_is_twenty_frames_between_the_observed_quarters() {
        assert_eq!(masked_frames().len(), 20);
        assert!(!is_masked(LAST_OBSERVED) && is_masked(FIRST_MASKED));
        assert!(is_masked(END_MASKED - 1) && !is_masked(END_MASKED));
        assert_eq!(WINDOW - END_MASKED, LAST_OBSERVED + 1);
    }

    #[test]
    fn the_hermite_basis_interpolates_its_ends_and_tangents() {
        assert_eq!(hermite_basis(0.0), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(hermite_basis(1.0), [0.0, 0.0, 1.0, 0.0]);
        // A straight line p(t) = 2 + 3t: p0 = 2, p1 = 5, tangents 3.
        let h = hermite_basis(0.25);
        let p = h[0] * 2.0 + h[1] * 3.0 + h[2] * 5.0 + h[3] * 3.0;
        assert!((p - 2.75).abs() < 1e-6, "{p}");
    }

    #[test]
    fn forward_kinematics_chains_rotations_and_offsets() {
        // A root at (0, 1, 0) turned a quarter about Y, a child 1 m along X: the child lands at
        // (0, 1, -1), its rotation the root's times its own.
        let quarter = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
        let (rotations, positions) = forward_kinematics(
            &[None, Some(0)],
            |_| glam::Vec3::X,
            |j| {
                if j == 0 {
                    quarter
                } else {
                    Quat::from_rotation_x(0.3)
                }
            },
            glam::Vec3::Y,
        );
        assert!((positions[1] - glam::Vec3::new(0.0, 1.0, -1.0)).length() < 1e-6);
        assert!(rotations[1].dot(quarter * Quat::from_rotation_x(0.3)).abs() > 1.0 - 1e-6);
    }

    #[test]
    fn euler_round_trips_and_is_y_then_x_then_z() {
        let e = [0.3f32, -0.4, 1.1];
        let q = euler_to_quat(&e);
        let expected =
            Quat::from_rotation_y(e[0]) * Quat::from_rotation_x(e[1]) * Quat::from_rotation_z(e[2]);
        assert!(q.dot(expected).abs() > 1.0 - 1e-6);
        let back = quat_to_euler(q);
        for k in 0..3 {
            assert!((back[k] - e[k]).abs() < 1e-5, "{back:?}");
        }
    }

    #[test]
    fn splitmix64_matches_its_published_first_outputs() {
        // The reference outputs of SplitMix64 seeded with 1234567 (Vigna's splitmix64.c).
        let mut state = 1234567u64;
        let first: Vec<u64> = (0..3).map(|_| splitmix64(&mut state)).collect();
        assert_eq!(
            first,
            vec![
                6457827717110365317,
                3203168211198807973,
                9817491932198370423
            ]
        );
    }

    #[test]
    fn an_atomic_write_replaces_the_file_and_a_failed_one_leaves_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/file.txt");
        write_atomically(&path, b"one").unwrap();
        write_atomically(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        // A folder in the way: the write fails, names the file, and leaves no temporary behind.
        let blocked = dir.path().join("sub");
        let err = write_atomically(&blocked, b"x").unwrap_err();
        assert!(err.to_string().contains("sub"), "{err}");
        let names: Vec<_> = std::fs::read_dir(dir.path().join("sub"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("file.txt")]);
    }

    #[test]
    fn an_atomic_write_never_replaces_a_fifo_or_a_device_with_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs");
        assert!(made.success());
        let err = write_atomically(&fifo, b"x").unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
        let kind = std::fs::symlink_metadata(&fifo).unwrap().file_type();
        use std::os::unix::fs::FileTypeExt;
        assert!(kind.is_fifo(), "the FIFO was replaced");
        // A link to a regular file is replaced as a link (its target is left alone).
        let target = dir.path().join("target.txt");
        std::fs::write(&target, b"keep").unwrap();
        let link = dir.path().join("link.txt");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomically(&link, b"new").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"keep");
        assert_eq!(std::fs::read(&link).unwrap(), b"new");
    }

    #[test]
    fn a_set_of_outputs_is_written_whole_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("p.glb"), dir.path().join("p.json"));
        write_set_atomically(&[(&a, b"glb one"), (&b, b"json one")]).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"glb one");
        // One output is a folder: nothing is replaced and no temporary is left.
        let folder = dir.path().join("folder");
        std::fs::create_dir(&folder).unwrap();
        let err = write_set_atomically(&[(&a, b"glb two"), (&b, b"json two"), (&folder, b"x")])
            .unwrap_err();
        assert!(err.to_string().contains("folder"), "{err}");
        assert_eq!(std::fs::read(&a).unwrap(), b"glb one");
        assert_eq!(std::fs::read(&b).unwrap(), b"json one");
        // Two outputs naming one file, through another spelling: refused before anything is written.
        let same = dir.path().join(".").join("p.glb");
        let err = write_set_atomically(&[(&a, b"glb three"), (&same, b"bvh three")]).unwrap_err();
        assert!(
            err.to_string().contains("two outputs cannot share a file"),
            "{err}"
        );
        assert_eq!(std::fs::read(&a).unwrap(), b"glb one");
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| !n.ends_with(".lock"))
            .collect();
        names.sort();
        assert_eq!(names, ["folder", "p.glb", "p.json"]);
    }

    #[test]
    fn sets_written_at_once_by_several_writers_never_mix() {
        let dir = tempfile::tempdir().unwrap();
        let paths: Vec<PathBuf> = (0..3).map(|i| dir.path().join(format!("out{i}"))).collect();
        let writers: Vec<_> = (0..8u8)
            .map(|writer| {
                let paths = paths.clone();
                std::thread::spawn(move || {
                    for round in 0..20u8 {
                        let bytes = [writer, round];
                        let files: Vec<(&Path, &[u8])> =
                            paths.iter().map(|p| (p.as_path(), &bytes[..])).collect();
                        write_set_atomically(&files).unwrap();
                    }
                })
            })
            .collect();
        for writer in writers {
            writer.join().unwrap();
        }
        let contents: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
        assert!(contents.iter().all(|c| *c == contents[0]), "{contents:?}");
    }
}
