//! Loading any skinned glTF (binary or JSON with external buffers) into a [`Character`].

use std::collections::BTreeMap;
use std::path::Path;

use glam::{Mat4, Vec3};
use makehuman::{vertex_normals, Character, Joint, Skeleton, SkinnedMesh, MAX_INFLUENCES};

use crate::Error;

/// A second set of joint indices and weights (JOINTS_1/WEIGHTS_1).
type InfluenceSets = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// Options of [`load_character`].
#[derive(Clone, Debug, Default)]
pub struct LoadConfig {
    /// Which skin to use when the file has several.
    pub skin: Option<usize>,
}

/// What loading noticed without failing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadReport {
    /// Vertices whose weights did not sum to 1 and were normalised.
    pub weights_normalised: usize,
    /// Vertices that had more than four influences (only the four largest are kept).
    pub influences_dropped: usize,
    /// What the loader chose that the file did not say, one sentence each (a root joint added
    /// above several trees of joints).
    pub notes: Vec<String>,
}

fn err(path: &Path, problem: impl Into<String>) -> Error {
    Error::Gltf {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// Parses a glTF or GLB file's bytes after checking what the gltf crate assumes (see
/// `check.rs`): indices in range, accessors inside their views and buffers, a node tree without
/// cycles. Errors name the file and the first problems found.
pub fn read_document(path: &Path, bytes: &[u8]) -> Result<gltf::Gltf, Error> {
    let binary = bytes.starts_with(b"glTF");
    let is_glb_name = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    if is_glb_name && !binary {
        return Err(err(
            path,
            "not a binary glTF file (it does not start with the 'glTF' magic)",
        ));
    }
    let (json_bytes, blob_len) = if binary {
        let glb = gltf::Glb::from_slice(bytes)
            .map_err(|e| err(path, format!("not a valid binary glTF file: {e}")))?;
        (glb.json.into_owned(), glb.bin.map(|b| b.len() as u64))
    } else {
        (bytes.to_vec(), None)
    };
    let json: serde_json::Value = serde_json::from_slice(&json_bytes)
        .map_err(|e| err(path, format!("its glTF JSON does not parse: {e}")))?;
    // Extensions a reader must know to read the file at all: the ones that change what the
    // accessors hold (compressed meshes) are named instead of their symptom.
    let required: Vec<&str> = json
        .get("extensionsRequired")
        .and_then(|r| r.as_array())
        .map(|r| r.iter().filter_map(|e| e.as_str()).collect())
        .unwrap_or_default();
    for (extension, what) in [
        ("KHR_draco_mesh_compression", "Draco-compressed meshes"),
        ("EXT_meshopt_compression", "meshopt-compressed buffers"),
        ("KHR_mesh_quantization", "quantized vertex attributes"),
    ] {
        if required.contains(&extension) {
            return Err(err(
                path,
                format!(
                    "it needs {extension} ({what}), which this reader does not decode: export it \
                     without that compression (in Blender's glTF exporter, leave \
                     \"Compression\" off)"
                ),
            ));
        }
    }
    let problems = crate::check::problems(&json, blob_len);
    if !problems.is_empty() {
        let shown: Vec<&str> = problems.iter().take(5).map(String::as_str).collect();
        return Err(err(
            path,
            format!(
                "not a sound glTF file: {}{}",
                shown.join("; "),
                if problems.len() > 5 {
                    format!(" (and {} more)", problems.len() - 5)
                } else {
                    String::new()
                }
            ),
        ));
    }
    gltf::Gltf::from_slice(bytes).map_err(|e| err(path, format!("not a valid glTF file: {e}")))
}

/// The transform taking skin `b`'s bind space to skin `a`'s, when both bind the same joints in one
/// bind pose (each mesh of a game asset has its own skin, whose inverse bind matrices differ by
/// the mesh's own placement): `inverse(IBM_a) * IBM_b`, the same for every joint.
fn bind_space_map(a: &gltf::Skin, b: &gltf::Skin, buffers: &[Vec<u8>]) -> Option<Mat4> {
    if a.index() == b.index() {
        return Some(Mat4::IDENTITY);
    }
    let joints = |s: &gltf::Skin| s.joints().map(|n| n.index()).collect::<Vec<_>>();
    if joints(a) != joints(b) {
        return None;
    }
    let binds = |s: &gltf::Skin| -> Option<Vec<Mat4>> {
        s.reader(|buffer| buffers.get(buffer.index()).map(|d| &d[..]))
            .read_inverse_bind_matrices()
            .map(|m| m.map(|c| Mat4::from_cols_array_2d(&c)).collect())
    };
    let (ba, bb) = (binds(a)?, binds(b)?);
    if ba.len() != bb.len() || ba.is_empty() {
        return None;
    }
    let map = ba[0].inverse() * bb[0];
    // The skeleton's extent sets the tolerance of the translations.
    let extent = ba
        .iter()
        .map(|m| m.inverse().w_axis.truncate().length())
        .fold(0.0f32, f32::max)
        .max(f32::MIN_POSITIVE);
    let agrees = ba.iter().zip(&bb).all(|(x, y)| {
        let other = x.inverse() * *y;
        (0..3).all(|c| (other.col(c) - map.col(c)).abs().max_element() <= 1e-3)
            && (other.col(3) - map.col(3)).abs().max_element() <= 1e-3 * extent
    });
    (agrees && map.is_finite()).then_some(map)
}

/// Loads a skinned character from a glTF file: skeleton (from the skin's joints and inverse bind
/// matrices), bind-pose mesh and skin weights of every mesh bound to that skin.
pub fn load_character(path: &Path, config: &LoadConfig) -> Result<(Character, LoadReport), Error> {
    let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES)
        .map_err(|e| err(path, format!("cannot read: {e}")))?;
    let document = read_document(path, &bytes)?;
    load_character_from(path, &document, config)
}

/// [`load_character`] from a document already read and checked by [`read_document`] (`path`
/// names it in errors and locates its external buffers).
pub fn load_character_from(
    path: &Path,
    document: &gltf::Gltf,
    config: &LoadConfig,
) -> Result<(Character, LoadReport), Error> {
    let buffers = read_buffers(path, document)?;
    let skin = pick_skin(path, document, config, &buffers)?;
    let mut report = LoadReport::default();
    let tree = joint_tree(path, document, &skin, &buffers, &mut report)?;
    let mesh = bound_mesh(path, document, config, &skin, &buffers, &tree, &mut report)?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok((
        Character {
            name,
            skeleton: tree.skeleton,
            mesh,
        },
        report,
    ))
}

/// The document's buffers: the binary chunk and external `.bin` files beside it, each checked
/// against its declared length and the input limits.
fn read_buffers(path: &Path, document: &gltf::Gltf) -> Result<Vec<Vec<u8>>, Error> {
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => document
                .blob
                .clone()
                .ok_or_else(|| err(path, "buffer refers to the binary chunk, but the file has none"))?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                return Err(err(path, "embedded data: URIs are not supported; export as .glb or with a separate .bin file"))
            }
            gltf::buffer::Source::Uri(uri) => {
                let bin_path = crate::check::buffer_file(path, uri).map_err(|p| err(path, p))?;
                let size = std::fs::metadata(&bin_path).map(|m| m.len()).unwrap_or(0);
                if size > contract::limits::MAX_BUFFER_BYTES {
                    return Err(err(path, format!("its buffer {} has {size} bytes, more than the {} MiB a character may have", bin_path.display(), contract::limits::MAX_BUFFER_BYTES >> 20)));
                }
                contract::read_regular_file(&bin_path, contract::limits::MAX_BUFFER_BYTES).map_err(|e| err(path, format!("cannot read its buffer {}: {e}", bin_path.display())))?
            }
        };
        if data.len() < buffer.length() {
            return Err(err(
                path,
                format!(
                    "buffer {} is shorter ({} bytes) than declared ({})",
                    buffer.index(),
                    data.len(),
                    buffer.length()
                ),
            ));
        }
        buffers.push(data);
    }
    if let Some(problem) = crate::check::sparse_problems(document, &buffers) {
        return Err(err(path, problem));
    }

    Ok(buffers)
}

/// The skin to load: the one asked for, the only one, or the first of several that bind the
/// same joints in one bind pose (one per mesh of a game asset); otherwise the skins are listed.
fn pick_skin<'a>(
    path: &Path,
    document: &'a gltf::Gltf,
    config: &LoadConfig,
    buffers: &[Vec<u8>],
) -> Result<gltf::Skin<'a>, Error> {
    let skins: Vec<gltf::Skin> = document.skins().collect();
    let skin = match (skins.len(), config.skin) {
        (0, _) => {
            return Err(Error::NoSkin {
                path: path.to_path_buf(),
            })
        }
        (n, Some(choice)) if choice >= n => {
            return Err(err(
                path,
                format!(
                    "--skin {choice} is out of range: the file has {n} skins (0..{})",
                    n - 1
                ),
            ))
        }
        (_, Some(choice)) => skins[choice].clone(),
        (1, None) => skins[0].clone(),
        // Several skins over the same joints (one per mesh of a game asset) are one body.
        (_, None)
            if skins
                .iter()
                .all(|s| bind_space_map(&skins[0], s, buffers).is_some()) =>
        {
            skins[0].clone()
        }
        (_, None) => {
            let listing = skins
                .iter()
                .map(|s| {
                    format!(
                        "{}: '{}' ({} joints)",
                        s.index(),
                        s.name().unwrap_or("unnamed"),
                        s.joints().count()
                    )
                })
                .collect::<Vec<_>>()
                .join(", ");
            return Err(Error::SeveralSkins {
                path: path.to_path_buf(),
                listing,
            });
        }
    };

    Ok(skin)
}

/// The skeleton of a skin, and how its joints map to the skin's own indices.
struct JointTree {
    skeleton: Skeleton,
    /// The skeleton index of each of the skin's joints (and of a root added above its trees).
    new_of_skin: Vec<usize>,
    /// The joints the vertices may refer to (a root added above several trees is not one).
    skin_joints: usize,
}

/// The skin's joints as a skeleton, parents first: each joint's parent is its nearest ancestor
/// node that is also a joint; several trees are joined by the node above them all; rest
/// positions from the inverse bind matrices.
fn joint_tree(
    path: &Path,
    document: &gltf::Gltf,
    skin: &gltf::Skin,
    buffers: &[Vec<u8>],
    report: &mut LoadReport,
) -> Result<JointTree, Error> {
    // Joint hierarchy: each joint's parent is its nearest ancestor node that is also a joint.
    let mut joint_nodes: Vec<usize> = skin.joints().map(|node| node.index()).collect();
    if joint_nodes.len() > contract::limits::MAX_JOINTS {
        return Err(err(
            path,
            format!(
                "the skin has {} joints, more than {}",
                joint_nodes.len(),
                contract::limits::MAX_JOINTS
            ),
        ));
    }
    let mut node_parent: BTreeMap<usize, usize> = BTreeMap::new();
    for node in document.nodes() {
        for child in node.children() {
            node_parent.insert(child.index(), node.index());
        }
    }
    let skin_index_of_node: BTreeMap<usize, usize> = joint_nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (*n, i))
        .collect();
    // The nearest joint above each node, found once per node (a chain of non-joint nodes above
    // many joints is walked once, not once per joint; `check` has refused cycles).
    let mut nearest_joint: BTreeMap<usize, Option<usize>> = BTreeMap::new();
    let mut parent_of: Vec<Option<usize>> = joint_nodes
        .iter()
        .map(|node| {
            let mut path_up = Vec::new();
            let mut current = node_parent.get(node).copied();
            let found = loop {
                let Some(ancestor) = current else { break None };
                if let Some(&skin_idx) = skin_index_of_node.get(&ancestor) {
                    break Some(skin_idx);
                }
                if let Some(&known) = nearest_joint.get(&ancestor) {
                    break known;
                }
                path_up.push(ancestor);
                current = node_parent.get(&ancestor).copied();
            };
            for n in path_up {
                nearest_joint.insert(n, found);
            }
            found
        })
        .collect();
    if joint_nodes.is_empty() {
        return Err(err(path, "the skin lists no joints"));
    }
    let mut roots: Vec<usize> = (0..joint_nodes.len())
        .filter(|&i| parent_of[i].is_none())
        .collect();

    // Bind pose of each joint: the inverse of its inverse bind matrix (identity when absent).
    let reader = skin.reader(|buffer| buffers.get(buffer.index()).map(|d| &d[..]));
    let mut inverse_binds: Vec<Mat4> = match reader.read_inverse_bind_matrices() {
        Some(iter) => iter.map(|m| Mat4::from_cols_array_2d(&m)).collect(),
        None => vec![Mat4::IDENTITY; joint_nodes.len()],
    };
    if inverse_binds.len() != joint_nodes.len() {
        return Err(err(
            path,
            "the skin has a different number of inverse bind matrices than joints",
        ));
    }
    let mut names: Vec<String> = skin
        .joints()
        .map(|node| {
            node.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("joint{}", node.index()))
        })
        .collect();
    // The joints the vertices may refer to (a root added below is not one of them).
    let skin_joints = joint_nodes.len();
    if roots.len() > 1 {
        let (common, world) =
            node_above(path, document, &node_parent, &joint_nodes, &roots, &names)?;
        let added = joint_nodes.len();
        for &r in &roots {
            parent_of[r] = Some(added);
        }
        parent_of.push(None);
        joint_nodes.push(common);
        inverse_binds.push(world.inverse());
        let name = document
            .nodes()
            .nth(common)
            .and_then(|n| n.name().map(str::to_string))
            .unwrap_or_else(|| format!("node{common}"));
        report.notes.push(format!(
            "the skin's joints form {} trees ({}): the node '{name}' above them joins them as the root",
            roots.len(),
            roots
                .iter()
                .map(|&r| names[r].as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        names.push(name);
        roots = vec![added];
    }

    // A joint named twice would be found by name as the wrong one.
    let mut seen = std::collections::BTreeSet::new();
    if let Some(name) = names.iter().find(|n| !seen.insert(n.as_str())) {
        return Err(err(
            path,
            format!("two joints of the skin are named '{name}'"),
        ));
    }
    let order = parents_first(path, &parent_of, roots[0], &names)?;
    let mut new_of_skin = vec![0usize; joint_nodes.len()];
    for (new, &skin_idx) in order.iter().enumerate() {
        new_of_skin[skin_idx] = new;
    }
    let mut joints = Vec::with_capacity(order.len());
    for &skin_idx in &order {
        let position = rest_position(path, &names[skin_idx], inverse_binds[skin_idx])?;
        joints.push(Joint {
            name: names[skin_idx].clone(),
            parent: parent_of[skin_idx].map(|p| new_of_skin[p]),
            rest_position: position,
        });
    }
    let skeleton = Skeleton::new(joints).map_err(|e| err(path, e.to_string()))?;
    Ok(JointTree {
        skeleton,
        new_of_skin,
        skin_joints,
    })
}

/// The joints ordered parents first (depth first from the root, children in skin order), or
/// an error naming joints that are not below the root.
fn parents_first(
    path: &Path,
    parent_of: &[Option<usize>],
    root: usize,
    names: &[String],
) -> Result<Vec<usize>, Error> {
    let n = parent_of.len();
    let mut children_of: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (c, p) in parent_of.iter().enumerate() {
        if let Some(p) = p {
            children_of[*p].push(c);
        }
    }
    let mut order = Vec::with_capacity(n);
    let mut stack = vec![root];
    while let Some(skin_idx) = stack.pop() {
        order.push(skin_idx);
        stack.extend(children_of[skin_idx].iter().rev());
    }
    if order.len() != n {
        let lost: Vec<&str> = (0..n)
            .filter(|i| !order.contains(i))
            .map(|i| names[i].as_str())
            .take(5)
            .collect();
        return Err(err(
            path,
            format!(
                "{} of the skin's {n} joints are not below its root ({}...)",
                n - order.len(),
                lost.join(", ")
            ),
        ));
    }
    Ok(order)
}

/// A primitive's triangle indices, offset by `base` (its first vertex in the joined mesh); every
/// index within its `n_vertices`; none listed: the vertices in order.
fn primitive_indices(
    path: &Path,
    indices: Option<Vec<u32>>,
    n_vertices: usize,
    base: u32,
) -> Result<Vec<u32>, Error> {
    let Some(indices) = indices else {
        return Ok((base..base + n_vertices as u32).collect());
    };
    indices
        .into_iter()
        .map(|index| {
            if index as usize >= n_vertices {
                Err(err(
                    path,
                    format!("index {index} past the {n_vertices} vertices of its primitive"),
                ))
            } else {
                Ok(base + index)
            }
        })
        .collect()
}

/// A joint's rest position from its inverse bind matrix, which must be finite, invertible and
/// rigid (one uniform scale): a bind matrix that scales its axes unequally shears the joint's
/// frame, so the rest pose it describes is not a rigid skeleton and what it gives not a motion.
fn rest_position(path: &Path, name: &str, inverse_bind: Mat4) -> Result<Vec3, Error> {
    let bind = inverse_bind.inverse();
    let position = bind.w_axis.truncate();
    if !bind.is_finite() || !position.is_finite() {
        return Err(err(
            path,
            format!("joint '{name}' has a non-finite or singular inverse bind matrix"),
        ));
    }
    let scales = [
        bind.x_axis.truncate().length(),
        bind.y_axis.truncate().length(),
        bind.z_axis.truncate().length(),
    ];
    let (low, high) = (
        scales.iter().copied().fold(f32::INFINITY, f32::min),
        scales.iter().copied().fold(0.0, f32::max),
    );
    if !(low > 0.0 && high <= 1.01 * low) {
        return Err(err(
            path,
            format!(
                "joint '{name}' has a bind matrix that scales its axes unequally ({:.3}, {:.3}, \
                 {:.3}); only rigid bind poses (with one uniform scale) are supported",
                scales[0], scales[1], scales[2]
            ),
        ));
    }
    Ok(position)
}

/// A vertex's influences on the skeleton's joints from its influence sets (`JOINTS_n`,
/// `WEIGHTS_n`): every weight finite and not negative, every joint one of the skin's.
fn influences_of(
    path: &Path,
    vertex: usize,
    sets: &[(&[u16; 4], &[f32; 4])],
    tree: &JointTree,
) -> Result<Vec<(usize, f32)>, Error> {
    let mut influences = Vec::with_capacity(4 * sets.len());
    for (joint_set, weight_set) in sets {
        for slot in 0..4 {
            let weight = weight_set[slot];
            if !weight.is_finite() || weight < 0.0 {
                return Err(err(
                    path,
                    format!("vertex {vertex} has an invalid weight {weight}"),
                ));
            }
            if weight > 0.0 {
                let skin_idx = joint_set[slot] as usize;
                if skin_idx >= tree.skin_joints {
                    return Err(err(
                        path,
                        format!(
                            "vertex {vertex} refers to joint {skin_idx}, but the skin has {}",
                            tree.skin_joints
                        ),
                    ));
                }
                influences.push((tree.new_of_skin[skin_idx], weight));
            }
        }
    }
    Ok(influences)
}

/// The node above several trees of joints that joins them as the skeleton's root (IK targets or
/// a prop beside the body, each its own top joint), and its global transform at rest, or an
/// error naming the trees' top joints when no node holds them all.
fn node_above(
    path: &Path,
    document: &gltf::Gltf,
    node_parent: &BTreeMap<usize, usize>,
    joint_nodes: &[usize],
    roots: &[usize],
    names: &[String],
) -> Result<(usize, Mat4), Error> {
    let ancestors = |node: usize| {
        let mut chain = Vec::new();
        let mut current = node_parent.get(&node).copied();
        while let Some(a) = current {
            chain.push(a);
            current = node_parent.get(&a).copied();
        }
        chain
    };
    let chains: Vec<Vec<usize>> = roots.iter().map(|&r| ancestors(joint_nodes[r])).collect();
    let Some(&common) = chains[0]
        .iter()
        .find(|a| chains[1..].iter().all(|c| c.contains(a)))
    else {
        let listing: Vec<&str> = roots.iter().map(|&r| names[r].as_str()).collect();
        return Err(err(
            path,
            format!(
                "the skin's joints form {} trees (top joints {}) and no node holds them all: \
                 join them under one root joint",
                roots.len(),
                listing.join(", ")
            ),
        ));
    };
    let mut world = Mat4::IDENTITY;
    for &a in std::iter::once(&common).chain(ancestors(common).iter()) {
        let local = document
            .nodes()
            .nth(a)
            .map(|n| Mat4::from_cols_array_2d(&n.transform().matrix()))
            .unwrap_or(Mat4::IDENTITY);
        world = local * world;
    }
    Ok((common, world))
}

/// The bind-pose mesh of every triangle primitive bound to the skin (or, with no skin asked
/// for, to another skin over the same joints, brought into this one's bind space), its weights
/// on the skeleton's joints.
fn bound_mesh(
    path: &Path,
    document: &gltf::Gltf,
    config: &LoadConfig,
    skin: &gltf::Skin,
    buffers: &[Vec<u8>],
    tree: &JointTree,
    report: &mut LoadReport,
) -> Result<SkinnedMesh, Error> {
    // Meshes bound to this skin.
    let mut mesh = SkinnedMesh {
        positions: vec![],
        normals: vec![],
        indices: vec![],
        joints: vec![],
        weights: vec![],
    };
    let mut warned = false;
    for node in document.nodes() {
        let (Some(node_mesh), Some(node_skin)) = (node.mesh(), node.skin()) else {
            continue;
        };
        // Meshes of other skins over the same joints join, brought into this skin's bind space.
        let to_bind_space = if node_skin.index() == skin.index() {
            Mat4::IDENTITY
        } else if config.skin.is_some() {
            continue;
        } else {
            match bind_space_map(skin, &node_skin, buffers) {
                Some(map) => map,
                None => continue,
            }
        };
        for primitive in node_mesh.primitives() {
            if primitive.mode() != gltf::mesh::Mode::Triangles {
                continue;
            }
            let reader = primitive.reader(|buffer| buffers.get(buffer.index()).map(|d| &d[..]));
            let mesh_name = node_mesh.name().unwrap_or("unnamed");
            let missing =
                |kind: &str, what: &str| err(path, format!("{kind} '{mesh_name}' has no {what}"));
            let positions: Vec<Vec3> = reader
                .read_positions()
                .ok_or_else(|| missing("mesh", "POSITION"))?
                .map(|p| to_bind_space.transform_point3(Vec3::from(p)))
                .collect();
            let joint_sets: Vec<[u16; 4]> = reader
                .read_joints(0)
                .ok_or_else(|| missing("skinned mesh", "JOINTS_0"))?
                .into_u16()
                .collect();
            let weight_sets: Vec<[f32; 4]> = reader
                .read_weights(0)
                .ok_or_else(|| missing("skinned mesh", "WEIGHTS_0"))?
                .into_f32()
                .collect();
            let extra_sets: Option<InfluenceSets> =
                match (reader.read_joints(1), reader.read_weights(1)) {
                    (Some(j), Some(w)) => Some((j.into_u16().collect(), w.into_f32().collect())),
                    _ => None,
                };
            if joint_sets.len() != positions.len() || weight_sets.len() != positions.len() {
                return Err(err(
                    path,
                    "JOINTS_0/WEIGHTS_0 and POSITION have different counts",
                ));
            }
            if let Some((j1, w1)) = &extra_sets {
                if j1.len() != positions.len() || w1.len() != positions.len() {
                    return Err(err(
                        path,
                        format!(
                            "mesh '{mesh_name}': JOINTS_1/WEIGHTS_1 have {} and {} entries, POSITION {}",
                            j1.len(),
                            w1.len(),
                            positions.len()
                        ),
                    ));
                }
            }
            let base = mesh.positions.len() as u32;
            for (vertex, position) in positions.iter().enumerate() {
                if !position.is_finite() {
                    return Err(err(
                        path,
                        format!("vertex {vertex} has a non-finite position {position:?}"),
                    ));
                }
                let mut sets = vec![(&joint_sets[vertex], &weight_sets[vertex])];
                if let Some((j1, w1)) = &extra_sets {
                    sets.push((&j1[vertex], &w1[vertex]));
                }
                let mut influences = influences_of(path, vertex, &sets, tree)?;
                let total: f32 = influences.iter().map(|(_, w)| w).sum();
                if total <= 0.0 {
                    return Err(err(
                        path,
                        format!("vertex {vertex} has no skin weight (all weights are 0)"),
                    ));
                }
                if (total - 1.0).abs() > 1e-3 {
                    report.weights_normalised += 1;
                    if !warned {
                        tracing::warn!("{}: skin weights do not sum to 1 (vertex {vertex} sums to {total}); normalising", path.display());
                        warned = true;
                    }
                }
                influences.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
                if influences.len() > MAX_INFLUENCES {
                    report.influences_dropped += 1;
                    influences.truncate(MAX_INFLUENCES);
                }
                let kept: f32 = influences.iter().map(|(_, w)| w).sum();
                let mut js = [0u16; 4];
                let mut ws = [0f32; 4];
                for (slot, (j, w)) in influences.iter().enumerate() {
                    js[slot] = *j as u16;
                    ws[slot] = w / kept;
                }
                mesh.positions.push(*position);
                mesh.joints.push(js);
                mesh.weights.push(ws);
            }
            let indices = reader
                .read_indices()
                .map(|i| i.into_u32().collect::<Vec<u32>>());
            mesh.indices
                .extend(primitive_indices(path, indices, positions.len(), base)?);
        }
    }
    if mesh.positions.is_empty() {
        return Err(err(
            path,
            format!("no triangle mesh is bound to skin {}", skin.index()),
        ));
    }
    mesh.normals = vertex_normals(&mesh.positions, &mesh.indices);
    Ok(mesh)
}
