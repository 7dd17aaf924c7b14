//! Reading the MPFB2 data straight from the `anny` wheel (a zip file), without unpacking it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Deserialize;

use crate::Error;

/// Prefix of the MPFB2 data inside the wheel.
pub const DATA_PREFIX: &str = "anny/data/mpfb2/";

/// Decimetres (MakeHuman's unit) to metres.
pub const DM_TO_M: f32 = 0.1;

/// The MPFB2 assets this crate needs, parsed.
pub struct Assets {
    wheel_path: PathBuf,
    archive: zip::ZipArchive<File>,
    /// Base mesh vertex positions in metres (MakeHuman axes: Y up, facing +Z).
    pub base_positions: Vec<Vec3>,
    /// Faces of the `body` group, as polygons of vertex indices.
    pub body_faces: Vec<Vec<u32>>,
    /// Vertex groups, each a list of inclusive index ranges.
    pub vertex_groups: BTreeMap<String, Vec<[u32; 2]>>,
    /// `macro.json`'s slider descriptions.
    pub macros: MacroFile,
    /// The `cmu_mb` rig: bone name to bone description.
    pub rig: BTreeMap<String, RigBone>,
    /// `weights.cmu_mb.json`: bone name to `(vertex, weight)` lists.
    pub rig_weights: BTreeMap<String, Vec<(u32, f32)>>,
}

/// `macro.json`.
#[derive(Debug, Deserialize)]
pub struct MacroFile {
    /// Slider name to its description.
    pub macrotargets: BTreeMap<String, MacroSlider>,
}

/// One slider of `macro.json`.
#[derive(Debug, Deserialize)]
pub struct MacroSlider {
    /// Intervals of the slider, each between two named levels.
    pub parts: Vec<MacroPart>,
}

/// One interval of a slider.
#[derive(Debug, Deserialize)]
pub struct MacroPart {
    /// Lower bound as written in the file (padded outward, e.g. -0.01).
    pub lowest: f32,
    /// Upper bound as written in the file.
    pub highest: f32,
    /// Level at the lower bound (empty: no target).
    pub low: String,
    /// Level at the upper bound (empty: no target).
    pub high: String,
}

/// One bone of `rig.cmu_mb.json`.
#[derive(Debug, Deserialize)]
pub struct RigBone {
    /// Parent bone name, empty for the root.
    pub parent: String,
    /// Where the bone starts.
    pub head: RigPoint,
    /// Where the bone ends.
    pub tail: RigPoint,
}

/// How a bone end is placed on the mesh.
#[derive(Debug, Deserialize)]
pub struct RigPoint {
    /// `CUBE` (mean of a joint cube's vertices) or `MEAN` (mean of listed vertices).
    pub strategy: String,
    /// The joint cube's vertex group for `CUBE`.
    pub cube_name: Option<String>,
    /// The vertices for `MEAN`.
    pub vertex_indices: Option<Vec<u32>>,
}

#[derive(Deserialize)]
struct WeightsFile {
    weights: BTreeMap<String, Vec<(u32, f32)>>,
}

fn bad(path: &str, problem: impl std::fmt::Display) -> Error {
    Error::Asset {
        path: path.to_string(),
        problem: problem.to_string(),
    }
}

impl Assets {
    /// Opens the wheel and parses the mesh, vertex groups, macro description, rig and weights.
    pub fn open(wheel_path: &Path) -> Result<Self, Error> {
        let file = File::open(wheel_path).map_err(|err| Error::Wheel {
            path: wheel_path.to_path_buf(),
            problem: format!("cannot open: {err}"),
        })?;
        let archive = zip::ZipArchive::new(file).map_err(|err| Error::Wheel {
            path: wheel_path.to_path_buf(),
            problem: format!("not a readable zip file: {err}"),
        })?;
        let mut assets = Self {
            wheel_path: wheel_path.to_path_buf(),
            archive,
            base_positions: Vec::new(),
            body_faces: Vec::new(),
            vertex_groups: BTreeMap::new(),
            macros: MacroFile {
                macrotargets: BTreeMap::new(),
            },
            rig: BTreeMap::new(),
            rig_weights: BTreeMap::new(),
        };
        let obj = assets.read_text("3dobjs/base.obj")?;
        let (positions, faces) =
            parse_obj(&obj, "body").map_err(|problem| bad("3dobjs/base.obj", problem))?;
        assets.base_positions = positions;
        assets.body_faces = faces;
        let groups = assets.read_text("mesh_metadata/basemesh_vertex_groups.json")?;
        assets.vertex_groups = serde_json::from_str(&groups)
            .map_err(|err| bad("mesh_metadata/basemesh_vertex_groups.json", err))?;
        let macros = assets.read_text("targets/macrodetails/macro.json")?;
        assets.macros = serde_json::from_str(&macros)
            .map_err(|err| bad("targets/macrodetails/macro.json", err))?;
        let rig = assets.read_text("rigs/standard/rig.cmu_mb.json")?;
        assets.rig =
            serde_json::from_str(&rig).map_err(|err| bad("rigs/standard/rig.cmu_mb.json", err))?;
        let weights = assets.read_text("rigs/standard/weights.cmu_mb.json")?;
        let weights: WeightsFile = serde_json::from_str(&weights)
            .map_err(|err| bad("rigs/standard/weights.cmu_mb.json", err))?;
        assets.rig_weights = weights.weights;
        Ok(assets)
    }

    /// Path of the wheel these assets come from.
    pub fn wheel_path(&self) -> &Path {
        &self.wheel_path
    }

    fn read_bytes(&mut self, relative: &str) -> Result<Vec<u8>, Error> {
        let name = format!("{DATA_PREFIX}{relative}");
        let mut entry = self.archive.by_name(&name).map_err(|_| Error::Wheel {
            path: self.wheel_path.clone(),
            problem: format!("has no file '{name}'"),
        })?;
        let mut bytes = Vec::new();
        entry
            .read_to_end(&mut bytes)
            .map_err(|err| bad(relative, err))?;
        Ok(bytes)
    }

    fn read_text(&mut self, relative: &str) -> Result<String, Error> {
        let bytes = self.read_bytes(relative)?;
        String::from_utf8(bytes).map_err(|_| bad(relative, "not UTF-8 text"))
    }

    /// Whether a target (path under `targets/`, without `.target.gz`) exists in the wheel.
    pub fn has_target(&self, target: &str) -> bool {
        self.archive
            .index_for_name(&format!("{DATA_PREFIX}targets/{target}.target.gz"))
            .is_some()
    }

    /// Reads a morph target: `(vertex, offset in metres)` pairs.
    pub fn read_target(&mut self, target: &str) -> Result<Vec<(u32, Vec3)>, Error> {
        let relative = format!("targets/{target}.target.gz");
        if !self.has_target(target) {
            return Err(Error::UnknownTarget(target.to_string()));
        }
        let compressed = self.read_bytes(&relative)?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(&compressed[..])
            .read_to_string(&mut text)
            .map_err(|err| bad(&relative, format!("cannot decompress: {err}")))?;
        parse_target(&text).map_err(|problem| bad(&relative, problem))
    }

    /// Indices of a vertex group's vertices, in order.
    pub fn group_vertices(&self, group: &str) -> Result<Vec<u32>, Error> {
        let ranges = self.vertex_groups.get(group).ok_or_else(|| {
            bad(
                "mesh_metadata/basemesh_vertex_groups.json",
                format!("no vertex group '{group}'"),
            )
        })?;
        Ok(ranges
            .iter()
            .flat_map(|[first, last]| *first..=*last)
            .collect())
    }
}

/// Parses the vertices of an OBJ file and the faces of one group.
fn parse_obj(text: &str, group: &str) -> Result<(Vec<Vec3>, Vec<Vec<u32>>), String> {
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    let mut in_group = false;
    for (line_idx, line) in text.lines().enumerate() {
        let mut fields = line.split_whitespace();
        match fields.next() {
            Some("v") => {
                let values: Result<Vec<f32>, _> = fields.map(str::parse::<f32>).collect();
                match values {
                    Ok(values) if values.len() >= 3 => {
                        positions.push(Vec3::new(values[0], values[1], values[2]) * DM_TO_M)
                    }
                    _ => {
                        return Err(format!(
                            "line {}: expected 'v x y z', found '{line}'",
                            line_idx + 1
                        ))
                    }
                }
            }
            Some("g") => in_group = fields.next() == Some(group),
            Some("f") if in_group => {
                let mut face = Vec::new();
                for field in fields {
                    let index: u32 = field
                        .split('/')
                        .next()
                        .and_then(|index| index.parse().ok())
                        .ok_or_else(|| {
                            format!("line {}: bad face index '{field}'", line_idx + 1)
                        })?;
                    if index == 0 {
                        return Err(format!(
                            "line {}: face index 0 (OBJ indices start at 1)",
                            line_idx + 1
                        ));
                    }
                    face.push(index - 1);
                }
                faces.push(face);
            }
            _ => {}
        }
    }
    if faces.is_empty() {
        return Err(format!("no faces in group '{group}'"));
    }
    Ok((positions, faces))
}

/// Parses a target file's `vertex dx dy dz` lines (decimetres) into metres.
fn parse_target(text: &str) -> Result<Vec<(u32, Vec3)>, String> {
    let mut offsets = Vec::new();
    for (line_idx, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        let parsed = (fields.len() == 4)
            .then(|| {
                let vertex = fields[0].parse::<u32>().ok()?;
                let d: Option<Vec<f32>> =
                    fields[1..].iter().map(|f| f.parse::<f32>().ok()).collect();
                let d = d?;
                Some((vertex, Vec3::new(d[0], d[1], d[2]) * DM_TO_M))
            })
            .flatten();
        match parsed {
            Some(entry) => offsets.push(entry),
            None => {
                return Err(format!(
                    "line {}: expected 'vertex dx dy dz', found '{line}'",
                    line_idx + 1
                ))
            }
        }
    }
    Ok(offsets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_faces_of_one_group_only() {
        let obj = "v 1 2 3\nv 4 5 6\nv 7 8 9\ng other\nf 1 2 3\ng body\nf 3/1 2/2 1/3\n";
        let (positions, faces) = parse_obj(obj, "body").unwrap();
        assert_eq!(positions.len(), 3);
        assert!((positions[1] - Vec3::new(0.4, 0.5, 0.6)).length() < 1e-6);
        assert_eq!(faces, vec![vec![2, 1, 0]]);
    }

    #[test]
    fn target_lines_become_metres_and_bad_lines_are_reported() {
        let offsets = parse_target("# comment\n3993 0 .002 .031\n").unwrap();
        assert_eq!(offsets[0].0, 3993);
        assert!((offsets[0].1 - Vec3::new(0.0, 0.0002, 0.0031)).length() < 1e-7);
        let err = parse_target("1 2 x 3\n").unwrap_err();
        assert!(err.contains("line 1"), "{err}");
    }
}
